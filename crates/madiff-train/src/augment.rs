//! Training-time augmentation of prepared clips: a mirror image and a shift of the whole clip,
//! applied to its frame, waypoints and homographies together so that they stay consistent.
//!
//! Both are a map `A` of normalised `[0,1]` image coordinates, `u ↦ (s·u + t_x, v + t_y)` with
//! `s = −1, t_x = 1 + d_x` for a mirrored clip and `s = 1, t_x = d_x` otherwise. Every frame and
//! the canvas move by the same `A`, so a frame → canvas homography `H` becomes `A·H·A⁻¹`,
//! waypoints `A·p`, and the backbone's frame is resampled through `A` (shifts are whole pixels
//! of that frame; uncovered pixels are mid-grey, 0). Draws depend on the run seed and the step
//! only, so a resumed run augments exactly as an uninterrupted one.

use madiff_data::Homography;
use madiff_experiment::config::{AugmentConfig, MotionUnits, Origin};
use madiff_experiment::prepare::{ClipPrepOptions, Prepared};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// One clip's draw: mirror or not, and the shift in normalised units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Draw {
    /// Mirror left ↔ right.
    pub flip: bool,
    /// Shift `[d_x, d_y]` of the whole clip, normalised units.
    pub shift: [f64; 2],
}

impl Draw {
    /// The map `A` in normalised coordinates, or in pixels of a `(w, h)` frame.
    fn matrix(&self, scale: (f64, f64)) -> Homography {
        let (w, h) = scale;
        let (s, tx) = if self.flip { (-1.0, 1.0 + self.shift[0]) } else { (1.0, self.shift[0]) };
        [[s, 0.0, tx * w], [0.0, 1.0, self.shift[1] * h], [0.0, 0.0, 1.0]]
    }
}

/// Draws per clip of one training step, from `seed` (the step's seed of the `augment` stream)
/// and the config.
/// `image` (the backbone frame's `[w, h]`, when there is one) makes shifts whole pixels of it.
pub fn draws(cfg: &AugmentConfig, seed: u64, n: usize, image: Option<[usize; 2]>) -> Vec<Draw> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let flip = cfg.flip && rng.random_bool(0.5);
            let mut shift = [0.0; 2];
            if cfg.shift > 0.0 {
                for (k, d) in shift.iter_mut().enumerate() {
                    *d = match image {
                        // Whole pixels of the frame, within the bound.
                        Some(size) => {
                            let px = size[k] as f64;
                            let most = (cfg.shift * px).floor() as i64;
                            rng.random_range(-most..=most) as f64 / px
                        }
                        None => rng.random_range(-cfg.shift..=cfg.shift),
                    };
                }
            }
            Draw { flip, shift }
        })
        .collect()
}

/// `p` (prepared with `opts`) moved by the draw: waypoints of its valid slots, their
/// homographies and the backbone frame. Padding stays zero.
pub fn apply(p: &Prepared, d: &Draw, opts: &ClipPrepOptions) -> Prepared {
    let mut q = p.clone();
    let a_norm = d.matrix((1.0, 1.0));
    let map = |u: [f32; 2]| [a_norm[0][0] as f32 * u[0] + a_norm[0][2] as f32, u[1] + a_norm[1][2] as f32];
    // The last observed waypoint moves with the clip; the canvas centre is a convention.
    q.origin = match opts.origin {
        Origin::CanvasCentre => p.origin,
        Origin::LastObserved => map(p.origin),
    };
    for k in 0..p.n_valid {
        let u = map([p.traj[k * 2] + p.origin[0], p.traj[k * 2 + 1] + p.origin[1]]);
        q.traj[k * 2] = u[0] - q.origin[0];
        q.traj[k * 2 + 1] = u[1] - q.origin[1];
    }
    let scale = match opts.motion_units {
        MotionUnits::Normalised => (1.0, 1.0),
        MotionUnits::Pixels => (p.frame_size.0 as f64, p.frame_size.1 as f64),
    };
    let a = d.matrix(scale);
    let a_inv = inverse_affine(&a);
    for k in 0..p.n_valid {
        let h: Homography =
            std::array::from_fn(|i| std::array::from_fn(|j| p.motion[k * 9 + i * 3 + j] as f64));
        let moved = mul(&mul(&a, &h), &a_inv);
        for (j, v) in moved.iter().flatten().enumerate() {
            q.motion[k * 9 + j] = *v as f32;
        }
    }
    if let (Some(img), Some([w, h])) = (&p.image, opts.image_size) {
        q.image = Some(resample(img, [w, h], d));
    }
    // The goal label lives in centred frame coordinates: the same map about the centre.
    q.goal = p.goal.map(|g| {
        let u = map([g[0] + 0.5, g[1] + 0.5]);
        [u[0] - 0.5, u[1] - 0.5]
    });
    // So does the goal detector's answer; its confidence stays.
    q.located_goal = p.located_goal.map(|f| {
        let u = map([f[0] + 0.5, f[1] + 0.5]);
        [u[0] - 0.5, u[1] - 0.5, f[2]]
    });
    q
}

