//! The 128-d SIFT descriptor (Lowe 2004 §6; OpenCV `calcSIFTDescriptor`): a 4x4 grid of
//! 8-bin gradient-orientation histograms over a rotated window of 3 x scale per cell, with
//! trilinear interpolation and a Gaussian weight, then normalise, clip at 0.2, renormalise,
//! and quantise to bytes (x 512, saturated) as OpenCV does.
//!
//! Two passes over the window, both branch-free so that they vectorise:
//! 1. per image row, the columns inside the rotated square are an interval; one loop over it
//!    computes each sample's gradient, Gaussian weight, orientation bin and the four bilinear
//!    spatial weights of its cell quad (samples of the interval's ends that fall outside the
//!    square get weight 0);
//! 2. each sample adds `spatial weight x orientation weights` to the four cells of its quad,
//!    where the orientation weights of the 8 bins are one 8-lane vector
//!    `max(0, 1 - circular_distance(obin, k))` (the linear interpolation between the two
//!    nearest bins, wrap-around included), so a sample costs four 8-wide multiply-adds instead
//!    of eight scattered scalar updates.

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
/// Cells per side including the one-cell border that absorbs the interpolation spill.
const G: usize = D + 2;
/// Accumulator copies that consecutive samples alternate between (hides the latency of
/// read-modify-write chains on the same cell).
const COPIES: usize = 2;

/// One cell's 8 orientation bins.
type Cell = [f32; N];
/// The (D + 2) x (D + 2) cells of one accumulator copy.
type Grid = [Cell; G * G];

/// Computes the descriptor of a keypoint at sub-pixel `(x, y)` of the Gaussian image `img`,
/// keypoint angle `angle` (OpenCV convention, degrees), scale `scale` (image pixels).
/// Unlike OpenCV, the sample grid is centred on the sub-pixel position, not the rounded one.
pub fn descriptor(img: &GreyImage, x: f32, y: f32, angle: f32, scale: f32) -> [u8; DESCRIPTOR_LEN] {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Window> = std::cell::RefCell::new(Window::default());
    }
    SCRATCH.with(|s| {
        let win = &mut *s.borrow_mut();
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { descriptor_avx2(img, x, y, angle, scale, win) };
            }
        }
        descriptor_body::<false>(img, x, y, angle, scale, win)
    })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn descriptor_avx2(
    img: &GreyImage,
    x: f32,
    y: f32,
    angle: f32,
    scale: f32,
    win: &mut Window,
) -> [u8; DESCRIPTOR_LEN] {
    descriptor_body::<true>(img, x, y, angle, scale, win)
}

/// Per-sample data of one window (structure of arrays), reused across keypoints.
#[derive(Default)]
struct Window {
    /// 0, 1, 2, … (column offsets within a row interval).
    ramp: Vec<f32>,
    /// Orientation bin in [0, N].
    obin: Vec<f32>,
    /// Spatial weights x magnitude x Gaussian of the quad's cells (top-left, top-right,
    /// bottom-left, bottom-right).
    w00: Vec<f32>,
    w01: Vec<f32>,
    w10: Vec<f32>,
    w11: Vec<f32>,
    /// Index of the quad's top-left cell in the (D + 2) x (D + 2) grid.
    cell: Vec<u32>,
}

impl Window {
    /// Makes every buffer at least `n` long (contents are overwritten before use).
    fn reserve(&mut self, n: usize) {
        if self.ramp.len() < n {
            let start = self.ramp.len();
            self.ramp.extend((start..n).map(|i| i as f32));
            for v in [&mut self.obin, &mut self.w00, &mut self.w01, &mut self.w10, &mut self.w11] {
                v.resize(n, 0.0);
            }
            self.cell.resize(n, 0);
        }
    }
}

