//! The 128-d SIFT descriptor (Lowe 2004 §6; OpenCV `calcSIFTDescriptor`): a 4x4 grid of
//! 8-bin gradient-orientation histograms over a rotated window of 3 x scale per cell, with
//! trilinear interpolation and a Gaussian weight, then normalise, clip at 0.2, renormalise,
//! and quantise to bytes (x 512, saturated) as OpenCV does.

use super::orientation::fast_atan2_deg;
use crate::image::GreyImage;

/// Spatial cells per side (`SIFT_DESCR_WIDTH`).
const D: usize = 4;
/// Orientation bins per cell (`SIFT_DESCR_HIST_BINS`).
const N: usize = 8;
/// Descriptor length.
pub const DESCRIPTOR_LEN: usize = D * D * N;
/// Cell width in units of the keypoint scale (`SIFT_DESCR_SCL_FCTR`).
const SCL_FCTR: f32 = 3.0;
/// Clipping of normalised entries (`SIFT_DESCR_MAG_THR`).
const MAG_THR: f32 = 0.2;
/// Quantisation factor (`SIFT_INT_DESCR_FCTR`).
const INT_FCTR: f32 = 512.0;

/// Computes the descriptor of a keypoint at sub-pixel `(x, y)` of the Gaussian image `img`,
/// keypoint angle `angle` (OpenCV convention, degrees), scale `scale` (image pixels).
/// Unlike OpenCV, the sample grid is centred on the sub-pixel position, not the rounded one.
pub fn descriptor(img: &GreyImage, x: f32, y: f32, angle: f32, scale: f32) -> [u8; DESCRIPTOR_LEN] {
    thread_local! {
        static SCRATCH: std::cell::RefCell<(Samples, Binned)> =
            std::cell::RefCell::new((Samples::with_capacity(0), Binned::zeroed(0)));
    }
    SCRATCH.with(|s| {
        let (buf, out) = &mut *s.borrow_mut();
        descriptor_with(img, x, y, angle, scale, buf, out)
    })
}