/// The (3, h, w) frame seen through the draw: output pixel `(i, j)` takes input pixel
/// `A⁻¹(i, j)` (whole-pixel shifts), mid-grey where that falls outside.
fn resample(img: &[f32], [w, h]: [usize; 2], d: &Draw) -> Vec<f32> {
    let (kx, ky) = ((d.shift[0] * w as f64).round() as i64, (d.shift[1] * h as f64).round() as i64);
    let mut out = vec![0f32; img.len()];
    for c in 0..3 {
        for y in 0..h as i64 {
            let sy = y - ky;
            if sy < 0 || sy >= h as i64 {
                continue;
            }
            for x in 0..w as i64 {
                // Pixel centres: x + ½ = s·(sx + ½) + t_x·w.
                let sx = if d.flip { w as i64 - 1 + kx - x } else { x - kx };
                if sx >= 0 && sx < w as i64 {
                    out[(c * h + y as usize) * w + x as usize] = img[(c * h + sy as usize) * w + sx as usize];
                }
            }
        }
    }
    out
}

fn mul(a: &Homography, b: &Homography) -> Homography {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// Inverse of `[[s, 0, tx], [0, 1, ty], [0, 0, 1]]` with `s = ±1`.
fn inverse_affine(a: &Homography) -> Homography {
    let s = a[0][0];
    [[s, 0.0, -s * a[0][2]], [0.0, 1.0, -a[1][2]], [0.0, 0.0, 1.0]]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply_h(h: &Homography, p: [f64; 2]) -> [f64; 2] {
        let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
        [(h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w, (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w]
    }

    fn prepared(units_scale: (f64, f64)) -> (Prepared, Homography) {
        let (w, h) = units_scale;
        // A frame → canvas homography with rotation, translation and a little perspective.
        let hm: Homography = [[0.98, -0.05, 0.03 * w], [0.04, 1.01, -0.02 * h], [0.02 / w, -0.01 / h, 1.0]];
        let l = 6;
        let mut traj = vec![0f32; l * 2];
        let mut motion = vec![0f32; l * 9];
        for k in 0..4 {
            traj[k * 2] = 0.1 * k as f32 - 0.2;
            traj[k * 2 + 1] = 0.05 * k as f32;
            for (j, v) in hm.iter().flatten().enumerate() {
                motion[k * 9 + j] = *v as f32;
            }
        }
        let (iw, ih) = (24, 14);
        let image = (0..3 * iw * ih).map(|i| i as f32).collect();
        let p = Prepared {
            index: 0,
            n_valid: 4,
            n_obs: 2,
            traj,
            motion,
            image: Some(image),
            goal: Some([0.1, -0.2]),
            located_goal: Some([0.1, -0.2, 0.7]),
            canvas: madiff_data::Canvas::Local,
            visual: None,
            frame_size: (320, 180),
            origin: [0.5, 0.5],
        };
        (p, hm)
    }

    fn opts(units: MotionUnits, origin: Origin) -> ClipPrepOptions {
        ClipPrepOptions {
            max_len: 6,
            motion_units: units,
            image_size: Some([24, 14]),
            glimpse: None,
            npy_channels: None,
            origin,
        }
    }

    #[test]
    fn homographies_stay_consistent_with_the_moved_frames_in_both_units() {
        for (units, scale) in [(MotionUnits::Normalised, (1.0, 1.0)), (MotionUnits::Pixels, (320.0, 180.0))] {
            let (p, hm) = prepared(scale);
            for d in [
                Draw { flip: true, shift: [0.0, 0.0] },
                Draw { flip: false, shift: [0.125, -1.0 / 14.0] },
                Draw { flip: true, shift: [-1.0 / 24.0, 2.0 / 14.0] },
            ] {
                let q = apply(&p, &d, &opts(units, Origin::CanvasCentre));
                let a = d.matrix(scale);
                let moved: Homography =
                    std::array::from_fn(|i| std::array::from_fn(|j| q.motion[i * 3 + j] as f64));
                // A frame point x lands on the canvas at H·x; moved, A·x lands at A·H·x.
                for x in [[0.3 * scale.0, 0.6 * scale.1], [0.9 * scale.0, 0.1 * scale.1]] {
                    let want = apply_h(&a, apply_h(&hm, x));
                    let got = apply_h(&moved, apply_h(&a, x));
                    for k in 0..2 {
                        assert!(
                            (want[k] - got[k]).abs() < 1e-4 * scale.0,
                            "{units:?} {d:?}: {want:?} vs {got:?}"
                        );
                    }
                }
                // Padding slots stay zero.
                assert!(q.motion[4 * 9..].iter().all(|&v| v == 0.0));
                assert!(q.traj[4 * 2..].iter().all(|&v| v == 0.0));
            }
        }
    }

    #[test]
    fn waypoints_and_the_frame_move_together() {
        let (p, _) = prepared((1.0, 1.0));
        let d = Draw { flip: true, shift: [2.0 / 24.0, 1.0 / 14.0] };
        let o = opts(MotionUnits::Normalised, Origin::CanvasCentre);
        let q = apply(&p, &d, &o);
        // Waypoint: centred c ↦ (−c_x + d_x, c_y + d_y); the goal label and the detector's
        // answer move the same way.
        let (g, f) = (q.goal.unwrap(), q.located_goal.unwrap());
        assert!((g[0] - (-0.1 + 2.0 / 24.0)).abs() < 1e-6 && (g[1] - (-0.2 + 1.0 / 14.0)).abs() < 1e-6);
        assert!((f[0] - g[0]).abs() < 1e-6 && (f[1] - g[1]).abs() < 1e-6 && f[2] == 0.7);
        assert!((q.traj[2] - (-p.traj[2] + 2.0 / 24.0)).abs() < 1e-6);
        assert!((q.traj[3] - (p.traj[3] + 1.0 / 14.0)).abs() < 1e-6);
        // The input pixel (x = 5, y = 3) of channel 1 has its centre at u = 5.5 / 24; moved,
        // u' = 1 + d_x − u = (24 + 2 − 5.5) / 24, i.e. pixel 20, and row 3 + 1.
        let (img, out) = (p.image.as_ref().unwrap(), q.image.as_ref().unwrap());
        assert_eq!(out[(14 + 4) * 24 + 20], img[(14 + 3) * 24 + 5]);
        // Uncovered pixels (the first row after a downward shift) are mid-grey.
        assert!(out[..24].iter().all(|&v| v == 0.0));
        // Mirroring twice with no shift gives the clip back.
        let m = Draw { flip: true, shift: [0.0, 0.0] };
        let back = apply(&apply(&p, &m, &o), &m, &o);
        assert_eq!(back.image, p.image);
        for (a, b) in back.traj.iter().zip(&p.traj).chain(back.motion.iter().zip(&p.motion)) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn an_origin_at_the_last_observed_point_moves_with_the_clip() {
        let (p, _) = prepared((1.0, 1.0));
        let d = Draw { flip: true, shift: [2.0 / 24.0, 1.0 / 14.0] };
        let centred = apply(&p, &d, &opts(MotionUnits::Normalised, Origin::CanvasCentre));
        // The same clip measured from its last observed point (slot 1).
        let o = [p.traj[2] + 0.5, p.traj[3] + 0.5];
        let mut rel = p.clone();
        rel.origin = o;
        for k in 0..p.n_valid {
            rel.traj[k * 2] = p.traj[k * 2] + 0.5 - o[0];
            rel.traj[k * 2 + 1] = p.traj[k * 2 + 1] + 0.5 - o[1];
        }
        let moved = apply(&rel, &d, &opts(MotionUnits::Normalised, Origin::LastObserved));
        // Absolute waypoints agree; displacements are only mirrored (the shift cancels).
        for k in 0..p.n_valid {
            for j in 0..2 {
                let a = centred.traj[k * 2 + j] + centred.origin[j];
                let b = moved.traj[k * 2 + j] + moved.origin[j];
                assert!((a - b).abs() < 1e-6, "slot {k}: {a} vs {b}");
            }
            assert!((moved.traj[k * 2] + rel.traj[k * 2]).abs() < 1e-6);
            assert!((moved.traj[k * 2 + 1] - rel.traj[k * 2 + 1]).abs() < 1e-6);
        }
        assert_eq!(moved.motion, centred.motion);
    }

    #[test]
    fn draws_are_seeded_quantised_and_off_by_default() {
        let cfg = AugmentConfig { flip: true, shift: 0.1 };
        let a = draws(&cfg, 7, 64, Some([96, 56]));
        assert_eq!(a, draws(&cfg, 7, 64, Some([96, 56])));
        assert_ne!(a, draws(&cfg, 8, 64, Some([96, 56])));
        assert!(a.iter().any(|d| d.flip) && a.iter().any(|d| !d.flip));
        for d in &a {
            assert!(d.shift[0].abs() <= 0.1 + 1e-9 && d.shift[1].abs() <= 0.1 + 1e-9);
            assert!(((d.shift[0] * 96.0) - (d.shift[0] * 96.0).round()).abs() < 1e-9);
            assert!(((d.shift[1] * 56.0) - (d.shift[1] * 56.0).round()).abs() < 1e-9);
        }
        let off = draws(&AugmentConfig::default(), 7, 8, None);
        assert!(off.iter().all(|d| !d.flip && d.shift == [0.0, 0.0]));
    }
}
