//! Separable Gaussian blur (rows in parallel, vectorisable inner loops), 2x up- and downsampling.

use crate::image::GreyImage;
use rayon::prelude::*;

/// The sampled, normalised 1-D Gaussian for `sigma`, radius `round(4 sigma)` as OpenCV's
/// `getGaussianKernel` for float images (`ksize = round(sigma * 4 * 2 + 1) | 1`).
pub fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let ksize = (((sigma * 8.0 + 1.0).round() as usize) | 1).max(3);
    let r = (ksize / 2) as isize;
    let s2 = 2.0 * sigma * sigma;
    let mut k: Vec<f64> = (-r..=r).map(|i| (-((i * i) as f64) / s2).exp()).collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k.into_iter().map(|v| v as f32).collect()
}

/// Index reflection without repeating the edge pixel (OpenCV's `BORDER_REFLECT_101`), valid
/// for any offset (folds repeatedly; a 1-pixel line maps everything to 0).
#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as isize;
    let period = 2 * (n - 1);
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

/// Output columns `x..x + B` of `out = k[0] taps[r] + sum_i k[i] (taps[r - i] + taps[r + i])`
/// (symmetric kernel stored from the centre outwards), accumulated in registers over all taps
/// and stored once. `FMA` selects fused multiply-adds (only in the FMA build).
#[inline(always)]
fn conv_block<const B: usize, const FMA: bool>(taps: &[&[f32]], half: &[f32], x: usize, out: &mut [f32]) {
    let r = half.len() - 1;
    debug_assert!(taps.len() == 2 * r + 1 && x + B <= out.len());
    // SAFETY (all `get_unchecked` below): `conv_body` checked that there are 2r + 1 taps, each
    // at least `out.len()` long, and `x + B <= out.len()`.
    let tap = |j: usize| unsafe { taps.get_unchecked(j).get_unchecked(x..x + B) };
    let mut acc = [0.0f32; B];
    let c = tap(r);
    for l in 0..B {
        acc[l] = half[0] * c[l];
    }
    #[allow(clippy::needless_range_loop)] // i indexes the taps on both sides and the kernel
    for i in 1..r + 1 {
        let (a, b) = (tap(r - i), tap(r + i));
        let k = half[i];
        for l in 0..B {
            acc[l] = if FMA { (a[l] + b[l]).mul_add(k, acc[l]) } else { acc[l] + k * (a[l] + b[l]) };
        }
    }
    out[x..x + B].copy_from_slice(&acc);
}

