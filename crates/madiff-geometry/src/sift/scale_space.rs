//! The Gaussian scale space and its differences (Lowe 2004, §3; OpenCV `buildGaussianPyramid`,
//! `buildDoGPyramid`).

use super::SiftParams;
use crate::blur::{downsample2, gaussian_blur, upsample2};
use crate::image::GreyImage;

/// Blur assumed already present in the input image (Lowe's 0.5, OpenCV `SIFT_INIT_SIGMA`).
const INIT_SIGMA: f64 = 0.5;

/// Keypoints closer than this to an octave's border are not searched (OpenCV `SIFT_IMG_BORDER`).
pub const IMG_BORDER: usize = 5;

/// One octave: `n_octave_layers + 3` Gaussian images. Its `n_octave_layers + 2` DoG images
/// `gauss[i + 1] - gauss[i]` are not stored: the extrema search computes them where it needs
/// them (the same f32 subtraction, so the same values), which saves writing and reading five
/// full-size images per octave.
pub struct Octave {
    /// Gaussian-blurred images of increasing scale, all the same size.
    pub gauss: Vec<GreyImage>,
}

/// The whole pyramid; octave 0 is the (optionally 2x upsampled) base image.
pub struct ScaleSpace {
    /// Octaves from finest to coarsest.
    pub octaves: Vec<Octave>,
    /// -1 if the base was upsampled 2x, else 0 (OpenCV's `firstOctave`).
    pub first_octave: i32,
}

/// Incremental blur sigmas of one octave: `sig[0] = sigma`, then
/// `sig[i] = sqrt(s_i^2 - s_{i-1}^2)` with `s_i = sigma * 2^(i / n_layers)`.
pub fn layer_sigmas(params: &SiftParams) -> Vec<f64> {
    let n = params.n_octave_layers;
    let k = 2f64.powf(1.0 / n as f64);
    let mut sig = vec![params.sigma; n + 3];
    for (i, s) in sig.iter_mut().enumerate().skip(1) {
        let prev = k.powi(i as i32 - 1) * params.sigma;
        let total = prev * k;
        *s = (total * total - prev * prev).sqrt();
    }
    sig
}

impl ScaleSpace {
    /// Builds the pyramid of `img` (values 0..255), keeping every image.
    #[cfg(test)]
    pub fn build(img: &GreyImage, params: &SiftParams) -> Self {
        Self::build_with(img, params, |_, _| {}, false)
    }

    /// Builds the pyramid, calling `visit(octave_index, &octave)` as each octave is complete.
    /// With `compact`, the Gaussian layers that orientation and descriptors never read
    /// (0, n+1, n+2) are released after the visit (emptied, indices unchanged), which keeps the
    /// peak memory, and so fresh-page zeroing, low.
    pub fn build_with(
        img: &GreyImage,
        params: &SiftParams,
        mut visit: impl FnMut(usize, &Octave),
        compact: bool,
    ) -> Self {
        let (base_src, first_octave, init) = if params.upsample {
            (upsample2(img), -1, 2.0 * INIT_SIGMA)
        } else {
            // A pool buffer (not a clone), so that it may go back to the pool afterwards.
            let mut data = crate::buffers::take(img.data().len());
            data.copy_from_slice(img.data());
            (GreyImage::from_parts(img.width(), img.height(), data), 0, INIT_SIGMA)
        };
        let sig_diff = (params.sigma * params.sigma - init * init).max(0.01).sqrt();
        let base = gaussian_blur(&base_src, sig_diff);
        crate::buffers::give(base_src.into_data());
        let (base_w, base_h) = (base.width(), base.height());
        let mut base = Some(base);
        let min_dim = base_w.min(base_h).max(1) as f64;
        let wanted = ((min_dim.log2() - 2.0).round() as i64).max(1) as usize;
        let sig = layer_sigmas(params);
        let n_gauss = params.n_octave_layers + 3;
        let mut octaves: Vec<Octave> = Vec::with_capacity(wanted);
        for o in 0..wanted {
            let first = if o == 0 {
                base.take().expect("octave 0 takes the base once")
            } else {
                let prev = &octaves[o - 1].gauss[params.n_octave_layers];
                downsample2(prev)
            };
            // An octave too small to hold a searchable pixel ends the pyramid.
            if first.width() < 2 * IMG_BORDER + 3 || first.height() < 2 * IMG_BORDER + 3 {
                if o == 0 {
                    // Keep one (unsearchable) octave so callers see a consistent structure.
                } else {
                    break;
                }
            }
            let mut gauss = Vec::with_capacity(n_gauss);
            gauss.push(first);
            for s in sig.iter().skip(1) {
                let next = gaussian_blur(gauss.last().expect("non-empty"), *s);
                gauss.push(next);
            }
            let mut oct = Octave { gauss };
            visit(o, &oct);
            if compact {
                let n = params.n_octave_layers;
                for i in [0, n + 1, n + 2] {
                    let img = std::mem::replace(&mut oct.gauss[i], GreyImage::from_parts(0, 0, Vec::new()));
                    crate::buffers::give(img.into_data());
                }
            }
            octaves.push(oct);
            if o == 0 && (base_w < 2 * IMG_BORDER + 3 || base_h < 2 * IMG_BORDER + 3) {
                break;
            }
        }
        Self { octaves, first_octave }
    }
}

impl Drop for ScaleSpace {
    /// Hands the images back to the buffer pool ([`crate::buffers`]).
    fn drop(&mut self) {
        for oct in self.octaves.drain(..) {
            for img in oct.gauss {
                crate::buffers::give(img.into_data());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmas_compose_to_the_octave_scales() {
        let p = SiftParams::default();
        let sig = layer_sigmas(&p);
        let mut total2 = sig[0] * sig[0];
        for (i, s) in sig.iter().enumerate().skip(1) {
            total2 += s * s;
            let expect = p.sigma * 2f64.powf(i as f64 / 3.0);
            assert!((total2.sqrt() - expect).abs() < 1e-9);
        }
    }

    #[test]
    fn pyramid_shapes() {
        let img = GreyImage::filled(64, 48, 10.0);
        let p = SiftParams { upsample: false, ..SiftParams::default() };
        let ss = ScaleSpace::build(&img, &p);
        assert_eq!(ss.octaves[0].gauss.len(), 6);
        assert_eq!(ss.octaves[1].gauss[0].width(), 32);
        let tiny = ScaleSpace::build(&GreyImage::filled(3, 2, 0.0), &p);
        assert_eq!(tiny.octaves.len(), 1);
    }
}
