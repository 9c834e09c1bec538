//! `madiff.homography`: egomotion with madiff-geometry (SIFT, ratio test, RANSAC) on images
//! given as arrays, or on a video or folder of frames.

use crate::error::{BindError, Result};
use madiff_geometry::{
    clip_homographies, estimate_images, CanvasChoice, GreyImage, PairParams, PairReport, PairResult,
};
use std::path::Path;

/// An image as NumPy hands it over: `(H, W)` grey or `(H, W, 3)` RGB, 8-bit or float (0..255).
#[derive(Debug, Clone, Copy)]
pub enum Pixels<'a> {
    /// 8-bit values.
    U8(&'a [u8]),
    /// Float values on the 0..255 scale.
    F32(&'a [f32]),
}

/// A grey image from pixels of `shape`; errors name `field`.
pub fn grey(field: &str, px: Pixels<'_>, shape: &[usize]) -> Result<GreyImage> {
    let (h, w, c) = match shape {
        [h, w] => (*h, *w, 1),
        [h, w, 3] => (*h, *w, 3),
        _ => return Err(BindError::input(field, format!("shape {shape:?}, expected (H, W) or (H, W, 3)"))),
    };
    if h == 0 || w == 0 {
        return Err(BindError::input(field, format!("shape {shape:?}: an empty image")));
    }
    let img = match (px, c) {
        (Pixels::U8(p), 1) => GreyImage::from_luma8(w, h, p),
        (Pixels::U8(p), _) => GreyImage::from_rgb8(w, h, p),
        (Pixels::F32(p), 1) => GreyImage::new(w, h, p.to_vec()),
        (Pixels::F32(p), _) => {
            crate::arrays::finite_f32(field, p)?;
            let data =
                p.chunks_exact(3).map(|q| (0.299 * q[0] + 0.587 * q[1] + 0.114 * q[2]).round()).collect();
            GreyImage::new(w, h, data)
        }
    };
    img.map_err(|e| BindError::input(field, e))
}

/// Pair parameters from the CLI's knobs (`madiff homography --downscale --threshold --seed`).
pub fn params(downscale: f64, threshold: f64, seed: u64) -> Result<PairParams> {
    if !(downscale.is_finite() && downscale >= 1.0) {
        return Err(BindError::input("downscale", format!("must be a number >= 1, got {downscale}")));
    }
    if !(threshold.is_finite() && threshold > 0.0) {
        return Err(BindError::input(
            "threshold",
            format!("must be a positive number of pixels, got {threshold}"),
        ));
    }
    let mut p = PairParams { downscale, ..PairParams::default() };
    p.ransac.threshold = threshold;
    p.ransac.seed = seed;
    Ok(p)
}

/// The homography mapping image `b`'s pixels into image `a`'s.
pub fn pair(a: &GreyImage, b: &GreyImage, params: &PairParams) -> Result<PairResult> {
    if (a.width(), a.height()) != (b.width(), b.height()) {
        return Err(BindError::input(
            "b",
            format!("{}x{} image, a is {}x{}", b.width(), b.height(), a.width(), a.height()),
        ));
    }
    Ok(estimate_images(a, b, params))
}

/// `first` or `last`.
pub fn canvas(name: &str) -> Result<CanvasChoice> {
    match name {
        "first" => Ok(CanvasChoice::First),
        "last" => Ok(CanvasChoice::Last),
        other => Err(BindError::input("canvas", format!("{other:?}: expected \"first\" or \"last\""))),
    }
}

/// Each frame's homography into the canvas frame, and a report per consecutive pair.
pub fn clip(
    frames: &[GreyImage],
    canvas: CanvasChoice,
    params: &PairParams,
) -> Result<(Vec<[[f64; 3]; 3]>, Vec<PairReport>)> {
    if frames.is_empty() {
        return Err(BindError::input("video", "no frames"));
    }
    if let Some(i) =
        frames.iter().position(|f| (f.width(), f.height()) != (frames[0].width(), frames[0].height()))
    {
        return Err(BindError::input(
            "video",
            format!(
                "frame {i} is {}x{}, frame 0 {}x{}",
                frames[i].width(),
                frames[i].height(),
                frames[0].width(),
                frames[0].height()
            ),
        ));
    }
    Ok(clip_homographies(frames, canvas, params))
}

/// As [`clip`] on a video file, a folder of frames or one image (madiff-geometry's reader,
/// as `madiff homography clip` reads).
pub fn clip_file(
    path: &Path,
    canvas: CanvasChoice,
    params: &PairParams,
) -> Result<(Vec<[[f64; 3]; 3]>, Vec<PairReport>)> {
    let reader = madiff_geometry::frames::open(path)?;
    let (stack, reports) =
        madiff_geometry::clip_homographies_stream(reader, canvas, params).map_err(|e| {
            BindError::new(crate::error::ErrorKind::InvalidInput, format!("{}: {e}", path.display()))
        })?;
    Ok((stack, reports))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured image and the same image shifted right by `dx` pixels.
    fn textured(dx: usize) -> GreyImage {
        let (w, h) = (160, 120);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 - dx as f32, (i / w) as f32);
                (127.0
                    + 60.0 * (x * 0.21).sin() * (y * 0.17).cos()
                    + 50.0 * ((x * 0.05 + y * 0.09).sin() > 0.3) as u8 as f32)
                    .round()
            })
            .collect();
        GreyImage::new(w, h, data).unwrap()
    }

    #[test]
    fn a_shift_is_recovered_and_bad_images_are_refused() {
        let p = params(1.0, 4.0, 0).unwrap();
        let r = pair(&textured(0), &textured(4), &p).unwrap();
        assert!(r.ok, "{r:?}");
        assert!((r.h[0][2] + 4.0).abs() < 0.5, "{:?}", r.h);
        assert!(grey("a", Pixels::U8(&[0; 6]), &[2, 3, 1]).is_err());
        assert!(params(0.5, 4.0, 0).unwrap_err().message.starts_with("downscale"));
        let small = GreyImage::filled(10, 10, 0.0);
        assert!(pair(&textured(0), &small, &p).unwrap_err().message.starts_with("b:"));
        let (stack, reports) =
            clip(&[textured(0), textured(2), textured(4)], CanvasChoice::First, &p).unwrap();
        assert_eq!((stack.len(), reports.len()), (3, 2));
    }
}
