//! `madiff.hands`: MediaPipe's two-stage hand tracker (madiff-vision, on ONNX Runtime) over a
//! video, a folder of frames, one image, or frames given as arrays; the result is the
//! `hands.json` structure `madiff hands` writes.

use crate::error::{BindError, Result};
use madiff_vision::hands::{self, HandsFile, TrackerConfig};
use madiff_vision::Provider;
use std::path::Path;

/// The tracker's knobs (the options of `madiff hands`).
#[derive(Debug, Clone)]
pub struct TrackOptions {
    /// Folder of the two hand models (default: `$MADIFF_PALM_MODEL` / `$MADIFF_LANDMARK_MODEL`, then `hands/` of `$MADIFF_ASSETS` or of `.assets/`).
    pub models: Option<std::path::PathBuf>,
    /// Hands tracked at most.
    pub max_hands: usize,
    /// Palm detector score threshold.
    pub min_detection: f32,
    /// Landmark presence threshold.
    pub min_presence: f32,
    /// Detect in every frame instead of tracking.
    pub static_images: bool,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// ONNX Runtime threads per model.
    pub threads: usize,
}

fn tracker(o: &TrackOptions) -> Result<hands::HandTracker> {
    if o.max_hands == 0 {
        return Err(BindError::input("max_hands", "must be at least 1"));
    }
    for (name, v) in [("min_detection", o.min_detection), ("min_presence", o.min_presence)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(BindError::input(name, format!("must be in [0, 1], got {v}")));
        }
    }
    let config = TrackerConfig {
        max_hands: o.max_hands,
        min_detection: o.min_detection,
        min_presence: o.min_presence,
        static_images: o.static_images,
        ..TrackerConfig::default()
    };
    Ok(hands::load_tracker(o.models.as_deref(), Provider::parse(&o.device)?, o.threads.max(1), config)?)
}

/// Tracks hands over the frames of `path` (a video, a folder of frames or one image).
pub fn track_file(path: &Path, o: &TrackOptions) -> Result<HandsFile> {
    let mut reader = madiff_geometry::frames::open(path)?;
    let mut t = tracker(o)?;
    let frames = std::iter::from_fn(|| reader.next_rgb()).enumerate().map(|(index, frame)| {
        frame.map_err(|e| BindError::input("video", format!("frame {index} of {}: {e}", path.display())))
    });
    Ok(hands::track_stream(&mut t, frames, path.display().to_string(), |_, _, _| Ok(()))?.0)
}

/// Tracks hands over `(N, H, W, 3)` RGB frames.
pub fn track_frames(
    rgb: &[u8],
    n: usize,
    height: usize,
    width: usize,
    o: &TrackOptions,
) -> Result<HandsFile> {
    if n == 0 || height == 0 || width == 0 {
        return Err(BindError::input("frames", format!("shape ({n}, {height}, {width}, 3) holds no image")));
    }
    let mut t = tracker(o)?;
    let per = height * width * 3;
    let frames = (0..n).map(|i| {
        image::RgbImage::from_raw(width as u32, height as u32, rgb[i * per..(i + 1) * per].to_vec())
            .ok_or_else(|| BindError::input("frames", "buffer of the wrong size"))
    });
    Ok(hands::track_stream(&mut t, frames, "<array>".into(), |_, _, _| Ok(()))?.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_thresholds_are_refused_before_any_model_loads() {
        let o = TrackOptions {
            models: Some("/nonexistent".into()),
            max_hands: 2,
            min_detection: 1.5,
            min_presence: 0.5,
            static_images: false,
            device: "cpu".into(),
            threads: 1,
        };
        let e = track_frames(&[0; 12], 1, 2, 2, &o).unwrap_err();
        assert_eq!(e.message, "min_detection: must be in [0, 1], got 1.5");
        let e = track_frames(&[], 0, 2, 2, &o).unwrap_err();
        assert!(e.message.starts_with("frames:"), "{}", e.message);
    }
}
