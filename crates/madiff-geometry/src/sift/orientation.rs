//! Dominant gradient orientations of a keypoint (Lowe 2004 §5; OpenCV `calcOrientationHist`):
//! a 36-bin histogram of gradient angles weighted by magnitude and a Gaussian of 1.5 x scale,
//! smoothed, with every peak >= 80 % of the highest giving one keypoint (parabolic peak fit).

use crate::image::GreyImage;

/// Histogram bins (OpenCV `SIFT_ORI_HIST_BINS`).
const BINS: usize = 36;
/// Gaussian window sigma in units of the keypoint scale (`SIFT_ORI_SIG_FCTR`).
const SIG_FCTR: f32 = 1.5;
/// Window radius in units of the keypoint scale (`SIFT_ORI_RADIUS = 3 * SIG_FCTR`).
const RADIUS_FCTR: f32 = 3.0 * SIG_FCTR;
/// Secondary peaks at least this fraction of the highest are kept (`SIFT_ORI_PEAK_RATIO`).
const PEAK_RATIO: f32 = 0.8;

/// atan2(y, x) in degrees in [0, 360), absolute error below 0.015 degrees (odd minimax
/// polynomial of degree 7 on [0, 1], octant folding).
#[inline]
pub fn fast_atan2_deg(y: f32, x: f32) -> f32 {
    const P1: f32 = 0.999_787_84 * 57.295_78;
    const P3: f32 = -0.325_808_4 * 57.295_78;
    const P5: f32 = 0.155_578_65 * 57.295_78;
    const P7: f32 = -0.044_326_556 * 57.295_78;
    let (ax, ay) = (x.abs(), y.abs());
    let a = if ax >= ay {
        let c = ay / (ax + f32::EPSILON);
        let c2 = c * c;
        (((P7 * c2 + P5) * c2 + P3) * c2 + P1) * c
    } else {
        let c = ax / (ay + f32::EPSILON);
        let c2 = c * c;
        90.0 - (((P7 * c2 + P5) * c2 + P3) * c2 + P1) * c
    };
    let a = if x < 0.0 { 180.0 - a } else { a };
    let a = if y < 0.0 { 360.0 - a } else { a };
    if a >= 360.0 {
        a - 360.0
    } else {
        a
    }
}