/// One output row of a 1-D convolution: `taps[j][x]` is the source sample at offset `j − r`
/// of output `x` (shifted slices of a padded row for the horizontal pass, whole rows for the
/// vertical pass). Blocks of 64 columns, then 8, then single columns.
#[inline(always)]
fn conv_body<const FMA: bool>(taps: &[&[f32]], half: &[f32], out: &mut [f32]) {
    let w = out.len();
    assert!(!half.is_empty() && taps.len() == 2 * half.len() - 1 && taps.iter().all(|t| t.len() >= w));
    let mut x = 0;
    while x + 64 <= w {
        conv_block::<64, FMA>(taps, half, x, out);
        x += 64;
    }
    while x + 8 <= w {
        conv_block::<8, FMA>(taps, half, x, out);
        x += 8;
    }
    while x < w {
        conv_block::<1, FMA>(taps, half, x, out);
        x += 1;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn conv_avx2(taps: &[&[f32]], half: &[f32], out: &mut [f32]) {
    conv_body::<true>(taps, half, out)
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// [`conv_body`] with the AVX2 + FMA build where `avx2` says the CPU has it.
fn conv(taps: &[&[f32]], half: &[f32], out: &mut [f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when the CPU supports AVX2 and FMA.
        return unsafe { conv_avx2(taps, half, out) };
    }
    let _ = avx2;
    conv_body::<false>(taps, half, out)
}

/// The horizontal pass of one row (reflect-101 borders). The interior columns `r..w - r` read
/// the row itself; only the `r` columns at each end go through a small reflected copy of the
/// row's ends (`pad`, at least `w + 2r` long, is scratch). Rows too short for that are padded
/// whole.
fn hconv_row(row: &[f32], half: &[f32], pad: &mut [f32], out: &mut [f32], avx2: bool) {
    let (w, r) = (row.len(), half.len() - 1);
    let reflect = |i: isize| row[reflect101(i, w)];
    if w < 4 * r + 8 {
        for (t, p) in pad[..w + 2 * r].iter_mut().enumerate() {
            *p = reflect(t as isize - r as isize);
        }
        let taps: Vec<&[f32]> = (0..2 * r + 1).map(|j| &pad[j..j + w]).collect();
        return conv(&taps, half, out, avx2);
    }
    let n = w - 2 * r;
    let taps: Vec<&[f32]> = (0..2 * r + 1).map(|j| &row[j..j + n]).collect();
    conv(&taps, half, &mut out[r..w - r], avx2);
    // Left end: outputs 0..r read source columns -r..2r; right end: outputs w-r..w read
    // w-2r..w+r.
    for (start, o0) in [(-(r as isize), 0usize), ((w - 2 * r) as isize, w - r)] {
        for (t, p) in pad[..3 * r].iter_mut().enumerate() {
            *p = reflect(start + t as isize);
        }
        let taps: Vec<&[f32]> = (0..2 * r + 1).map(|j| &pad[j..j + r]).collect();
        conv(&taps, half, &mut out[o0..o0 + r], avx2);
    }
}

/// Blurs `src` with a Gaussian of `sigma` (reflect-101 borders). Bands of output rows are
/// processed in parallel; each band runs the horizontal pass on the rows it needs into a small
/// buffer and then the vertical pass from it, so no full-size intermediate image is written.
/// The inner loops run on AVX2 where the CPU has it.
pub fn gaussian_blur(src: &GreyImage, sigma: f64) -> GreyImage {
    let (w, h) = (src.width(), src.height());
    let k = gaussian_kernel(sigma);
    let r = k.len() / 2;
    let half: Vec<f32> = k[r..].to_vec();
    let avx2 = has_avx2();
    let band = (h / (2 * rayon::current_num_threads().max(1))).clamp(32, 256).max(1);
    if w == 0 || h == 0 {
        return GreyImage::from_parts(w, h, Vec::new());
    }
    thread_local! {
        /// Per-thread padded row and horizontal-pass band, reused across calls.
        static BAND: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    }
    // Every element is written below (the bands tile the image).
    let mut data = crate::buffers::take(w * h);
    data.par_chunks_mut(w * band).enumerate().for_each(|(bi, out)| {
        BAND.with(|scratch| {
            let (pad, tmp) = &mut *scratch.borrow_mut();
            if pad.len() < w + 2 * r {
                pad.resize(w + 2 * r, 0.0);
            }
            let pad = &mut pad[..w + 2 * r];
            let y0 = bi * band;
            let rows_out = out.len() / w;
            let n_in = rows_out + 2 * r;
            if tmp.len() < n_in * w {
                tmp.resize(n_in * w, 0.0);
            }
            for t in 0..n_in {
                let row = src.row(reflect101(y0 as isize + t as isize - r as isize, h));
                hconv_row(row, &half, pad, &mut tmp[t * w..(t + 1) * w], avx2);
            }
            let mut rows: Vec<&[f32]> = Vec::with_capacity(2 * r + 1);
            for (y, orow) in out.chunks_mut(w).enumerate() {
                rows.clear();
                rows.extend((0..2 * r + 1).map(|ki| &tmp[(y + ki) * w..(y + ki + 1) * w]));
                conv(&rows, &half, orow, avx2);
            }
        })
    });
    GreyImage::from_parts(w, h, data)
}

/// Keeps every second pixel in both directions (the next octave's base, as in Lowe / OpenCV).
pub fn downsample2(src: &GreyImage) -> GreyImage {
    let (w, h) = (src.width().div_ceil(2).max(1), src.height().div_ceil(2).max(1));
    let mut data = crate::buffers::take(w * h);
    for (y, out) in data.chunks_exact_mut(w).enumerate() {
        let row = src.row((2 * y).min(src.height() - 1));
        for (x, o) in out.iter_mut().enumerate() {
            *o = row[(2 * x).min(src.width() - 1)];
        }
    }
    GreyImage::from_parts(w, h, data)
}

/// Doubles the size with bilinear interpolation (OpenCV's `resize(..., INTER_LINEAR)` with
/// pixel-centre alignment: source coordinate `(x + 0.5) / 2 - 0.5`, edges replicated). The
/// weights are fixed: output `2i` is `0.25 s[i-1] + 0.75 s[i]`, output `2i+1` is
/// `0.75 s[i] + 0.25 s[i+1]`, in both directions; rows are interpolated horizontally once,
/// then pairs of them vertically.
pub fn upsample2(src: &GreyImage) -> GreyImage {
    let (sw, sh) = (src.width(), src.height());
    let (w, h) = (sw * 2, sh * 2);
    if w == 0 || h == 0 {
        return GreyImage::from_parts(w, h, Vec::new());
    }
    // Horizontal pass: every source row doubled.
    let mut wide = crate::buffers::take(w * sh); // every element is written below
    wide.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let row = src.row(y);
        for (i, pair) in out.chunks_exact_mut(2).enumerate() {
            let (l, c, r) = (row[i.saturating_sub(1)], row[i], row[(i + 1).min(sw - 1)]);
            pair[0] = 0.25 * l + 0.75 * c;
            pair[1] = 0.75 * c + 0.25 * r;
        }
    });
    // Vertical pass.
    let mut data = crate::buffers::take(w * h); // every element is written below
    data.par_chunks_mut(2 * w).enumerate().for_each(|(j, out)| {
        let wr = |k: usize| &wide[k * w..(k + 1) * w];
        let (up, c, dn) = (wr(j.saturating_sub(1)), wr(j), wr((j + 1).min(sh - 1)));
        let (even, odd) = out.split_at_mut(w);
        for ((o, &u), &m) in even.iter_mut().zip(up).zip(c) {
            *o = 0.25 * u + 0.75 * m;
        }
        for ((o, &m), &d) in odd.iter_mut().zip(c).zip(dn) {
            *o = 0.75 * m + 0.25 * d;
        }
    });
    crate::buffers::give(wide);
    GreyImage::from_parts(w, h, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_normalised_and_symmetric() {
        let k = gaussian_kernel(1.6);
        assert_eq!(k.len(), 15); // round(1.6 * 8 + 1) | 1
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!((k[0] - k[14]).abs() < 1e-9);
    }

    #[test]
    fn reflect101_folds() {
        assert_eq!(reflect101(-1, 5), 1);
        assert_eq!(reflect101(5, 5), 3);
        assert_eq!(reflect101(-9, 3), 1);
        assert_eq!(reflect101(7, 1), 0);
    }

    #[test]
    fn blur_keeps_constant_images_and_mass() {
        let img = GreyImage::filled(7, 3, 42.0);
        let b = gaussian_blur(&img, 2.0);
        assert!(b.data().iter().all(|&v| (v - 42.0).abs() < 1e-3));
        let mut d = vec![0.0; 31 * 31];
        d[15 * 31 + 15] = 1.0;
        let b = gaussian_blur(&GreyImage::new(31, 31, d).unwrap(), 1.5);
        assert!((b.data().iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert!(b.at(15, 15) > b.at(16, 15) && b.at(16, 15) > b.at(17, 15));
    }

    #[test]
    fn banded_blur_matches_a_direct_convolution() {
        // Non-separable reference: out(x, y) = sum k_i k_j src(reflect(x + j), reflect(y + i)).
        // Several bands and borders on both axes; widths exercising 32-, 8- and 1-column blocks.
        for (w, h) in [(23usize, 300usize), (77, 40)] {
            let data: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 256) as f32).collect();
            let img = GreyImage::new(w, h, data).unwrap();
            let sigma = 1.9;
            let k = gaussian_kernel(sigma);
            let r = (k.len() / 2) as isize;
            let b = gaussian_blur(&img, sigma);
            for &(x, y) in &[
                (0usize, 0usize),
                (5, 31),
                (5, 32),
                (22, 15),
                (11, 39),
                (0, 64),
                (40, 20),
                (76, 39),
                (63, 1),
            ] {
                if x >= w || y >= h {
                    continue;
                }
                let mut want = 0.0f64;
                for i in -r..=r {
                    for j in -r..=r {
                        let (sx, sy) = (reflect101(x as isize + j, w), reflect101(y as isize + i, h));
                        want += (k[(i + r) as usize] * k[(j + r) as usize]) as f64 * img.at(sx, sy) as f64;
                    }
                }
                assert!((b.at(x, y) as f64 - want).abs() < 1e-2, "({x}, {y}): {} vs {want}", b.at(x, y));
            }
        }
    }

    #[test]
    fn upsampling_is_pixel_centre_bilinear() {
        let (sw, sh) = (7usize, 5usize);
        let data: Vec<f32> = (0..sw * sh).map(|i| ((i * 37) % 101) as f32).collect();
        let img = GreyImage::new(sw, sh, data).unwrap();
        let u = upsample2(&img);
        let coord = |i: usize, n: usize| {
            let s = ((i as f32 + 0.5) * 0.5 - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(n - 1);
            (i0, (i0 + 1).min(n - 1), s - i0 as f32)
        };
        for y in 0..2 * sh {
            for x in 0..2 * sw {
                let ((x0, x1, ax), (y0, y1, ay)) = (coord(x, sw), coord(y, sh));
                let top = img.at(x0, y0) + (img.at(x1, y0) - img.at(x0, y0)) * ax;
                let bot = img.at(x0, y1) + (img.at(x1, y1) - img.at(x0, y1)) * ax;
                let want = top + (bot - top) * ay;
                assert!((u.at(x, y) - want).abs() < 1e-3, "({x}, {y}): {} vs {want}", u.at(x, y));
            }
        }
    }

    #[test]
    fn resampling_sizes() {
        let img = GreyImage::filled(5, 3, 1.0);
        assert_eq!(downsample2(&img).width(), 3);
        let u = upsample2(&img);
        assert_eq!((u.width(), u.height()), (10, 6));
        assert!(u.data().iter().all(|&v| (v - 1.0).abs() < 1e-6));
    }
}
