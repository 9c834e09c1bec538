//! One decoded frame of a video file, as RGB: ffmpeg (found as `madiff-geometry` finds it)
//! selects the frame and pipes it out as a PNG.

use crate::error::{Result, TrainError};
use std::path::Path;
use std::process::{Command, Stdio};

/// Frame `index` (0-based, decode order) of the video at `path`.
pub fn frame(path: &Path, index: usize) -> Result<image::RgbImage> {
    let ffmpeg = madiff_geometry::frames::find_ffmpeg().ok_or_else(|| {
        TrainError::input(
            path,
            "video",
            "no ffmpeg found ($MADIFF_FFMPEG, .assets/ffmpeg/ffmpeg or PATH); run scripts/setup-assets.sh",
        )
    })?;
    let out = Command::new(&ffmpeg)
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(path)
        .args(["-vf", &format!("select=eq(n\\,{index})"), "-vsync", "0", "-frames:v", "1"])
        .args(["-f", "image2pipe", "-vcodec", "png", "-"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| TrainError::input(path, "video", format!("cannot run {}: {e}", ffmpeg.display())))?;
    if !out.status.success() || out.stdout.is_empty() {
        let msg = String::from_utf8_lossy(&out.stderr);
        return Err(TrainError::input(
            path,
            format!("frame {index}"),
            format!("not decoded: {}", msg.trim()),
        ));
    }
    let img = image::load_from_memory(&out.stdout)
        .map_err(|e| TrainError::input(path, format!("frame {index}"), e.to_string()))?;
    Ok(img.to_rgb8())
}
