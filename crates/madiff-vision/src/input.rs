//! A frame resized into a network's (3, H, W) input: one resampler (the `image` crate's triangle
//! filter, antialiased when shrinking) with the value range as a parameter.
//! Clip preparation, the MobileNetV2 maps and the palm detector's maps all read frames through it.

use crate::backbones::mobilenet_v2::imagenet_normalise;
use image::RgbImage;

/// How a frame's 8-bit values become input values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputScale {
    /// `v / 255`, in `[0, 1]` (the palm detector's maps).
    Unit,
    /// `v / 255 − 0.5`, in `[−0.5, 0.5]` (a clip's frames as the backbones see them).
    Centred,
    /// `v / 255` normalised by ImageNet's per-channel mean and standard deviation.
    ImageNet,
}

/// `img` resized to `[w, h]` as (3, h, w) values in `scale`'s range, channel-major.
pub fn chw_input(img: &RgbImage, [w, h]: [u32; 2], scale: InputScale) -> Vec<f32> {
    let small = image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle);
    let (w, h) = (w as usize, h as usize);
    let offset = if scale == InputScale::Centred { 0.5 } else { 0.0 };
    let mut out = vec![0f32; 3 * h * w];
    for (x, y, px) in small.enumerate_pixels() {
        for c in 0..3 {
            out[(c * h + y as usize) * w + x as usize] = px.0[c] as f32 / 255.0 - offset;
        }
    }
    if scale == InputScale::ImageNet {
        imagenet_normalise(&mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scales_map_black_and_white_to_their_ranges() {
        let mut img = RgbImage::new(4, 2);
        img.put_pixel(1, 0, image::Rgb([255, 255, 255]));
        let unit = chw_input(&img, [4, 2], InputScale::Unit);
        assert_eq!((unit.len(), unit[1], unit[0]), (24, 1.0, 0.0));
        let centred = chw_input(&img, [4, 2], InputScale::Centred);
        assert_eq!((centred[1], centred[0]), (0.5, -0.5));
        let net = chw_input(&img, [4, 2], InputScale::ImageNet);
        assert!(
            (net[0] - (-0.485 / 0.229)).abs() < 1e-6 && (net[8 + 1] - (1.0 - 0.456) / 0.224).abs() < 1e-6
        );
    }

    #[test]
    fn the_layout_is_channel_major_and_the_size_is_the_target() {
        let img = RgbImage::from_fn(8, 6, |x, y| image::Rgb([x as u8 * 30, y as u8 * 40, 7]));
        let v = chw_input(&img, [4, 3], InputScale::Unit);
        assert_eq!(v.len(), 3 * 3 * 4);
        // Blue is constant, so its plane is too, whatever the filter does.
        assert!(v[24..].iter().all(|&b| (b - 7.0 / 255.0).abs() < 1e-6));
        // Red grows along x, green along y.
        assert!(v[0] < v[3] && v[12] < v[12 + 8]);
    }
}
