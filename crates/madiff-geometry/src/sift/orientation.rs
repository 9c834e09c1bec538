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

/// Per-sample scratch of one window (reused across keypoints).
#[derive(Default)]
struct Scratch {
    /// 0, 1, 2, … (column offsets within a row).
    ramp: Vec<f32>,
    /// Histogram bin of each sample.
    bins: Vec<u32>,
    /// Magnitude x Gaussian weight of each sample.
    mags: Vec<f32>,
}

/// One window row: the bins (rounded, wrapped) and weighted magnitudes of its gradients, from
/// the neighbours `left/right/up/down`; `j0` is the first sample's column offset, `i2` the
/// squared row offset.
#[inline(always)]
fn row_body(
    (left, right, up, down): super::Neighbours<'_>,
    ramp: &[f32],
    j0: f32,
    i2: f32,
    expf: f32,
    bins: &mut [u32],
    mags: &mut [f32],
) {
    let n = ramp.len();
    let (left, right, up, down) = (&left[..n], &right[..n], &up[..n], &down[..n]);
    let (bins, mags) = (&mut bins[..n], &mut mags[..n]);
    for k in 0..n {
        let gx = right[k] - left[k];
        let gy = up[k] - down[k];
        let j = ramp[k] + j0;
        let ori = fast_atan2_deg(gy, gx);
        // SAFETY: ori is in [0, 360), so the value is in [0.5, 36.5).
        let b: u32 = unsafe { (ori * (BINS as f32 / 360.0) + 0.5).to_int_unchecked() };
        bins[k] = if b >= BINS as u32 { b - BINS as u32 } else { b };
        mags[k] = (gx * gx + gy * gy).sqrt() * super::descriptor::fast_exp_neg((i2 + j * j) * expf);
    }
}

/// Orientations (OpenCV convention: `360 - histogram angle`, degrees) of a keypoint at integer
/// `(c, r)` of the Gaussian image `img`, with scale `scale` in that image's pixels.
pub fn orientations(img: &GreyImage, c: usize, r: usize, scale: f32) -> Vec<f32> {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
    }
    SCRATCH.with(|s| {
        let s = &mut *s.borrow_mut();
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { orientations_avx2(img, c, r, scale, s) };
            }
        }
        orientations_body(img, c, r, scale, s)
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn orientations_avx2(img: &GreyImage, c: usize, r: usize, scale: f32, s: &mut Scratch) -> Vec<f32> {
    orientations_body(img, c, r, scale, s)
}

#[inline(always)]
fn orientations_body(img: &GreyImage, c: usize, r: usize, scale: f32, s: &mut Scratch) -> Vec<f32> {
    let radius = (RADIUS_FCTR * scale).round() as isize;
    let sigma = SIG_FCTR * scale;
    let expf = -1.0 / (2.0 * sigma * sigma);
    let (w, h) = (img.width() as isize, img.height() as isize);
    let data = img.data();
    let side = (2 * radius + 1).max(0) as usize;
    if s.ramp.len() < side + 8 {
        let start = s.ramp.len();
        s.ramp.extend((start..side + 8).map(|i| i as f32));
    }
    if s.bins.len() < side * side + 8 {
        s.bins.resize(side * side + 8, 0);
        s.mags.resize(side * side + 8, 0.0);
    }
    // Gradients of the window, one vectorised loop per row.
    let mut len = 0usize;
    let x0 = (c as isize - radius).max(1);
    let x1 = (c as isize + radius).min(w - 2);
    if x1 >= x0 {
        let n = (x1 - x0 + 1) as usize;
        let wu = w as usize;
        for i in -radius..=radius {
            let y = r as isize + i;
            if y <= 0 || y >= h - 1 {
                continue;
            }
            let k0 = (y * w + x0) as usize;
            let (n_pad, nb) = super::neighbour_rows(data, k0, wu, n);
            let end = len + n_pad;
            row_body(
                nb,
                &s.ramp[..n_pad],
                (x0 - c as isize) as f32,
                (i * i) as f32,
                expf,
                &mut s.bins[len..end],
                &mut s.mags[len..end],
            );
            let end = len + n;
            len = end;
        }
    }
    // Four alternating accumulators: neighbouring samples often share a bin.
    let mut acc = [[0.0f32; BINS]; 4];
    for (k, (&b, &m)) in s.bins[..len].iter().zip(&s.mags[..len]).enumerate() {
        acc[k & 3][b as usize] += m;
    }
    let mut raw = [0.0f32; BINS];
    for (i, v) in raw.iter_mut().enumerate() {
        *v = (acc[0][i] + acc[1][i]) + (acc[2][i] + acc[3][i]);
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
