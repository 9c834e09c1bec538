//! DoG extrema: 26-neighbour test, quadratic sub-pixel refinement, contrast and edge rejection
//! (Lowe 2004 §4, eqs. 2-4; OpenCV `findScaleSpaceExtrema` / `adjustLocalExtrema`).

use super::scale_space::{Octave, IMG_BORDER};
use super::SiftParams;
use rayon::prelude::*;

/// Refinement iterations before a candidate is dropped (OpenCV `SIFT_MAX_INTERP_STEPS`).
const MAX_INTERP_STEPS: usize = 5;

/// A refined extremum in its octave's pixel grid.
#[derive(Clone, Copy, Debug)]
pub struct Extremum {
    /// Pyramid octave index (0 = base).
    pub octave: usize,
    /// DoG layer (1..=n_octave_layers) after refinement.
    pub layer: usize,
    /// Integer column and row after refinement.
    pub c: usize,
    /// Integer row.
    pub r: usize,
    /// Sub-pixel column in octave pixels.
    pub x: f32,
    /// Sub-pixel row in octave pixels.
    pub y: f32,
    /// |interpolated DoG| in 0..1 units.
    pub response: f32,
    /// Scale of the keypoint in octave pixels: `sigma * 2^((layer + xi) / n_layers)`.
    pub scale: f32,
}

/// Finds and refines the extrema of one octave, rows in parallel, in a deterministic order.
pub fn find_extrema(oct: &Octave, octave: usize, params: &SiftParams) -> Vec<Extremum> {
    let n = params.n_octave_layers;
    let (w, h) = (oct.gauss[0].width(), oct.gauss[0].height());
    if w < 2 * IMG_BORDER + 3 || h < 2 * IMG_BORDER + 3 {
        return Vec::new();
    }
    // Pre-threshold in 0..255 units (OpenCV: floor(0.5 * contrast / n_layers * 255)).
    let threshold = (0.5 * params.contrast_threshold / n as f64 * 255.0).floor() as f32;
    let mut out = Vec::new();
    for layer in 1..=n {
        let found: Vec<Vec<Extremum>> = (IMG_BORDER..h - IMG_BORDER)
            .into_par_iter()
            .with_min_len(8)
            .map_init(
                || (vec![0u8; w.next_multiple_of(8)], vec![0.0f32; 3 * w], None::<usize>),
                |(flags, dog_rows, last), r| {
                    let mut v = Vec::new();
                    // The layer's DoG rows r-1..=r+1 (the DoG images are never stored:
                    // D = G[layer + 1] - G[layer], computed where needed), in a ring of three
                    // rows (row y in slot y % 3): consecutive rows of a job compute one new row.
                    let (lo, hi) = (oct.gauss[layer].data(), oct.gauss[layer + 1].data());
                    let first_new = if *last == Some(r - 1) { r + 1 } else { r - 1 };
                    for y in first_new..=r + 1 {
                        let out = &mut dog_rows[(y % 3) * w..(y % 3 + 1) * w];
                        let (a, b) = (&lo[y * w..(y + 1) * w], &hi[y * w..(y + 1) * w]);
                        for ((o, &x0), &x1) in out.iter_mut().zip(a).zip(b) {
                            *o = x1 - x0;
                        }
                    }
                    *last = Some(r);
                    let rows: [&[f32]; 3] =
                        std::array::from_fn(|k| &dog_rows[((r + k - 1) % 3) * w..((r + k - 1) % 3 + 1) * w]);
                    // Vectorised pre-test against the 8 neighbours in the layer, then the full
                    // 26-neighbour test on the survivors, found 8 columns at a time.
                    layer_candidates(&rows, threshold, &mut flags[..w]);
                    flags[..IMG_BORDER].fill(0);
                    flags[w - IMG_BORDER..].fill(0);
                    let row = rows[1];
                    for (wi, word) in flags.chunks_exact(8).enumerate() {
                        let mut bits = u64::from_le_bytes(word.try_into().expect("8 bytes"));
                        while bits != 0 {
                            let c = wi * 8 + (bits.trailing_zeros() / 8) as usize;
                            bits &= !(0xffu64 << ((c - wi * 8) * 8));
                            let val = row[c];
                            if is_extremum(&oct.gauss, layer, r * w + c, w, val) {
                                if let Some(e) = refine(oct, octave, layer, r, c, params) {
                                    v.push(e);
                                }
                            }
                        }
                    }
                    v
                },
            )
            .collect();
        out.extend(found.into_iter().flatten());
    }
    out
}

