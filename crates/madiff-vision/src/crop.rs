//! Resampling a frame into a model's input tensor: a letterboxed whole frame, or a rotated
//! square crop. Bilinear, pixel centres at half-integers, values scaled to `[0, 1]`.

use image::RgbImage;

/// How pixels outside the frame are filled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Border {
    /// Black (zero) outside the frame.
    Zero,
    /// The nearest edge pixel.
    Replicate,
}

/// Memory layout of the tensor written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Height, width, channel (TensorFlow's).
    Hwc,
    /// Channel, height, width (PyTorch's).
    Chw,
}

/// A 2-D affine map from an output pixel centre `(u, v)` to source pixel coordinates:
/// `x = a·u + b·v + c`, `y = d·u + e·v + f`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    /// The six coefficients `[a, b, c, d, e, f]`.
    pub m: [f32; 6],
}

impl Affine {
    /// Maps the point `(u, v)`.
    pub fn apply(&self, u: f32, v: f32) -> (f32, f32) {
        let m = &self.m;
        (m[0] * u + m[1] * v + m[2], m[3] * u + m[4] * v + m[5])
    }
}

/// The letterbox that fits a `width`×`height` frame into a `size`×`size` square, centred,
/// aspect kept: `scale` output pixels per frame pixel and the padding on each side as a fraction
/// of the square (`pad_x` left and right, `pad_y` top and bottom).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Letterbox {
    /// Output pixels per frame pixel.
    pub scale: f32,
    /// Horizontal padding on each side, as a fraction of the output width.
    pub pad_x: f32,
    /// Vertical padding on each side, as a fraction of the output height.
    pub pad_y: f32,
    /// The output side in pixels.
    pub size: usize,
}

impl Letterbox {
    /// The letterbox of a `width`×`height` frame into `size`×`size`.
    pub fn new(width: u32, height: u32, size: usize) -> Self {
        let (w, h) = (width as f32, height as f32);
        let scale = (size as f32 / w).min(size as f32 / h);
        let pad_x = (1.0 - w * scale / size as f32) / 2.0;
        let pad_y = (1.0 - h * scale / size as f32) / 2.0;
        Self { scale, pad_x, pad_y, size }
    }

    /// Frame pixel coordinates of a point given as a fraction `(x, y)` of the letterboxed square.
    pub fn to_frame(&self, x: f32, y: f32) -> (f32, f32) {
        let s = self.size as f32;
        ((x - self.pad_x) * s / self.scale, (y - self.pad_y) * s / self.scale)
    }

    /// The map from output pixels to frame pixels.
    pub fn affine(&self) -> Affine {
        let s = self.size as f32;
        let inv = 1.0 / self.scale;
        Affine { m: [inv, 0.0, -self.pad_x * s * inv, 0.0, inv, -self.pad_y * s * inv] }
    }
}

/// Samples `frame` through `map` into a `width`×`height`×3 tensor in `layout`, values in `[0, 1]`.
pub fn sample(
    frame: &RgbImage,
    map: &Affine,
    width: usize,
    height: usize,
    border: Border,
    layout: Layout,
) -> Vec<f32> {
    let (fw, fh) = (frame.width() as i64, frame.height() as i64);
    let raw = frame.as_raw();
    let mut out = vec![0f32; width * height * 3];
    let plane = width * height;
    // Byte offset of a source pixel, or None where the zero border applies.
    let at = |x: i64, y: i64| -> Option<usize> {
        if (x < 0 || y < 0 || x >= fw || y >= fh) && border == Border::Zero {
            return None;
        }
        Some(((y.clamp(0, fh - 1) * fw + x.clamp(0, fw - 1)) * 3) as usize)
    };
    const SCALE: f32 = 1.0 / 255.0;
    for v in 0..height {
        for u in 0..width {
            // Source position of this output pixel's centre, in pixel-centre coordinates.
            let (x, y) = map.apply(u as f32 + 0.5, v as f32 + 0.5);
            let (x, y) = (x - 0.5, y - 0.5);
            let (x0, y0) = (x.floor(), y.floor());
            let (tx, ty) = (x - x0, y - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            let taps = [
                (at(x0, y0), (1.0 - tx) * (1.0 - ty)),
                (at(x0 + 1, y0), tx * (1.0 - ty)),
                (at(x0, y0 + 1), (1.0 - tx) * ty),
                (at(x0 + 1, y0 + 1), tx * ty),
            ];
            let mut rgb = [0f32; 3];
            for (offset, w) in taps {
                if let Some(o) = offset {
                    let p = &raw[o..o + 3];
                    rgb[0] += w * p[0] as f32;
                    rgb[1] += w * p[1] as f32;
                    rgb[2] += w * p[2] as f32;
                }
            }
            match layout {
                Layout::Hwc => {
                    let i = (v * width + u) * 3;
                    out[i] = rgb[0] * SCALE;
                    out[i + 1] = rgb[1] * SCALE;
                    out[i + 2] = rgb[2] * SCALE;
                }
                Layout::Chw => {
                    let i = v * width + u;
                    out[i] = rgb[0] * SCALE;
                    out[plane + i] = rgb[1] * SCALE;
                    out[2 * plane + i] = rgb[2] * SCALE;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 10) as u8, (y * 10) as u8, 200]))
    }

    #[test]
    fn the_identity_map_returns_the_frame() {
        let f = ramp(8, 6);
        let id = Affine { m: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0] };
        let t = sample(&f, &id, 8, 6, Border::Zero, Layout::Hwc);
        for (i, p) in f.pixels().enumerate() {
            for c in 0..3 {
                assert!((t[i * 3 + c] - p[c] as f32 / 255.0).abs() < 1e-6);
            }
        }
        let chw = sample(&f, &id, 8, 6, Border::Zero, Layout::Chw);
        assert!((chw[48 + 5] - f.get_pixel(5, 0)[1] as f32 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn a_letterbox_pads_the_short_side_with_black() {
        let f = RgbImage::from_pixel(40, 20, image::Rgb([255, 255, 255]));
        let lb = Letterbox::new(40, 20, 8);
        assert!((lb.pad_x).abs() < 1e-6 && (lb.pad_y - 0.25).abs() < 1e-6);
        let t = sample(&f, &lb.affine(), 8, 8, Border::Zero, Layout::Hwc);
        let row = |r: usize| t[r * 24];
        assert_eq!(row(0), 0.0);
        assert_eq!(row(1), 0.0);
        assert!((row(3) - 1.0).abs() < 1e-6);
        assert_eq!(row(7), 0.0);
        // The square's centre is the frame's centre.
        let (x, y) = lb.to_frame(0.5, 0.5);
        assert!((x - 20.0).abs() < 1e-4 && (y - 10.0).abs() < 1e-4);
    }

    #[test]
    fn replicate_extends_the_edge() {
        let f = ramp(4, 4);
        let shift = Affine { m: [1.0, 0.0, -10.0, 0.0, 1.0, 0.0] };
        let t = sample(&f, &shift, 2, 2, Border::Replicate, Layout::Hwc);
        assert!((t[0] - 0.0).abs() < 1e-6 && (t[2] - 200.0 / 255.0).abs() < 1e-6);
    }
}