/// [`descriptor`] with caller-provided scratch buffers (reused across keypoints).
fn descriptor_with(
    img: &GreyImage,
    x: f32,
    y: f32,
    angle: f32,
    scale: f32,
    buf: &mut Samples,
    out: &mut Binned,
) -> [u8; DESCRIPTOR_LEN] {
    let mut ori = 360.0 - angle;
    if (ori - 360.0).abs() < f32::EPSILON * 360.0 {
        ori = 0.0;
    }
    let (w, h) = (img.width() as isize, img.height() as isize);
    let data = img.data();
    let (cx, cy) = (x.round() as isize, y.round() as isize);
    let (fx, fy) = (x - cx as f32, y - cy as f32);
    let bins_per_deg = N as f32 / 360.0;
    let exp_scale = -1.0 / (D as f32 * D as f32 * 0.5);
    let hist_width = SCL_FCTR * scale;
    let diag = ((w * w + h * h) as f32).sqrt();
    let radius =
        ((hist_width * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round()).min(diag) as isize;
    let (sin_o, cos_o) = ori.to_radians().sin_cos();
    let (cos_t, sin_t) = (cos_o / hist_width, sin_o / hist_width);
    // Phase 1: gather the samples inside the rotated window (gradient and bin coordinates).
    // Per row, the columns inside the rotated square are an interval (both bin coordinates are
    // linear in the column offset), so only those are visited.
    let cap = ((2 * radius + 1) * (2 * radius + 1)) as usize;
    buf.clear(cap);
    let half = (D / 2) as f32 - 0.5;
    for i in -radius..=radius {
        let r = cy + i;
        if r <= 0 || r >= h - 1 {
            continue;
        }
        let di = i as f32 - fy;
        // rbin = sin_t * dj + (di * cos_t + half), cbin = cos_t * dj + (half - di * sin_t).
        let (mut lo, mut hi) = ((1 - cx) as f32 - fx.max(0.0) - 1.0, (w - 2 - cx) as f32 + 1.0);
        for (a, b) in [(sin_t, di * cos_t + half), (cos_t, half - di * sin_t)] {
            if a.abs() < 1e-12 {
                if b <= -1.0 || b >= D as f32 {
                    lo = f32::INFINITY;
                }
                continue;
            }
            let (t0, t1) = ((-1.0 - b) / a, (D as f32 - b) / a);
            let (t0, t1) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
            lo = lo.max(t0 + fx);
            hi = hi.min(t1 + fx);
        }
        if !(lo <= hi) {
            continue;
        }
        let j0 = (lo.floor() as isize).max(-radius).max(1 - cx);
        let j1 = (hi.ceil() as isize).min(radius).min(w - 2 - cx);
        let row = (r * w) as usize;
        for j in j0..=j1 {
            let dj = j as f32 - fx;
            let c_rot = dj * cos_t - di * sin_t;
            let r_rot = dj * sin_t + di * cos_t;
            let rbin = r_rot + half;
            let cbin = c_rot + half;
            if rbin <= -1.0 || rbin >= D as f32 || cbin <= -1.0 || cbin >= D as f32 {
                continue;
            }
            let k = row + (cx + j) as usize;
            buf.dx.push(data[k + 1] - data[k - 1]);
            buf.dy.push(data[k - w as usize] - data[k + w as usize]);
            buf.rbin.push(rbin);
            buf.cbin.push(cbin);
            buf.warg.push((c_rot * c_rot + r_rot * r_rot) * exp_scale);
        }
    }
    // Phase 2 (vectorised): orientation, magnitude x Gaussian weight, histogram cell index and
    // the three interpolation fractions of every sample.
    let len = buf.dx.len();
    out.resize(len);
    gradient_phase(buf, ori, bins_per_deg, out);
    // Phase 3: trilinear distribution into (D + 2) x (D + 2) x (N + 2) accumulators (the
    // borders absorb the interpolation spill). Two accumulator copies alternate so that
    // neighbouring samples, which hit the same bins, do not wait on each other's stores.
    const HL: usize = (D + 2) * (D + 2) * (N + 2);
    let mut hists = [[0.0f32; HL]; 2];
    let row = (D + 2) * (N + 2);
    for k in 0..len {
        let hist = &mut hists[k & 1];
        let (mag, rb, cb, ob, idx) = (out.mag[k], out.rb[k], out.cb[k], out.ob[k], out.idx[k] as usize);
        let v_r1 = mag * rb;
        let v_r0 = mag - v_r1;
        let v_rc11 = v_r1 * cb;
        let v_rc10 = v_r1 - v_rc11;
        let v_rc01 = v_r0 * cb;
        let v_rc00 = v_r0 - v_rc01;
        let v_rco111 = v_rc11 * ob;
        let v_rco101 = v_rc10 * ob;
        let v_rco011 = v_rc01 * ob;
        let v_rco001 = v_rc00 * ob;
        hist[idx] += v_rc00 - v_rco001;
        hist[idx + 1] += v_rco001;
        hist[idx + N + 2] += v_rc01 - v_rco011;
        hist[idx + N + 3] += v_rco011;
        hist[idx + row] += v_rc10 - v_rco101;
        hist[idx + row + 1] += v_rco101;
        hist[idx + row + N + 2] += v_rc11 - v_rco111;
        hist[idx + row + N + 3] += v_rco111;
    }
    let mut hist = hists[0];
    for (h, o) in hist.iter_mut().zip(hists[1].iter()) {
        *h += o;
    }
    // Fold the circular orientation spill and copy the inner cells.
    let mut dst = [0.0f32; DESCRIPTOR_LEN];
    for i in 0..D {
        for j in 0..D {
            let idx = ((i + 1) * (D + 2) + (j + 1)) * (N + 2);
            hist[idx] += hist[idx + N];
            hist[idx + 1] += hist[idx + N + 1];
            for k in 0..N {
                dst[(i * D + j) * N + k] = hist[idx + k];
            }
        }
    }
    finish(&mut dst)
}

/// Gathered window samples of one descriptor.
struct Samples {
    dx: Vec<f32>,
    dy: Vec<f32>,
    rbin: Vec<f32>,
    cbin: Vec<f32>,
    warg: Vec<f32>,
}

impl Samples {
    fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        Self { dx: v(), dy: v(), rbin: v(), cbin: v(), warg: v() }
    }

    /// Empties the buffers, keeping (and growing to) capacity `n`.
    fn clear(&mut self, n: usize) {
        for v in [&mut self.dx, &mut self.dy, &mut self.rbin, &mut self.cbin, &mut self.warg] {
            v.clear();
            v.reserve(n);
        }
    }
}