/// The DoG value `G[layer + 1] - G[layer]` at flat index `i`.
#[inline(always)]
fn dog(gauss: &[crate::image::GreyImage], layer: usize, i: usize) -> f32 {
    gauss[layer + 1].data()[i] - gauss[layer].data()[i]
}

/// True if `val` (the DoG of `layer` at flat index `i`) is >= all 26 neighbours (positive) or
/// <= all (negative) in the DoG layers `layer - 1..=layer + 1`.
#[inline]
fn is_extremum(gauss: &[crate::image::GreyImage], layer: usize, i: usize, w: usize, val: f32) -> bool {
    let offs = [i - w - 1, i - w, i - w + 1, i - 1, i, i + 1, i + w - 1, i + w, i + w + 1];
    let (prev, cur, next) =
        (|j| dog(gauss, layer - 1, j), |j| dog(gauss, layer, j), |j| dog(gauss, layer + 1, j));
    if val > 0.0 {
        offs.iter().all(|&j| val >= prev(j) && val >= next(j) && (j == i || val >= cur(j)))
    } else {
        offs.iter().all(|&j| val <= prev(j) && val <= next(j) && (j == i || val <= cur(j)))
    }
}

/// Per column c of the middle row: 1 if its value exceeds `threshold` in magnitude and is the
/// maximum (positive) or minimum (negative) of its 3x3 neighbourhood in the layer (which
/// includes the pixel itself, so an extremum equals it), else 0; columns 0 and w−1 get 0.
#[inline(always)]
fn candidates_body(rows: &[&[f32]; 3], threshold: f32, flags: &mut [u8]) {
    let w = flags.len();
    if w < 3 {
        flags.fill(0);
        return;
    }
    flags[0] = 0;
    flags[w - 1] = 0;
    let (t, m, b) = (&rows[0][..w], &rows[1][..w], &rows[2][..w]);
    let out = &mut flags[1..w - 1];
    // Plain compare-and-select (DoG values are finite), which maps to single max/min
    // instructions, unlike NaN-aware `f32::max`.
    let mx = |a: f32, b: f32| if a > b { a } else { b };
    let mn = |a: f32, b: f32| if a < b { a } else { b };
    for k in 0..w - 2 {
        let hi = mx(mx(mx(t[k], t[k + 1]), t[k + 2]), mx(mx(m[k], m[k + 1]), m[k + 2]));
        let hi = mx(hi, mx(mx(b[k], b[k + 1]), b[k + 2]));
        let lo = mn(mn(mn(t[k], t[k + 1]), t[k + 2]), mn(mn(m[k], m[k + 1]), m[k + 2]));
        let lo = mn(lo, mn(mn(b[k], b[k + 1]), b[k + 2]));
        let v = m[k + 1];
        out[k] = (((v > threshold) & (v >= hi)) | ((v < -threshold) & (v <= lo))) as u8;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn candidates_avx2(rows: &[&[f32]; 3], threshold: f32, flags: &mut [u8]) {
    candidates_body(rows, threshold, flags)
}

/// [`candidates_body`] with an AVX2 build chosen at run time.
fn layer_candidates(rows: &[&[f32]; 3], threshold: f32, flags: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { candidates_avx2(rows, threshold, flags) };
        }
    }
    candidates_body(rows, threshold, flags)
}

/// Solves the 3x3 system `h x = b` by Cramer's rule; `None` if singular.
fn solve3(h: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    if d.abs() < 1e-300 || !d.is_finite() {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = h;
        for row in 0..3 {
            m[row][k] = b[row];
        }
        *xk = det(m) / d;
    }
    Some(x)
}