/// Window constants of one keypoint shared by all rows.
struct Frame {
    cos_t: f32,
    sin_t: f32,
    half: f32,
    exp_scale: f32,
    ori: f32,
    bins_per_deg: f32,
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// Pass-1 outputs of one row: `obin`, `w00`, `w01`, `w10`, `w11`, `cell`.
type SampleOut<'a> =
    (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [u32]);

/// Pass 1 for one row interval of `n` samples: `left/right/up/down` are the neighbours of the
/// samples, `dj0` the column offset (from the keypoint) of the first, `di` the row offset.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn row_samples(
    f: &Frame,
    (left, right, up, down): super::Neighbours<'_>,
    ramp: &[f32],
    dj0: f32,
    di: f32,
    out: SampleOut<'_>,
) {
    let n = ramp.len();
    let (obin, w00, w01, w10, w11, cell) = out;
    let (left, right, up, down) = (&left[..n], &right[..n], &up[..n], &down[..n]);
    let (obin, w00, w01, w10, w11, cell) =
        (&mut obin[..n], &mut w00[..n], &mut w01[..n], &mut w10[..n], &mut w11[..n], &mut cell[..n]);
    let (di_sin, di_cos) = (di * f.sin_t, di * f.cos_t);
    let lim = D as f32;
    for t in 0..n {
        let dj = ramp[t] + dj0;
        let c_rot = dj * f.cos_t - di_sin;
        let r_rot = dj * f.sin_t + di_cos;
        let rbin = r_rot + f.half;
        let cbin = c_rot + f.half;
        let inside = rbin > -1.0 && rbin < lim && cbin > -1.0 && cbin < lim;
        let dx = right[t] - left[t];
        let dy = up[t] - down[t];
        let gauss = fast_exp_neg((c_rot * c_rot + r_rot * r_rot) * f.exp_scale);
        let mag = (dx * dx + dy * dy).sqrt() * gauss;
        let mag = if inside { mag } else { 0.0 };
        let a = fast_atan2_deg(dy, dx);
        let o = (a - f.ori) * f.bins_per_deg;
        obin[t] = if o < 0.0 { o + N as f32 } else { o };
        // Outside samples are clamped into the grid (their weights are 0). Inside,
        // rbin, cbin > -1, so truncation of the shifted values is floor; the min guards the
        // f32 rounding of `x + 1` for x just below D.
        let rc = fmin(fmax(rbin, -1.0), lim);
        let cc = fmin(fmax(cbin, -1.0), lim);
        // SAFETY: rc + 1 and cc + 1 lie in [0, D + 1] (clamped just above; NaN maps to -1).
        let (r1, c1): (i32, i32) = unsafe { ((rc + 1.0).to_int_unchecked(), (cc + 1.0).to_int_unchecked()) };
        let r0 = (r1 - 1).min(D as i32 - 1);
        let c0 = (c1 - 1).min(D as i32 - 1);
        let rb = rbin - r0 as f32;
        let cb = cbin - c0 as f32;
        let v_r1 = mag * rb;
        let v_r0 = mag - v_r1;
        w11[t] = v_r1 * cb;
        w10[t] = v_r1 - v_r1 * cb;
        w01[t] = v_r0 * cb;
        w00[t] = v_r0 - v_r0 * cb;
        cell[t] = ((r0 + 1) * G as i32 + c0 + 1) as u32;
    }
}

/// Orientation weights of the 8 bins for a sample in bin `o` (in [0, N]).
#[inline(always)]
fn orientation_weights(o: f32) -> Cell {
    let mut v = [0.0f32; N];
    for (l, vl) in v.iter_mut().enumerate() {
        let d = (o - l as f32).abs();
        let cd = fmin(d, N as f32 - d);
        *vl = fmax(1.0 - cd, 0.0);
    }
    v
}

/// `c += w v`; `FMA` selects fused multiply-adds (only in the FMA build).
#[inline(always)]
fn add_scaled<const FMA: bool>(c: &mut Cell, w: f32, v: &Cell) {
    for l in 0..N {
        c[l] = if FMA { v[l].mul_add(w, c[l]) } else { c[l] + w * v[l] };
    }
}

