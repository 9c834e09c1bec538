//! Writing frames as a video (`.mp4`, H.264) or an animated GIF through the ffmpeg executable
//! (`madiff_files::assets::ffmpeg`). The file appears only when every frame is written: ffmpeg
//! writes a temporary file next to it, renamed by [`VideoWriter::finish`].

use crate::error::{Result, VizError};
use image::RgbImage;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

/// An ffmpeg process encoding raw RGB frames of one size.
pub struct VideoWriter {
    child: Option<Child>,
    stdin: Option<ChildStdin>,
    path: PathBuf,
    partial: PathBuf,
    size: (u32, u32),
    frames: usize,
}

fn fail(path: &Path, reason: String) -> VizError {
    VizError::BadInput { path: path.to_path_buf(), field: "video".into(), reason }
}

impl VideoWriter {
    /// Starts encoding `width`×`height` frames at `fps` into `path`: an animated GIF when the
    /// name ends in `.gif`, else MP4 (H.264, sizes padded to even).
    pub fn create(path: &Path, width: u32, height: u32, fps: f64) -> Result<Self> {
        if width == 0 || height == 0 || !(fps.is_finite() && fps > 0.0) {
            return Err(fail(path, format!("bad size {width}×{height} or rate {fps}")));
        }
        let ffmpeg = madiff_files::assets::ffmpeg().ok_or_else(|| {
            fail(
                path,
                format!(
                    "no ffmpeg executable found: {}, or put ffmpeg on PATH",
                    madiff_files::assets::FFMPEG.hint()
                ),
            )
        })?;
        let gif = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif"));
        let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        name.push(".partial");
        let partial = path.with_file_name(name);
        let mut cmd = Command::new(&ffmpeg);
        cmd.args(["-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"]).args([
            "-s",
            &format!("{width}x{height}"),
            "-r",
            &format!("{fps}"),
            "-i",
            "-",
        ]);
        if gif {
            cmd.args(["-vf", "split[a][b];[a]palettegen[p];[b][p]paletteuse", "-f", "gif"]);
        } else {
            cmd.args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-pix_fmt", "yuv420p"])
                .args(["-crf", "20", "-movflags", "+faststart", "-f", "mp4"]);
        }
        let mut child = cmd
            .arg(&partial)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| fail(path, format!("cannot run {}: {e}", ffmpeg.display())))?;
        let stdin = child.stdin.take();
        Ok(Self {
            child: Some(child),
            stdin,
            path: path.to_path_buf(),
            partial,
            size: (width, height),
            frames: 0,
        })
    }

    /// Appends one frame (of the size given to [`VideoWriter::create`]).
    pub fn push(&mut self, frame: &RgbImage) -> Result<()> {
        if frame.dimensions() != self.size {
            return Err(fail(
                &self.path,
                format!("frame {} is {:?}, the video is {:?}", self.frames, frame.dimensions(), self.size),
            ));
        }
        let stdin = self.stdin.as_mut().ok_or_else(|| fail(&self.path, "the encoder is closed".into()))?;
        stdin
            .write_all(frame.as_raw())
            .map_err(|e| fail(&self.path, format!("ffmpeg stopped taking frames: {e}")))?;
        self.frames += 1;
        Ok(())
    }

    /// Ends the stream, waits for ffmpeg and moves the video into place; returns the frame count.
    pub fn finish(mut self) -> Result<usize> {
        drop(self.stdin.take());
        let child = self.child.take().ok_or_else(|| fail(&self.path, "the encoder is closed".into()))?;
        let out = child.wait_with_output().map_err(|e| fail(&self.path, format!("ffmpeg: {e}")))?;
        if !out.status.success() || self.frames == 0 {
            let _ = std::fs::remove_file(&self.partial);
            return Err(fail(
                &self.path,
                format!(
                    "ffmpeg failed after {} frames: {}",
                    self.frames,
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            ));
        }
        std::fs::rename(&self.partial, &self.path).map_err(|e| {
            fail(&self.path, format!("cannot move {} into place: {e}", self.partial.display()))
        })?;
        Ok(self.frames)
    }
}

impl Drop for VideoWriter {
    /// An unfinished video leaves nothing behind.
    fn drop(&mut self) {
        drop(self.stdin.take());
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_sizes_are_refused() {
        let err = VideoWriter::create(Path::new("x.mp4"), 0, 10, 30.0).err().unwrap();
        assert!(err.to_string().contains("bad size"), "{err}");
        assert!(VideoWriter::create(Path::new("x.mp4"), 10, 10, f64::NAN).is_err());
    }
}
