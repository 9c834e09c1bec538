//! Atomic PNG output: encode to a temporary file in the destination folder, then rename, so a
//! reader never sees half a file.

use crate::error::{Result, VizError};
use image::RgbImage;
use std::io::Write;
use std::path::Path;

/// Writes `img` as a PNG at `path` atomically (temporary sibling + rename), flushed to disk.
pub fn write_png_atomic(path: &Path, img: &RgbImage) -> Result<()> {
    write_png(path, img, Durability::Synced)
}

/// Writes `img` as a PNG at `path` atomically for the same process to read back at once: the
/// fastest compression and no flush to disk (a crash leaves a temporary at most). The pixels
/// read back are the same as with [`write_png_atomic`].
pub fn write_png_scratch(path: &Path, img: &RgbImage) -> Result<()> {
    write_png(path, img, Durability::Scratch)
}

/// How [`write_png`] trades size and safety for time.
#[derive(Clone, Copy, PartialEq)]
enum Durability {
    /// Default compression, synced before the rename.
    Synced,
    /// Fast compression, not synced.
    Scratch,
}

fn write_png(path: &Path, img: &RgbImage, how: Durability) -> Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let io = |source| VizError::Io { path: path.to_path_buf(), source };
    if path.file_name().is_none() {
        return Err(VizError::BadInput {
            path: path.to_path_buf(),
            field: "path".into(),
            reason: "has no file name".into(),
        });
    }
    let file = madiff_files::AtomicFile::new(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(file.create().map_err(io)?);
    let encoded = match how {
        Durability::Synced => img.write_to(&mut w, image::ImageFormat::Png),
        Durability::Scratch => img.write_with_encoder(PngEncoder::new_with_quality(
            &mut w,
            CompressionType::Fast,
            FilterType::Sub,
        )),
    };
    encoded.map_err(|e| VizError::Encode { path: path.to_path_buf(), message: e.to_string() })?;
    w.flush().map_err(io)?;
    if how == Durability::Synced {
        w.get_ref().sync_all().map_err(io)?;
    }
    drop(w);
    file.commit(false).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_readable_png_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let img = RgbImage::from_pixel(3, 2, image::Rgb([1, 2, 3]));
        write_png_atomic(&p, &img).unwrap();
        let back = image::open(&p).unwrap().to_rgb8();
        assert_eq!(back, img);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_scratch_png_reads_back_as_the_same_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.png");
        let img =
            RgbImage::from_fn(37, 11, |x, y| image::Rgb([(x * 7) as u8, (y * 23) as u8, (x * y) as u8]));
        write_png_scratch(&p, &img).unwrap();
        assert_eq!(image::open(&p).unwrap().to_rgb8(), img);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn missing_folder_is_an_error_naming_the_file() {
        let img = RgbImage::new(1, 1);
        let err = write_png_atomic(Path::new("/nonexistent-dir-xyz/a.png"), &img).unwrap_err();
        assert!(err.to_string().contains("/nonexistent-dir-xyz/a.png"));
    }
}
