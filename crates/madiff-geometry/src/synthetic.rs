//! Procedural test scenes and exact warps: textured images with known homographies, for the
//! tests, benchmarks and examples of this crate and its users (no assets needed).

use crate::homography::{apply, invert, Homography};
use crate::image::GreyImage;

/// A deterministic textured scene: `blobs` Gaussian blobs of random position, radius
/// `r_min..r_min + r_span` px and signed amplitude ±`amplitude` on a `base` grey level plus a
/// horizontal ramp of `ramp` grey levels per pixel, clamped to 0..255.
#[derive(Debug, Clone, Copy)]
pub struct BlobScene {
    /// Number of blobs.
    pub blobs: usize,
    /// Smallest blob radius (σ, px).
    pub r_min: f32,
    /// Spread of radii above `r_min` (px).
    pub r_span: f32,
    /// Largest absolute amplitude (grey levels).
    pub amplitude: f32,
    /// Background grey level.
    pub base: f32,
    /// Grey levels added per pixel of x.
    pub ramp: f32,
    /// Seed of the blob draws.
    pub seed: u64,
}

impl BlobScene {
    /// Renders the scene at `w × h`. Blobs are evaluated within 3σ of their centre.
    pub fn render(&self, w: usize, h: usize) -> GreyImage {
        let mut s = self.seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) as f32 / (1u64 << 31) as f32
        };
        let mut data: Vec<f32> = (0..w * h).map(|i| self.base + self.ramp * (i % w) as f32).collect();
        for _ in 0..self.blobs {
            let (bx, by) = (next() * w as f32, next() * h as f32);
            let r = self.r_min + next() * self.r_span;
            let a = (next() * 2.0 - 1.0) * self.amplitude;
            let rad = (3.0 * r).ceil() as isize;
            for y in (by as isize - rad).max(0)..(by as isize + rad + 1).min(h as isize) {
                for x in (bx as isize - rad).max(0)..(bx as isize + rad + 1).min(w as isize) {
                    let d2 = (x as f32 - bx).powi(2) + (y as f32 - by).powi(2);
                    data[y as usize * w + x as usize] += a * (-d2 / (2.0 * r * r)).exp();
                }
            }
        }
        data.iter_mut().for_each(|v| *v = v.clamp(0.0, 255.0));
        GreyImage::new(w, h, data).expect("w·h values for a w × h image")
    }
}

/// `B(x) = A(G⁻¹ x)` with bilinear sampling: the image `a` seen through the homography `g`
/// (a point p of `a` lands at g·p in the result). `None` if `g` is singular.
pub fn warp(a: &GreyImage, g: &Homography) -> Option<GreyImage> {
    let gi = invert(g)?;
    let (w, h) = (a.width(), a.height());
    let data = (0..w * h)
        .map(|i| match apply(&gi, [(i % w) as f64, (i / w) as f64]) {
            Some(q) => a.sample_bilinear(q[0] as f32, q[1] as f32),
            None => 0.0,
        })
        .collect();
    GreyImage::new(w, h, data).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_textured() {
        let s = BlobScene {
            blobs: 40,
            r_min: 2.0,
            r_span: 6.0,
            amplitude: 100.0,
            base: 128.0,
            ramp: 0.0,
            seed: 3,
        };
        let (a, b) = (s.render(64, 48), s.render(64, 48));
        assert_eq!(a.data(), b.data());
        let (lo, hi) = a.min_max();
        assert!(hi - lo > 50.0);
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(warp(&a, &id).unwrap().data(), a.data());
        assert!(warp(&a, &[[0.0; 3]; 3]).is_none());
    }
}