/// Quadratic refinement of a candidate (Lowe eq. 3), then the contrast test (eq. 4 value
/// `|D(x^)| * n_layers >= contrast_threshold`) and the edge test (`tr^2 / det < (r+1)^2 / r`).
fn refine(
    oct: &Octave,
    octave: usize,
    layer0: usize,
    r0: usize,
    c0: usize,
    p: &SiftParams,
) -> Option<Extremum> {
    let n = p.n_octave_layers;
    let (w, h) = (oct.gauss[0].width(), oct.gauss[0].height());
    let img_scale = 1.0 / 255.0f64;
    let deriv = img_scale * 0.5;
    let second = img_scale;
    let cross = img_scale * 0.25;
    let (mut layer, mut r, mut c) = (layer0 as isize, r0 as isize, c0 as isize);
    let (mut xi, mut xr, mut xc) = (0.0, 0.0, 0.0);
    let mut converged = false;
    let mut grad = [0.0; 3];
    let mut hess = [[0.0; 3]; 3];
    for _ in 0..MAX_INTERP_STEPS {
        let (l, rr, cc) = (layer as usize, r as usize, c as usize);
        let at = |dl: isize, dr: isize, dc: isize| -> f64 {
            dog(
                &oct.gauss,
                (l as isize + dl) as usize,
                (rr as isize + dr) as usize * w + (cc as isize + dc) as usize,
            ) as f64
        };
        let v2 = at(0, 0, 0) * 2.0;
        grad = [
            (at(0, 0, 1) - at(0, 0, -1)) * deriv,
            (at(0, 1, 0) - at(0, -1, 0)) * deriv,
            (at(1, 0, 0) - at(-1, 0, 0)) * deriv,
        ];
        let dxx = (at(0, 0, 1) + at(0, 0, -1) - v2) * second;
        let dyy = (at(0, 1, 0) + at(0, -1, 0) - v2) * second;
        let dss = (at(1, 0, 0) + at(-1, 0, 0) - v2) * second;
        let dxy = (at(0, 1, 1) - at(0, 1, -1) - at(0, -1, 1) + at(0, -1, -1)) * cross;
        let dxs = (at(1, 0, 1) - at(1, 0, -1) - at(-1, 0, 1) + at(-1, 0, -1)) * cross;
        let dys = (at(1, 1, 0) - at(1, -1, 0) - at(-1, 1, 0) + at(-1, -1, 0)) * cross;
        hess = [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]];
        let x = solve3(hess, grad)?;
        (xc, xr, xi) = (-x[0], -x[1], -x[2]);
        if xc.abs() < 0.5 && xr.abs() < 0.5 && xi.abs() < 0.5 {
            converged = true;
            break;
        }
        if xc.abs() > 1e6 || xr.abs() > 1e6 || xi.abs() > 1e6 {
            return None;
        }
        c += xc.round() as isize;
        r += xr.round() as isize;
        layer += xi.round() as isize;
        let b = IMG_BORDER as isize;
        if layer < 1 || layer > n as isize || c < b || c >= w as isize - b || r < b || r >= h as isize - b {
            return None;
        }
    }
    if !converged {
        return None;
    }
    let (l, rr, cc) = (layer as usize, r as usize, c as usize);
    let t = grad[0] * xc + grad[1] * xr + grad[2] * xi;
    let contr = dog(&oct.gauss, l, rr * w + cc) as f64 * img_scale + t * 0.5;
    if contr.abs() * (n as f64) < p.contrast_threshold {
        return None;
    }
    let (dxx, dyy, dxy) = (hess[0][0], hess[1][1], hess[0][1]);
    let tr = dxx + dyy;
    let det = dxx * dyy - dxy * dxy;
    let e = p.edge_threshold;
    if det <= 0.0 || tr * tr * e >= (e + 1.0) * (e + 1.0) * det {
        return None;
    }
    Some(Extremum {
        octave,
        layer: l,
        c: cc,
        r: rr,
        x: (cc as f64 + xc) as f32,
        y: (rr as f64 + xr) as f32,
        response: contr.abs() as f32,
        scale: (p.sigma * 2f64.powf((l as f64 + xi) / n as f64)) as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_are_the_3x3_extrema_above_threshold() {
        let w = 37;
        let rows_data: Vec<Vec<f32>> =
            (0..3).map(|k| (0..w).map(|c| (((k * 7 + c * 13) % 11) as f32 - 5.0) * 0.7).collect()).collect();
        let rows: [&[f32]; 3] = std::array::from_fn(|k| rows_data[k].as_slice());
        let mut flags = vec![9u8; w];
        layer_candidates(&rows, 1.0, &mut flags);
        let mut n = 0;
        for c in 0..w {
            let want = c > 0 && c < w - 1 && {
                let vals: Vec<f32> = rows.iter().flat_map(|r| r[c - 1..=c + 1].iter().copied()).collect();
                let v = rows[1][c];
                (v > 1.0 && vals.iter().all(|&x| v >= x)) || (v < -1.0 && vals.iter().all(|&x| v <= x))
            };
            assert_eq!(flags[c], want as u8, "column {c}");
            n += want as usize;
        }
        assert!(n > 0);
    }

    #[test]
    fn solve3_solves() {
        let x = solve3([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]], [3.0, 5.0, 5.0]).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12 && (x[2] - 1.0).abs() < 1e-12);
        assert!(solve3([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]], [1.0, 1.0, 1.0]).is_none());
    }
}