/// `exp(x)` for x <= 0 (relative error < 2e-6, mostly the f32 rounding of x log2 e): 2^(x log2 e) split into integer and fraction,
/// the fraction by a degree-6 polynomial; branch-free so that loops over it vectorise.
#[inline(always)]
pub fn fast_exp_neg(x: f32) -> f32 {
    let t = (x * std::f32::consts::LOG2_E).max(-126.0);
    let n = (t + 0.5).floor();
    let f = t - n;
    // 2^f on [-0.5, 0.5): Taylor coefficients of e^(f ln 2).
    let p = 1.0
        + f * (0.693_147_2
            + f * (0.240_226_5
                + f * (0.055_504_11 + f * (0.009_618_129 + f * (0.001_333_355 + f * 0.000_154_035_3)))));
    f32::from_bits(((n as i32 + 127) as u32) << 23) * p
}

/// Per-sample outputs of phase 2.
struct Binned {
    mag: Vec<f32>,
    rb: Vec<f32>,
    cb: Vec<f32>,
    ob: Vec<f32>,
    idx: Vec<u32>,
}

impl Binned {
    fn zeroed(n: usize) -> Self {
        Self { mag: vec![0.0; n], rb: vec![0.0; n], cb: vec![0.0; n], ob: vec![0.0; n], idx: vec![0; n] }
    }

    /// Sets the length to `n` (every element is overwritten by phase 2).
    fn resize(&mut self, n: usize) {
        for v in [&mut self.mag, &mut self.rb, &mut self.cb, &mut self.ob] {
            v.resize(n, 0.0);
        }
        self.idx.resize(n, 0);
    }
}

#[inline(always)]
fn gradient_body(buf: &Samples, ori: f32, bins_per_deg: f32, out: &mut Binned) {
    let n = out.mag.len();
    let (dx, dy, warg, rbin, cbin) =
        (&buf.dx[..n], &buf.dy[..n], &buf.warg[..n], &buf.rbin[..n], &buf.cbin[..n]);
    let (mag, rb, cb, ob, idx) =
        (&mut out.mag[..n], &mut out.rb[..n], &mut out.cb[..n], &mut out.ob[..n], &mut out.idx[..n]);
    for k in 0..n {
        let a = fast_atan2_deg(dy[k], dx[k]);
        let obin = (a - ori) * bins_per_deg;
        mag[k] = (dx[k] * dx[k] + dy[k] * dy[k]).sqrt() * fast_exp_neg(warg[k]);
        // rbin, cbin > -1 and |obin| < N + 1, so truncation of the shifted values is floor.
        // The clamp guards the f32 rounding of `x + 1` for x just below D.
        let r0 = ((rbin[k] + 1.0) as i32 - 1).min(D as i32 - 1);
        let c0 = ((cbin[k] + 1.0) as i32 - 1).min(D as i32 - 1);
        let o0 = (obin + N as f32) as i32 - N as i32;
        rb[k] = rbin[k] - r0 as f32;
        cb[k] = cbin[k] - c0 as f32;
        ob[k] = obin - o0 as f32;
        let o0w = if o0 < 0 {
            o0 + N as i32
        } else if o0 >= N as i32 {
            o0 - N as i32
        } else {
            o0
        };
        idx[k] = (((r0 + 1) * (D as i32 + 2) + c0 + 1) * (N as i32 + 2) + o0w) as u32;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gradient_avx2(buf: &Samples, ori: f32, bins_per_deg: f32, out: &mut Binned) {
    gradient_body(buf, ori, bins_per_deg, out)
}

/// Phase 2 of the descriptor, with an AVX2 build chosen at run time.
fn gradient_phase(buf: &Samples, ori: f32, bins_per_deg: f32, out: &mut Binned) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { gradient_avx2(buf, ori, bins_per_deg, out) };
        }
    }
    gradient_body(buf, ori, bins_per_deg, out)
}