/// Pass 2: accumulates samples `0..len` of `win` into `grids` (alternating copies).
#[inline(always)]
fn accumulate<const FMA: bool>(win: &Window, len: usize, grids: &mut [Grid; COPIES]) {
    let (obin, w00, w01, w10, w11, cell) = (
        &win.obin[..len],
        &win.w00[..len],
        &win.w01[..len],
        &win.w10[..len],
        &win.w11[..len],
        &win.cell[..len],
    );
    for k in 0..len {
        let v = orientation_weights(obin[k]);
        let g = &mut grids[k % COPIES];
        // Quads have their top-left cell at most at (D, D) (the min is a no-op that lets the
        // compiler drop the bounds checks of the four cells).
        let c = (cell[k] as usize).min(G * G - G - 2);
        add_scaled::<FMA>(&mut g[c], w00[k], &v);
        add_scaled::<FMA>(&mut g[c + 1], w01[k], &v);
        add_scaled::<FMA>(&mut g[c + G], w10[k], &v);
        add_scaled::<FMA>(&mut g[c + G + 1], w11[k], &v);
    }
}

/// The descriptor with a caller-provided scratch window (reused across keypoints).
#[inline(always)]
fn descriptor_body<const FMA: bool>(
    img: &GreyImage,
    x: f32,
    y: f32,
    angle: f32,
    scale: f32,
    win: &mut Window,
) -> [u8; DESCRIPTOR_LEN] {
    let mut ori = 360.0 - angle;
    if (ori - 360.0).abs() < f32::EPSILON * 360.0 {
        ori = 0.0;
    }
    let (w, h) = (img.width() as isize, img.height() as isize);
    let data = img.data();
    let (cx, cy) = (x.round() as isize, y.round() as isize);
    let (fx, fy) = (x - cx as f32, y - cy as f32);
    let hist_width = SCL_FCTR * scale;
    let diag = ((w * w + h * h) as f32).sqrt();
    let radius =
        ((hist_width * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round()).min(diag) as isize;
    let (sin_o, cos_o) = ori.to_radians().sin_cos();
    let frame = Frame {
        cos_t: cos_o / hist_width,
        sin_t: sin_o / hist_width,
        half: (D / 2) as f32 - 0.5,
        exp_scale: -1.0 / (D as f32 * D as f32 * 0.5),
        ori,
        bins_per_deg: N as f32 / 360.0,
    };
    let (cos_t, sin_t, half) = (frame.cos_t, frame.sin_t, frame.half);
    let side = (2 * radius + 1).max(0) as usize;
    win.reserve(side * side + 8);
    let mut len = 0usize;
    for i in -radius..=radius {
        let r = cy + i;
        if r <= 0 || r >= h - 1 {
            continue;
        }
        let di = i as f32 - fy;
        // rbin = sin_t * dj + (di * cos_t + half), cbin = cos_t * dj + (half - di * sin_t):
        // the columns with both in (-1, D) form an interval (widened by one for rounding; the
        // ends are masked per sample).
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
        if j1 < j0 {
            continue;
        }
        let n = (j1 - j0 + 1) as usize;
        let k0 = (r * w + cx + j0) as usize;
        let wu = w as usize;
        let (n_pad, nb) = super::neighbour_rows(data, k0, wu, n);
        let end = len + n_pad;
        row_samples(
            &frame,
            nb,
            &win.ramp[..n_pad],
            j0 as f32 - fx,
            di,
            (
                &mut win.obin[len..end],
                &mut win.w00[len..end],
                &mut win.w01[len..end],
                &mut win.w10[len..end],
                &mut win.w11[len..end],
                &mut win.cell[len..end],
            ),
        );
        let end = len + n;
        len = end;
    }
    let mut grids = [[[0.0f32; N]; G * G]; COPIES];
    accumulate::<FMA>(win, len, &mut grids);
    let mut dst = [0.0f32; DESCRIPTOR_LEN];
    for i in 0..D {
        for j in 0..D {
            let c = (i + 1) * G + j + 1;
            for k in 0..N {
                dst[(i * D + j) * N + k] = grids.iter().map(|g| g[c][k]).sum();
            }
        }
    }
    finish(&mut dst)
}

/// `exp(x)` for x <= 0 (relative error < 2e-6, mostly the f32 rounding of x log2 e): 2^(x log2 e) split into integer and fraction,
/// the fraction by a degree-6 polynomial; branch-free so that loops over it vectorise.
#[inline(always)]
#[allow(clippy::manual_clamp)] // `clamp` would keep NaN; max/min map it to -126 (see SAFETY)
pub fn fast_exp_neg(x: f32) -> f32 {
    let t = (x * std::f32::consts::LOG2_E).max(-126.0).min(0.0);
    let n = (t + 0.5).floor();
    let f = t - n;
    // 2^f on [-0.5, 0.5): Taylor coefficients of e^(f ln 2).
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5
                + f * (0.055_504_11 + f * (0.009_618_129 + f * (0.001_333_355 + f * 0.000_154_035_3)))));
    // SAFETY: n is an integer in [-126, 0] (t is clamped below, and NaN maps to -126).
    let e: i32 = unsafe { n.to_int_unchecked() };
    f32::from_bits(((e + 127) as u32) << 23) * p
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
        assert!(fast_exp_neg(-1000.0) < 1e-37);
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
    fn orientation_weights_interpolate_between_two_bins() {
        for k in 0..=800 {
            let o = k as f32 * 0.01;
            let v = orientation_weights(o);
            assert!((v.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{o}: {v:?}");
            let lo = (o.floor() as usize) % N;
            let frac = o - o.floor();
            assert!((v[lo] - (1.0 - frac)).abs() < 1e-5, "{o}: {v:?}");
            assert!((v[(lo + 1) % N] - frac).abs() < 1e-5 || frac == 0.0, "{o}: {v:?}");
            assert!(v.iter().filter(|&&x| x > 0.0).count() <= 2);
        }
    }

    /// OpenCV-style reference: every window pixel, scalar trilinear scatter into
    /// (D + 2) x (D + 2) x (N + 2) bins in f64, circular fold, then `finish`.
    fn reference(img: &GreyImage, x: f32, y: f32, angle: f32, scale: f32) -> [u8; DESCRIPTOR_LEN] {
        let ori = (360.0 - angle as f64).rem_euclid(360.0);
        let (w, h) = (img.width() as isize, img.height() as isize);
        let (cx, cy) = (x.round() as isize, y.round() as isize);
        let (fx, fy) = ((x - cx as f32) as f64, (y - cy as f32) as f64);
        let hw = 3.0 * scale as f64;
        let radius = (hw * std::f64::consts::SQRT_2 * 2.5).round() as isize;
        let (s, c) = ori.to_radians().sin_cos();
        let (cos_t, sin_t) = (c / hw, s / hw);
        let mut hist = vec![0.0f64; (D + 2) * (D + 2) * (N + 2)];
        for i in -radius..=radius {
            for j in -radius..=radius {
                let (r, col) = (cy + i, cx + j);
                if r <= 0 || r >= h - 1 || col <= 0 || col >= w - 1 {
                    continue;
                }
                let (dj, di) = (j as f64 - fx, i as f64 - fy);
                let c_rot = dj * cos_t - di * sin_t;
                let r_rot = dj * sin_t + di * cos_t;
                let (rbin, cbin) = (r_rot + 1.5, c_rot + 1.5);
                if rbin <= -1.0 || rbin >= 4.0 || cbin <= -1.0 || cbin >= 4.0 {
                    continue;
                }
                let at = |xx: isize, yy: isize| img.at(xx as usize, yy as usize) as f64;
                let dx = at(col + 1, r) - at(col - 1, r);
                let dy = at(col, r - 1) - at(col, r + 1);
                let a = dy.atan2(dx).to_degrees().rem_euclid(360.0);
                let mag = (dx * dx + dy * dy).sqrt() * (-(c_rot * c_rot + r_rot * r_rot) / 8.0).exp();
                let mut obin = (a - ori) * 8.0 / 360.0;
                let (r0, c0) = (rbin.floor(), cbin.floor());
                let mut o0 = obin.floor();
                obin -= o0;
                o0 = o0.rem_euclid(8.0);
                let (rb, cb) = (rbin - r0, cbin - c0);
                for (dr, wr) in [(0, 1.0 - rb), (1, rb)] {
                    for (dc, wc) in [(0, 1.0 - cb), (1, cb)] {
                        for (dob, wo) in [(0, 1.0 - obin), (1, obin)] {
                            let idx = (((r0 as isize + 1 + dr) * (D as isize + 2) + c0 as isize + 1 + dc)
                                * (N as isize + 2)
                                + o0 as isize
                                + dob) as usize;
                            hist[idx] += mag * wr * wc * wo;
                        }
                    }
                }
            }
        }
        let mut dst = [0.0f32; DESCRIPTOR_LEN];
        for i in 0..D {
            for j in 0..D {
                let idx = ((i + 1) * (D + 2) + j + 1) * (N + 2);
                hist[idx] += hist[idx + N];
                hist[idx + 1] += hist[idx + N + 1];
                for k in 0..N {
                    dst[(i * D + j) * N + k] = hist[idx + k] as f32;
                }
            }
        }
        finish(&mut dst)
    }

    #[test]
    fn matches_the_scalar_reference() {
        let (w, h) = (90usize, 70usize);
        let f = |x: f32, y: f32| (x * 0.37).sin() * 50.0 + (y * 0.23 + x * 0.11).cos() * 40.0 + 0.02 * x * y;
        let data: Vec<f32> = (0..w * h).map(|i| f((i % w) as f32, (i / w) as f32) + 120.0).collect();
        let img = GreyImage::new(w, h, data).unwrap();
        // Interior keypoints, keypoints at the border (window clipped), many angles and scales.
        let cases = [
            (45.3, 35.7, 0.0, 2.0),
            (45.0, 35.0, 90.0, 2.5),
            (44.6, 33.2, 33.3, 3.1),
            (40.1, 30.9, 359.99, 1.7),
            (3.2, 4.6, 200.0, 2.2),
            (86.7, 66.1, 271.5, 2.8),
            (20.5, 60.4, 123.4, 4.0),
        ];
        for &(x, y, a, s) in &cases {
            let (got, want) = (descriptor(&img, x, y, a, s), reference(&img, x, y, a, s));
            let worst = got.iter().zip(&want).map(|(&p, &q)| (p as i32 - q as i32).abs()).max().unwrap();
            assert!(worst <= 1, "({x}, {y}, {a}, {s}): max byte difference {worst}");
            assert!(got.iter().map(|&v| v as u32).sum::<u32>() > 0);
        }
    }

    #[test]
    fn portable_and_dispatched_builds_agree() {
        let (w, h) = (64usize, 64usize);
        let data: Vec<f32> = (0..w * h).map(|i| ((i * 7919 + i / w * 31) % 251) as f32).collect();
        let img = GreyImage::new(w, h, data).unwrap();
        let mut win = Window::default();
        for &(x, y, a, s) in &[(31.4, 30.2, 17.0, 2.1), (10.0, 50.5, 300.0, 3.0)] {
            let p = descriptor_body::<false>(&img, x, y, a, s, &mut win);
            let d = descriptor(&img, x, y, a, s);
            let worst = p.iter().zip(&d).map(|(&u, &v)| (u as i32 - v as i32).abs()).max().unwrap();
            assert!(worst <= 1, "max byte difference {worst}");
        }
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
