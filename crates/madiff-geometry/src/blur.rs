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

/// `out[x] = k[0] s[x + r] + sum_i k[i] (s[x + r - i] + s[x + r + i])` over a padded row
/// (symmetric kernel stored from the centre outwards).
#[inline(always)]
fn hconv_body(pad: &[f32], half: &[f32], out: &mut [f32]) {
    let r = half.len() - 1;
    let w = out.len();
    let c = &pad[r..r + w];
    for (o, &v) in out.iter_mut().zip(c) {
        *o = half[0] * v;
    }
    for (i, &kw) in half.iter().enumerate().skip(1) {
        let (a, b) = (&pad[r - i..r - i + w], &pad[r + i..r + i + w]);
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o += kw * (x + y);
        }
    }
}

/// `out = k[0] rows[0] + sum_i k[i] (rows[-i] + rows[+i])` for one output row.
#[inline(always)]
fn vconv_body(rows: &[&[f32]], half: &[f32], out: &mut [f32]) {
    let r = half.len() - 1;
    for (o, &v) in out.iter_mut().zip(rows[r]) {
        *o = half[0] * v;
    }
    for (i, &kw) in half.iter().enumerate().skip(1) {
        for ((o, &x), &y) in out.iter_mut().zip(rows[r - i]).zip(rows[r + i]) {
            *o += kw * (x + y);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn hconv_avx2(pad: &[f32], half: &[f32], out: &mut [f32]) {
    hconv_body(pad, half, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn vconv_avx2(rows: &[&[f32]], half: &[f32], out: &mut [f32]) {
    vconv_body(rows, half, out)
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

fn hconv(pad: &[f32], half: &[f32], out: &mut [f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when the CPU supports AVX2 and FMA.
        return unsafe { hconv_avx2(pad, half, out) };
    }
    let _ = avx2;
    hconv_body(pad, half, out)
}

fn vconv(rows: &[&[f32]], half: &[f32], out: &mut [f32], avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is only true when the CPU supports AVX2 and FMA.
        return unsafe { vconv_avx2(rows, half, out) };
    }
    let _ = avx2;
    vconv_body(rows, half, out)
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
    let mut data = vec![0.0f32; w * h];
    if w == 0 || h == 0 {
        return GreyImage::from_parts(w, h, data);
    }
    data.par_chunks_mut(w * band).enumerate().for_each_init(
        || (vec![0.0f32; w + 2 * r], Vec::<f32>::new()),
        |(pad, tmp), (bi, out)| {
            let y0 = bi * band;
            let rows_out = out.len() / w;
            let n_in = rows_out + 2 * r;
            tmp.resize(n_in * w, 0.0);
            for t in 0..n_in {
                let row = src.row(reflect101(y0 as isize + t as isize - r as isize, h));
                pad[r..r + w].copy_from_slice(row);
                for i in 0..r {
                    pad[i] = row[reflect101(i as isize - r as isize, w)];
                    pad[r + w + i] = row[reflect101((w + i) as isize, w)];
                }
                hconv(pad, &half, &mut tmp[t * w..(t + 1) * w], avx2);
            }
            for (y, orow) in out.chunks_mut(w).enumerate() {
                let rows: Vec<&[f32]> =
                    (0..2 * r + 1).map(|ki| &tmp[(y + ki) * w..(y + ki + 1) * w]).collect();
                vconv(&rows, &half, orow, avx2);
            }
        },
    );
    GreyImage::from_parts(w, h, data)
}

/// Keeps every second pixel in both directions (the next octave's base, as in Lowe / OpenCV).
pub fn downsample2(src: &GreyImage) -> GreyImage {
    let (w, h) = (src.width().div_ceil(2).max(1), src.height().div_ceil(2).max(1));
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = src.row((2 * y).min(src.height() - 1));
        data.extend((0..w).map(|x| row[(2 * x).min(src.width() - 1)]));
    }
    GreyImage::from_parts(w, h, data)
}

/// Doubles the size with bilinear interpolation (OpenCV's `resize(..., INTER_LINEAR)` with
/// pixel-centre alignment: source coordinate `(x + 0.5) / 2 - 0.5`).
pub fn upsample2(src: &GreyImage) -> GreyImage {
    let (sw, sh) = (src.width(), src.height());
    let (w, h) = (sw * 2, sh * 2);
    let mut data = vec![0.0f32; w * h];
    let coord = |i: usize, n: usize| -> (usize, usize, f32) {
        let s = ((i as f32 + 0.5) * 0.5 - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, s - i0 as f32)
    };
    let xs: Vec<_> = (0..w).map(|x| coord(x, sw)).collect();
    data.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let (y0, y1, ay) = coord(y, sh);
        let (r0, r1) = (src.row(y0), src.row(y1));
        for (o, &(x0, x1, ax)) in out.iter_mut().zip(&xs) {
            let top = r0[x0] + (r0[x1] - r0[x0]) * ax;
            let bot = r1[x0] + (r1[x1] - r1[x0]) * ax;
            *o = top + (bot - top) * ay;
        }
    });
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
        let (w, h) = (23usize, 300usize); // several bands, borders on both axes
        let data: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 256) as f32).collect();
        let img = GreyImage::new(w, h, data).unwrap();
        let sigma = 1.9;
        let k = gaussian_kernel(sigma);
        let r = (k.len() / 2) as isize;
        let b = gaussian_blur(&img, sigma);
        for &(x, y) in &[(0usize, 0usize), (5, 31), (5, 32), (22, 150), (11, 299), (0, 64)] {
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

    #[test]
    fn resampling_sizes() {
        let img = GreyImage::filled(5, 3, 1.0);
        assert_eq!(downsample2(&img).width(), 3);
        let u = upsample2(&img);
        assert_eq!((u.width(), u.height()), (10, 6));
        assert!(u.data().iter().all(|&v| (v - 1.0).abs() < 1e-6));
    }
}
