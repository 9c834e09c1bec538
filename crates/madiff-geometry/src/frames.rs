//! Frame input: a folder of PNG/JPEG frames (sorted by file name) or a video file decoded by the
//! ffmpeg executable (raw RGB frames over a pipe, converted to grey with OpenCV's weights).
//!
//! ffmpeg is looked up as every asset is ([`madiff_files::assets`]: `$MADIFF_FFMPEG`, then
//! `ffmpeg/ffmpeg` below `$MADIFF_ASSETS` or a clone's `.assets/`), then as `ffmpeg` on PATH.

use crate::error::{GeometryError, Result};
use crate::image::GreyImage;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

/// A source of grey frames, in order.
pub enum FrameReader {
    /// Image files of a folder.
    Folder {
        /// The files, sorted by name.
        files: Vec<PathBuf>,
        /// Next file to read.
        next: usize,
        /// Width and height of the first frame read; every later one must match it.
        size: Option<(usize, usize)>,
    },
    /// A video decoded by ffmpeg.
    Video(VideoDecoder),
}

/// A running ffmpeg process producing raw RGB frames.
pub struct VideoDecoder {
    path: PathBuf,
    width: usize,
    height: usize,
    fps: Option<f64>,
    child: Option<Child>,
    stdout: Option<ChildStdout>,
    frames_read: usize,
}

/// Opens a folder of frames, a single image file, or a video file.
pub fn open(path: &Path) -> Result<FrameReader> {
    let meta = std::fs::metadata(path).map_err(|source| GeometryError::Io { path: path.into(), source })?;
    if meta.is_file() && is_image_file(path) {
        return Ok(FrameReader::files(vec![path.to_path_buf()]));
    }
    if meta.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|source| GeometryError::Io { path: path.into(), source })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_file(p))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(GeometryError::NoFrames {
                path: path.into(),
                message: "no .png/.jpg/.jpeg files in the folder".into(),
            });
        }
        Ok(FrameReader::files(files))
    } else {
        Ok(FrameReader::Video(VideoDecoder::open(path)?))
    }
}

fn is_image_file(p: &Path) -> bool {
    matches!(
        p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref(),
        Some("png" | "jpg" | "jpeg")
    )
}

/// Finds the ffmpeg executable (see the module doc); `None` if there is none.
pub fn find_ffmpeg() -> Option<PathBuf> {
    madiff_files::assets::ffmpeg()
}

/// Parses the first video stream's frame rate from ffmpeg's stream banner (`…, 15 fps, …`).
pub fn parse_video_fps(banner: &str) -> Option<f64> {
    let line = banner.lines().find(|l| l.contains("Video:"))?;
    let mut tokens = line.split([',', ' ']).filter(|t| !t.is_empty()).peekable();
    while let Some(t) = tokens.next() {
        if tokens.peek() == Some(&"fps") {
            return t.parse().ok().filter(|v: &f64| v.is_finite() && *v > 0.0);
        }
    }
    None
}

/// Parses the first video stream's `WxH` from ffmpeg's stream banner, e.g.
/// `Stream #0:0: Video: cinepak (cvid / 0x64697663), rgb24, 320x240, 15 fps`.
pub fn parse_video_size(banner: &str) -> Option<(usize, usize)> {
    for line in banner.lines().filter(|l| l.contains("Video:")) {
        let after = &line[line.find("Video:")? + 6..];
        for tok in after.split([' ', ',']) {
            let Some((a, b)) = tok.split_once('x') else { continue };
            if a.is_empty()
                || b.is_empty()
                || a.starts_with('0')
                || !a.bytes().all(|c| c.is_ascii_digit())
                || !b.bytes().all(|c| c.is_ascii_digit())
            {
                continue;
            }
            if let (Ok(w), Ok(h)) = (a.parse::<usize>(), b.parse::<usize>()) {
                if w > 0 && h > 0 {
                    return Some((w, h));
                }
            }
        }
    }
    None
}