/// Histogram bin (rounded, wrapped) and magnitude x Gaussian weight of each gradient.
#[inline(always)]
fn bin_body(gx: &[f32], gy: &[f32], warg: &[f32], bins: &mut [u32], mags: &mut [f32]) {
    let n = bins.len();
    let (gx, gy, warg, mags) = (&gx[..n], &gy[..n], &warg[..n], &mut mags[..n]);
    for k in 0..n {
        let ori = fast_atan2_deg(gy[k], gx[k]);
        let b = (ori * (BINS as f32 / 360.0) + 0.5) as u32; // ori >= 0: round
        bins[k] = if b >= BINS as u32 { b - BINS as u32 } else { b };
        mags[k] = (gx[k] * gx[k] + gy[k] * gy[k]).sqrt() * super::descriptor::fast_exp_neg(warg[k]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn bin_avx2(gx: &[f32], gy: &[f32], warg: &[f32], bins: &mut [u32], mags: &mut [f32]) {
    bin_body(gx, gy, warg, bins, mags)
}

fn bin_gradients(gx: &[f32], gy: &[f32], warg: &[f32], bins: &mut [u32], mags: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { bin_avx2(gx, gy, warg, bins, mags) };
        }
    }
    bin_body(gx, gy, warg, bins, mags)
}

/// Orientations (OpenCV convention: `360 - histogram angle`, degrees) of a keypoint at integer
/// `(c, r)` of the Gaussian image `img`, with scale `scale` in that image's pixels.
pub fn orientations(img: &GreyImage, c: usize, r: usize, scale: f32) -> Vec<f32> {
    let radius = (RADIUS_FCTR * scale).round() as isize;
    let sigma = SIG_FCTR * scale;
    let expf = -1.0 / (2.0 * sigma * sigma);
    let (w, h) = (img.width() as isize, img.height() as isize);
    let data = img.data();
    // Gather the window's gradients, then bin them in a vectorisable pass.
    let side = (2 * radius + 1).max(0) as usize;
    let (mut gx, mut gy, mut warg) =
        (Vec::with_capacity(side * side), Vec::with_capacity(side * side), Vec::with_capacity(side * side));
    for i in -radius..=radius {
        let y = r as isize + i;
        if y <= 0 || y >= h - 1 {
            continue;
        }
        let x0 = (c as isize - radius).max(1);
        let x1 = (c as isize + radius).min(w - 2);
        for x in x0..=x1 {
            let j = x - c as isize;
            let k = (y * w + x) as usize;
            gx.push(data[k + 1] - data[k - 1]);
            gy.push(data[k - w as usize] - data[k + w as usize]);
            warg.push(((i * i + j * j) as f32) * expf);
        }
    }
    let mut bins = vec![0u32; gx.len()];
    let mut mags = vec![0.0f32; gx.len()];
    bin_gradients(&gx, &gy, &warg, &mut bins, &mut mags);
    let mut raw = [0.0f32; BINS];
    for (&b, &m) in bins.iter().zip(&mags) {
        raw[b as usize] += m;
    }
    // Smoothing [1 4 6 4 1] / 16, circular.
    let mut hist = [0.0f32; BINS];
    for (i, hv) in hist.iter_mut().enumerate() {
        let t = |d: isize| raw[(i as isize + d).rem_euclid(BINS as isize) as usize];
        *hv = (t(-2) + t(2)) * (1.0 / 16.0) + (t(-1) + t(1)) * (4.0 / 16.0) + t(0) * (6.0 / 16.0);
    }
    let omax = hist.iter().cloned().fold(0.0f32, f32::max);
    let thr = omax * PEAK_RATIO;
    let mut out = Vec::new();
    if omax <= 0.0 {
        return out;
    }
    for j in 0..BINS {
        let l = hist[(j + BINS - 1) % BINS];
        let rr = hist[(j + 1) % BINS];
        if hist[j] > l && hist[j] > rr && hist[j] >= thr {
            let mut bin = j as f32 + 0.5 * (l - rr) / (l - 2.0 * hist[j] + rr);
            if bin < 0.0 {
                bin += BINS as f32;
            } else if bin >= BINS as f32 {
                bin -= BINS as f32;
            }
            let mut angle = 360.0 - (360.0 / BINS as f32) * bin;
            if (angle - 360.0).abs() < f32::EPSILON * 360.0 {
                angle = 0.0;
            }
            out.push(angle);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_matches_std() {
        for k in 0..3600 {
            let t = k as f32 * 0.1f32.to_radians();
            for rad in [0.01f32, 1.0, 300.0] {
                let (y, x) = (rad * t.sin(), rad * t.cos());
                let want = y.atan2(x).to_degrees().rem_euclid(360.0);
                let got = fast_atan2_deg(y, x);
                let diff = (got - want).abs().min(360.0 - (got - want).abs());
                assert!(diff < 0.015, "angle {t}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn ramp_gives_its_gradient_direction() {
        // Intensity grows to the right: gradient angle 0, keypoint angle 360 - 0 -> 0.
        let w = 41;
        let data: Vec<f32> = (0..w * w).map(|i| (i % w) as f32 * 2.0).collect();
        let img = GreyImage::new(w, w, data).unwrap();
        let o = orientations(&img, 20, 20, 2.0);
        assert_eq!(o.len(), 1);
        assert!(o[0].abs() < 1.0 || (o[0] - 360.0).abs() < 1.0, "{o:?}");
        // Intensity grows downwards: dy = up - down < 0, histogram angle 270, keypoint 90.
        let data: Vec<f32> = (0..w * w).map(|i| (i / w) as f32 * 2.0).collect();
        let o = orientations(&GreyImage::new(w, w, data).unwrap(), 20, 20, 2.0);
        assert!((o[0] - 90.0).abs() < 1.0, "{o:?}");
    }
}
