//! Reading one frame of a clip as RGB, from image files or a video (decoded by
//! `madiff-geometry`'s frame reader).

use crate::error::{Result, TrainError};
use madiff_data::{Clip, FrameSource};
use std::path::Path;

/// Frame `k` (clip order) of `clip`.
pub fn clip_frame(clip: &Clip, k: usize) -> Result<image::RgbImage> {
    match &clip.frames {
        Some(FrameSource::Files(files)) => {
            let path = files.get(k).ok_or_else(|| {
                TrainError::input(
                    Path::new(&clip.id),
                    "frames",
                    format!("frame {k} of {} files", files.len()),
                )
            })?;
            let img = image::open(path).map_err(|e| TrainError::input(path, "image", e.to_string()))?;
            Ok(img.to_rgb8())
        }
        Some(FrameSource::Video { path, frames }) => {
            let index = *frames.get(k).ok_or_else(|| {
                TrainError::input(path, "frames", format!("frame {k} of {} listed", frames.len()))
            })?;
            let (w, h, rgb) = madiff_geometry::frames::rgb_frame(path, index)
                .map_err(|e| TrainError::input(path, format!("frame {index}"), e.to_string()))?;
            image::RgbImage::from_raw(w as u32, h as u32, rgb)
                .ok_or_else(|| TrainError::input(path, format!("frame {index}"), "truncated frame"))
        }
        None => Err(TrainError::input(Path::new(&clip.id), "frames", "the clip has no images")),
    }
}