impl VideoDecoder {
    /// Probes the video's size and starts decoding.
    pub fn open(path: &Path) -> Result<Self> {
        let ffmpeg = find_ffmpeg().ok_or_else(|| GeometryError::FfmpegMissing { path: path.into() })?;
        let probe = Command::new(&ffmpeg)
            .args(["-hide_banner", "-nostdin", "-i"])
            .arg(path)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .output()
            .map_err(|e| GeometryError::Ffmpeg {
                path: path.into(),
                message: format!("cannot run {}: {e}", ffmpeg.display()),
            })?;
        let banner = String::from_utf8_lossy(&probe.stderr);
        let (width, height) = parse_video_size(&banner).ok_or_else(|| GeometryError::Ffmpeg {
            path: path.into(),
            message: format!(
                "no video stream found: {}",
                banner.lines().filter(|l| !l.trim().is_empty()).last().unwrap_or("no output").trim()
            ),
        })?;
        let mut child = Command::new(&ffmpeg)
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| GeometryError::Ffmpeg {
                path: path.into(),
                message: format!("cannot run {}: {e}", ffmpeg.display()),
            })?;
        let stdout = child.stdout.take();
        let fps = parse_video_fps(&banner);
        Ok(Self { path: path.into(), width, height, fps, child: Some(child), stdout, frames_read: 0 })
    }

    /// Frame width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Frame height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Frames per second, as ffmpeg reports the stream (`None` when it reports none).
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// Reads the next frame; `Ok(None)` at the end of the stream.
    pub fn next_frame(&mut self) -> Result<Option<GreyImage>> {
        match self.next_rgb()? {
            Some(rgb) => GreyImage::from_rgb8(self.width, self.height, &rgb).map(Some),
            None => Ok(None),
        }
    }

    /// Reads the next frame as packed RGB bytes (`width · height · 3`, row-major); `Ok(None)`
    /// at the end of the stream.
    pub fn next_rgb(&mut self) -> Result<Option<Vec<u8>>> {
        let Some(out) = self.stdout.as_mut() else { return Ok(None) };
        let mut buf = vec![0u8; self.width * self.height * 3];
        let mut filled = 0;
        while filled < buf.len() {
            match out.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => return Err(GeometryError::Io { path: self.path.clone(), source }),
            }
        }
        if filled == buf.len() {
            self.frames_read += 1;
            return Ok(Some(buf));
        }
        // End of stream: check how ffmpeg ended.
        self.stdout = None;
        let child = self.child.take();
        let status = child.map(|c| c.wait_with_output());
        if let Some(Ok(o)) = status {
            if !o.status.success() {
                let msg = String::from_utf8_lossy(&o.stderr);
                return Err(GeometryError::Ffmpeg {
                    path: self.path.clone(),
                    message: format!("decoding failed after {} frames: {}", self.frames_read, msg.trim()),
                });
            }
        }
        if filled > 0 {
            tracing::warn!(path = %self.path.display(), bytes = filled, "ignoring a truncated last frame");
        }
        if self.frames_read == 0 {
            return Err(GeometryError::NoFrames {
                path: self.path.clone(),
                message: "the video decoded to no frames".into(),
            });
        }
        Ok(None)
    }
}

/// Frame `index` (0-based, decode order) of the video at `path`, in colour: `(width, height,
/// packed RGB bytes)`. Decodes the frames before it; an index past the end is an error naming
/// the video and the number of frames it has.
pub fn rgb_frame(path: &Path, index: usize) -> Result<(usize, usize, Vec<u8>)> {
    let mut video = VideoDecoder::open(path)?;
    let mut k = 0;
    while let Some(rgb) = video.next_rgb()? {
        if k == index {
            return Ok((video.width, video.height, rgb));
        }
        k += 1;
    }
    Err(GeometryError::NoFrames {
        path: path.into(),
        message: format!("no frame {index}: the video has {k} frames"),
    })
}

impl Drop for VideoDecoder {
    fn drop(&mut self) {
        self.stdout = None;
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Checks folder frame `p`'s size `dims` against the first frame's (recorded on first use).
fn same_size(p: &Path, dims: (usize, usize), first: &mut Option<(usize, usize)>) -> Result<()> {
    let f = *first.get_or_insert(dims);
    if f != dims {
        return Err(GeometryError::BadImage {
            what: p.display().to_string(),
            message: format!("is {}×{}, the first frame is {}×{}", dims.0, dims.1, f.0, f.1),
        });
    }
    Ok(())
}

impl FrameReader {
    /// A reader over these image files, in order (all of one size).
    pub fn files(files: Vec<PathBuf>) -> Self {
        FrameReader::Folder { files, next: 0, size: None }
    }

    /// Frames per second of a video (`None` for images, or when ffmpeg reports none).
    pub fn fps(&self) -> Option<f64> {
        match self {
            FrameReader::Folder { .. } => None,
            FrameReader::Video(v) => v.fps(),
        }
    }

    /// The next frame in colour; `None` after the last one.
    pub fn next_rgb(&mut self) -> Option<Result<image::RgbImage>> {
        match self {
            FrameReader::Folder { files, next, size } => {
                let p = files.get(*next)?;
                *next += 1;
                let img = image::open(p).map(|im| im.to_rgb8()).map_err(|e| GeometryError::BadImage {
                    what: p.display().to_string(),
                    message: e.to_string(),
                });
                Some(img.and_then(|im| {
                    same_size(p, (im.width() as usize, im.height() as usize), size)?;
                    Ok(im)
                }))
            }
            FrameReader::Video(v) => {
                let (w, h) = (v.width as u32, v.height as u32);
                let rgb = v.next_rgb().transpose()?;
                Some(
                    rgb.map(|b| {
                        image::RgbImage::from_raw(w, h, b).expect("a decoded frame holds w·h·3 bytes")
                    }),
                )
            }
        }
    }
}

impl Iterator for FrameReader {
    type Item = Result<GreyImage>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            FrameReader::Folder { files, next, size } => {
                let p = files.get(*next)?;
                *next += 1;
                Some(GreyImage::load(p).and_then(|im| {
                    same_size(p, (im.width(), im.height()), size)?;
                    Ok(im)
                }))
            }
            FrameReader::Video(v) => v.next_frame().transpose(),
        }
    }
}

