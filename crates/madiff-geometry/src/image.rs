//! Grey f32 images (values 0..255, as OpenCV's SIFT sees 8-bit input), loading and resizing.

use crate::error::{GeometryError, Result};
use std::path::Path;

/// A single-channel image, row-major, intensities in 0..=255 (f32).
#[derive(Clone, Debug, PartialEq)]
pub struct GreyImage {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl GreyImage {
    /// Wraps a row-major buffer; fails if `data.len() != width * height` or a value is not finite.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        if width.checked_mul(height) != Some(data.len()) {
            return Err(GeometryError::BadImage {
                what: "GreyImage::new".into(),
                message: format!("{width}x{height} needs {} values, got {}", width * height, data.len()),
            });
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(GeometryError::BadImage {
                what: "GreyImage::new".into(),
                message: format!("pixel ({}, {}) is not finite", i % width.max(1), i / width.max(1)),
            });
        }
        Ok(Self { width, height, data })
    }

    /// Wraps a buffer known to be consistent (crate-internal fast path of the filters).
    pub(crate) fn from_parts(width: usize, height: usize, data: Vec<f32>) -> Self {
        debug_assert_eq!(width * height, data.len());
        Self { width, height, data }
    }

    /// Gives up the pixel buffer (row-major).
    pub(crate) fn into_data(self) -> Vec<f32> {
        self.data
    }

    /// An image filled with one value.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Self { width, height, data: vec![value; width * height] }
    }

    /// From 8-bit grey pixels.
    pub fn from_luma8(width: usize, height: usize, pixels: &[u8]) -> Result<Self> {
        Self::new(width, height, pixels.iter().map(|&p| p as f32).collect())
    }

    /// From interleaved 8-bit RGB, converted with OpenCV's weights
    /// (`cvtColor` RGB2GRAY: Y = 0.299 R + 0.587 G + 0.114 B), as the reference pipelines
    /// convert the decoded frames before SIFT.
    pub fn from_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Self> {
        if width.checked_mul(height).and_then(|n| n.checked_mul(3)) != Some(rgb.len()) {
            return Err(GeometryError::BadImage {
                what: "GreyImage::from_rgb8".into(),
                message: format!(
                    "{width}x{height} RGB needs {} bytes, got {}",
                    width * height * 3,
                    rgb.len()
                ),
            });
        }
        let data = rgb
            .chunks_exact(3)
            .map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).round())
            .collect();
        Ok(Self { width, height, data })
    }

    /// Converts any decoded image (alpha ignored; 16-bit scaled to 0..255).
    pub fn from_dynamic(img: &image::DynamicImage) -> Self {
        match img {
            image::DynamicImage::ImageLuma8(g) => {
                let (w, h) = g.dimensions();
                Self {
                    width: w as usize,
                    height: h as usize,
                    data: g.as_raw().iter().map(|&p| p as f32).collect(),
                }
            }
            other => {
                let rgb = other.to_rgb8();
                let (w, h) = rgb.dimensions();
                Self::from_rgb8(w as usize, h as usize, rgb.as_raw()).expect("rgb8 buffer matches its size")
            }
        }
    }

    /// Loads a PNG or JPEG file; a missing, corrupt or empty file is an error naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| GeometryError::Io { path: path.into(), source })?;
        let img = image::load_from_memory(&bytes)
            .map_err(|e| GeometryError::Decode { path: path.into(), message: e.to_string() })?;
        let grey = Self::from_dynamic(&img);
        if grey.width == 0 || grey.height == 0 {
            return Err(GeometryError::BadImage {
                what: path.display().to_string(),
                message: "image has no pixels".into(),
            });
        }
        Ok(grey)
    }

    /// Writes an 8-bit grey PNG (values rounded and clamped to 0..=255) through a temporary
    /// file in the same folder, renamed into place.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let px: Vec<u8> = self.data.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect();
        let img = image::GrayImage::from_raw(self.width as u32, self.height as u32, px).ok_or_else(|| {
            GeometryError::BadImage {
                what: path.display().to_string(),
                message: "size does not fit a PNG".into(),
            }
        })?;
        let io = |source| GeometryError::Io { path: path.into(), source };
        let file = madiff_files::AtomicFile::new(path).map_err(io)?;
        img.save_with_format(file.path(), image::ImageFormat::Png).map_err(|e| GeometryError::Decode {
            path: path.into(),
            message: format!("cannot encode PNG: {e}"),
        })?;
        file.commit(false).map_err(io)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The row-major pixels.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Mutable row-major pixels.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Pixel at column `x`, row `y` (panics out of bounds, like slice indexing).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// One row.
    #[inline]
    pub fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Bilinear sample at a sub-pixel position (pixel centres at integers), clamped at borders.
    pub fn sample_bilinear(&self, x: f32, y: f32) -> f32 {
        let xf = x.clamp(0.0, (self.width - 1) as f32);
        let yf = y.clamp(0.0, (self.height - 1) as f32);
        let x0 = xf.floor() as usize;
        let y0 = yf.floor() as usize;
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let ax = xf - x0 as f32;
        let ay = yf - y0 as f32;
        let top = self.at(x0, y0) * (1.0 - ax) + self.at(x1, y0) * ax;
        let bottom = self.at(x0, y1) * (1.0 - ax) + self.at(x1, y1) * ax;
        top * (1.0 - ay) + bottom * ay
    }

    /// Shrinks by `factor` (> 1) with area averaging (like OpenCV's `INTER_AREA`), so that
    /// downscaled frames are not aliased. Output size is `round(w / factor)` x `round(h / factor)`
    /// (at least 1). Pixel centres map as `x_small = (x + 0.5) / factor - 0.5`.
    pub fn downscale(&self, factor: f64) -> Self {
        if factor <= 1.0 {
            return self.clone();
        }
        let nw = ((self.width as f64 / factor).round() as usize).max(1);
        let nh = ((self.height as f64 / factor).round() as usize).max(1);
        let sx = self.width as f64 / nw as f64;
        let sy = self.height as f64 / nh as f64;
        // Per output column: the source columns it covers with their overlap weights.
        let spans = |n: usize, s: f64, limit: usize| -> Vec<Vec<(usize, f32)>> {
            (0..n)
                .map(|i| {
                    let a = i as f64 * s;
                    let b = ((i + 1) as f64 * s).min(limit as f64);
                    let mut v = Vec::new();
                    let mut k = a.floor() as usize;
                    while (k as f64) < b && k < limit {
                        let lo = a.max(k as f64);
                        let hi = b.min(k as f64 + 1.0);
                        if hi > lo {
                            v.push((k, ((hi - lo) / (b - a)) as f32));
                        }
                        k += 1;
                    }
                    v
                })
                .collect()
        };
        let xs = spans(nw, sx, self.width);
        let ys = spans(nh, sy, self.height);
        let mut data = vec![0.0f32; nw * nh];
        let mut tmp = vec![0.0f32; nw];
        for (oy, yspan) in ys.iter().enumerate() {
            let out = &mut data[oy * nw..(oy + 1) * nw];
            for &(sy, wy) in yspan {
                let src = self.row(sy);
                for (t, xspan) in tmp.iter_mut().zip(&xs) {
                    *t = xspan.iter().map(|&(sx, wx)| src[sx] * wx).sum();
                }
                for (o, t) in out.iter_mut().zip(&tmp) {
                    *o += t * wy;
                }
            }
        }
        Self { width: nw, height: nh, data }
    }

    /// Smallest and largest pixel value (0, 0 for an empty image).
    pub fn min_max(&self) -> (f32, f32) {
        if self.data.is_empty() {
            return (0.0, 0.0);
        }
        self.data.iter().fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_rejects_wrong_length_and_nan() {
        assert!(GreyImage::new(3, 2, vec![0.0; 5]).is_err());
        let mut v = vec![0.0; 6];
        v[4] = f32::NAN;
        let e = GreyImage::new(3, 2, v).unwrap_err().to_string();
        assert!(e.contains("(1, 1)"), "{e}");
    }

    #[test]
    fn rgb_uses_opencv_weights() {
        let g = GreyImage::from_rgb8(1, 1, &[255, 0, 0]).unwrap();
        assert_eq!(g.at(0, 0), 76.0); // round(0.299 * 255)
    }

    #[test]
    fn downscale_averages_blocks() {
        let img = GreyImage::new(4, 2, vec![0., 2., 4., 6., 0., 2., 4., 6.]).unwrap();
        let d = img.downscale(2.0);
        assert_eq!((d.width(), d.height()), (2, 1));
        assert_eq!(d.data(), &[1.0, 5.0]);
    }

    #[test]
    fn load_reports_missing_and_corrupt_files() {
        let dir = std::env::temp_dir().join(format!("madiff-geom-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.png");
        assert!(GreyImage::load(&missing).unwrap_err().to_string().contains("missing.png"));
        let img = GreyImage::new(3, 2, vec![0.0, 100.4, 255.0, 7.0, 300.0, -4.0]).unwrap();
        let png = dir.join("round.png");
        img.save_png(&png).unwrap();
        assert_eq!(GreyImage::load(&png).unwrap().data(), &[0.0, 100.0, 255.0, 7.0, 255.0, 0.0]);
        let corrupt = dir.join("corrupt.png");
        std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let e = GreyImage::load(&corrupt).unwrap_err().to_string();
        assert!(e.contains("corrupt.png") && e.contains("decode"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