/// Normalise, clip at 0.2, renormalise and quantise (Lowe §6.1).
fn finish(dst: &mut [f32; DESCRIPTOR_LEN]) -> [u8; DESCRIPTOR_LEN] {
    let nrm2: f32 = dst.iter().map(|v| v * v).sum();
    let thr = nrm2.sqrt() * MAG_THR;
    dst.iter_mut().for_each(|v| *v = v.min(thr));
    let nrm2: f32 = dst.iter().map(|v| v * v).sum();
    let scale = INT_FCTR / nrm2.sqrt().max(f32::EPSILON);
    let mut out = [0u8; DESCRIPTOR_LEN];
    for (o, v) in out.iter_mut().zip(dst.iter()) {
        *o = (v * scale).round().clamp(0.0, 255.0) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_accurate() {
        for k in 0..2000 {
            let x = -(k as f32) * 0.01;
            let (a, b) = (fast_exp_neg(x), x.exp());
            assert!((a - b).abs() <= 2e-6 * b + 1e-30, "{x}: {a} vs {b}");
        }
        assert_eq!(fast_exp_neg(-1000.0) < 1e-37, true);
    }

    #[test]
    fn finish_clips_and_normalises() {
        let mut d = [0.0f32; DESCRIPTOR_LEN];
        d[0] = 100.0;
        d[1] = 1.0;
        let q = finish(&mut d);
        // After clipping at 0.2 * norm, entry 0 = 20.0, entry 1 = 1.0; renormalised x 512.
        let n = (20.0f32 * 20.0 + 1.0).sqrt();
        assert_eq!(q[0], 255); // 511.4 saturates
        assert_eq!(q[1], (512.0 / n).round() as u8);
    }

    #[test]
    fn bins_at_the_window_edge_stay_in_range() {
        // rbin/cbin just below D once made `(x + 1) as i32 - 1` round up to D.
        let just_below = f32::from_bits(4.0f32.to_bits() - 1);
        let buf = Samples {
            dx: vec![1.0; 3],
            dy: vec![1.0; 3],
            rbin: vec![just_below, -0.999_999_9, 1.5],
            cbin: vec![just_below, just_below, -0.999_999_9],
            warg: vec![0.0; 3],
        };
        let mut out = Binned::zeroed(3);
        gradient_phase(&buf, 359.9, N as f32 / 360.0, &mut out);
        let row = ((D + 2) * (N + 2)) as u32;
        assert!(
            out.idx.iter().all(|&i| i + row + N as u32 + 3 < ((D + 2) * (D + 2) * (N + 2)) as u32),
            "{:?}",
            out.idx
        );
    }

    #[test]
    fn descriptor_rotates_with_the_image() {
        // A textured patch and the same patch rotated by 90 degrees give (nearly) the same
        // descriptor when the keypoint angle is rotated too.
        let n = 61usize;
        let f = |x: f32, y: f32| (x * 0.31).sin() * 60.0 + (y * 0.17 + x * 0.05).cos() * 50.0 + 120.0;
        let c = 30.0f32;
        let a: Vec<f32> = (0..n * n).map(|i| f((i % n) as f32 - c, (i / n) as f32 - c)).collect();
        // Rotated image: pixel (x, y) shows the original at (y', -x') about the centre.
        let b: Vec<f32> = (0..n * n).map(|i| f((i / n) as f32 - c, c - (i % n) as f32)).collect();
        let ia = GreyImage::new(n, n, a).unwrap();
        let ib = GreyImage::new(n, n, b).unwrap();
        let da = descriptor(&ia, c, c, 10.0, 2.5);
        let db0 = descriptor(&ib, c, c, 10.0, 2.5);
        let db = descriptor(&ib, c, c, 100.0, 2.5);
        let db2 = descriptor(&ib, c, c, 280.0, 2.5);
        let dist = |x: &[u8], y: &[u8]| {
            x.iter().zip(y).map(|(&p, &q)| (p as f32 - q as f32).powi(2)).sum::<f32>().sqrt()
        };
        let best = dist(&da, &db).min(dist(&da, &db2));
        assert!(best < 0.3 * dist(&da, &db0), "{best} vs {}", dist(&da, &db0));
    }
}