/// Reads every frame of a folder or video.
pub fn read_all(path: &Path) -> Result<Vec<GreyImage>> {
    open(path)?.collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folder_frames_of_another_size_are_errors_naming_the_file() {
        let d = std::env::temp_dir().join(format!("madiff-frames-sizes-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        image::RgbImage::new(8, 6).save(d.join("a.png")).unwrap();
        image::RgbImage::new(6, 6).save(d.join("b.png")).unwrap();
        let mut r = open(&d).unwrap();
        assert!(r.next_rgb().unwrap().is_ok());
        let e = r.next_rgb().unwrap().unwrap_err().to_string();
        assert!(e.contains("b.png") && e.contains("6×6") && e.contains("8×6"), "{e}");
        let mut grey = open(&d).unwrap();
        assert!(grey.next().unwrap().is_ok());
        assert!(grey.next().unwrap().unwrap_err().to_string().contains("b.png"));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn parses_ffmpeg_banner() {
        let b = "Input #0, avi, from 'tree.avi':\n  Stream #0:0: Video: cinepak (cvid / 0x64697663), rgb24, 320x240, 15 fps\n";
        assert_eq!(parse_video_size(b), Some((320, 240)));
        let b = "  Stream #0:0(und): Video: h264 (High) (avc1 / 0x31637661), yuv420p(tv, bt709), 1920x1080 [SAR 1:1 DAR 16:9], 30 fps";
        assert_eq!(parse_video_size(b), Some((1920, 1080)));
        assert_eq!(parse_video_size("Stream #0:0: Audio: mp3, 44100 Hz"), None);
        assert_eq!(parse_video_fps(b), Some(30.0));
        assert_eq!(parse_video_fps("Stream #0:0: Video: h264, 640x480, 29.97 fps, 30 tbr"), Some(29.97));
        assert_eq!(parse_video_fps("Stream #0:0: Video: png, 640x480"), None);
    }

    #[test]
    fn corrupt_video_is_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("madiff-geom-video-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("broken.mp4");
        std::fs::write(&bad, b"this is not a video").unwrap();
        let err = open(&bad).err().expect("a corrupt video must not open");
        match find_ffmpeg() {
            // Without ffmpeg the error says how to get one; with it, ffmpeg's complaint.
            None => assert!(matches!(err, GeometryError::FfmpegMissing { .. }), "{err}"),
            Some(_) => assert!(
                matches!(err, GeometryError::Ffmpeg { .. }) && err.to_string().contains("broken.mp4"),
                "{err}"
            ),
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn folder_errors_name_the_path() {
        let dir = std::env::temp_dir().join(format!("madiff-geom-frames-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = open(&dir).err().unwrap().to_string();
        assert!(e.contains("no frames") && e.contains("madiff-geom-frames"), "{e}");
        let missing = dir.join("nope.mp4");
        assert!(open(&missing).err().unwrap().to_string().contains("nope.mp4"));
        // Frames are read in name order; a corrupt one is an error naming it.
        let img = image::GrayImage::from_fn(20, 10, |x, y| image::Luma([(x * 10 + y) as u8]));
        img.save(dir.join("b.png")).unwrap();
        image::GrayImage::from_pixel(20, 10, image::Luma([7])).save(dir.join("a.png")).unwrap();
        std::fs::write(dir.join("c.jpg"), b"garbage").unwrap();
        std::fs::write(dir.join("notes.txt"), b"ignored").unwrap();
        let frames: Vec<_> = open(&dir).unwrap().collect();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0].as_ref().unwrap().at(3, 3), 7.0);
        assert_eq!(frames[1].as_ref().unwrap().at(3, 2), 32.0);
        assert!(frames[2].as_ref().err().unwrap().to_string().contains("c.jpg"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
