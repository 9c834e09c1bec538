//! `madiff.datasets`: a split of a dataset through madiff-data's adapters, and each clip as
//! flat arrays.

use crate::error::Result;
use madiff_data::{Canvas, Clip, FrameSource, Hand};
use std::path::Path;

/// The clips of split `split` of the dataset at `root` in `format` (the names `madiff eval
/// --format` and `--split` take; `auto` picks `synth` where a synth manifest exists).
pub fn load(format: &str, root: &Path, split: &str) -> Result<Vec<Clip>> {
    let f = madiff_experiment::dataset::parse_format(format, root)?;
    let s = madiff_experiment::dataset::parse_split(split, root)?;
    Ok(madiff_experiment::dataset::load_split(f, root, s)?)
}

/// Where a clip's images are, as plain values.
#[derive(Debug, Clone, PartialEq)]
pub enum Frames {
    /// No images.
    None,
    /// One image file per waypoint.
    Files(Vec<String>),
    /// Frames of one video file.
    Video {
        /// The file.
        path: String,
        /// The decoded frame index of each waypoint.
        frames: Vec<usize>,
    },
}

/// Names of a clip's enums as the JSON files spell them.
pub fn canvas_name(c: Canvas) -> &'static str {
    match c {
        Canvas::First => "first",
        Canvas::Last => "last",
        Canvas::Local => "local",
    }
}

/// `left`, `right` or `None`.
pub fn hand_name(h: Option<Hand>) -> Option<&'static str> {
    h.map(|h| match h {
        Hand::Left => "left",
        Hand::Right => "right",
    })
}

/// A clip's frame source as plain values.
pub fn frames(c: &Clip) -> Frames {
    match &c.frames {
        None => Frames::None,
        Some(FrameSource::Files(f)) => Frames::Files(f.iter().map(|p| p.display().to_string()).collect()),
        Some(FrameSource::Video { path, frames }) => {
            Frames::Video { path: path.display().to_string(), frames: frames.clone() }
        }
    }
}

/// A clip's homographies flattened `(n, 3, 3)`, when it has them.
pub fn homographies(c: &Clip) -> Option<Vec<f64>> {
    c.homographies.as_ref().map(|hs| hs.iter().flatten().flatten().copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_synthetic_split_loads_with_its_arrays() {
        let dir = std::env::temp_dir().join(format!("madiff-py-data-{}", std::process::id()));
        let cfg = madiff_synth::SynthConfig {
            clips: 6,
            seed: 3,
            width: 64,
            height: 36,
            frames: 10,
            ..madiff_synth::SynthConfig::default()
        };
        madiff_synth::write_dataset(&dir, &cfg).unwrap();
        let clips: Vec<Clip> = ["train", "val", "test", "test_unseen"]
            .iter()
            .flat_map(|s| load("auto", &dir, s).unwrap())
            .collect();
        assert_eq!(clips.len(), 6);
        let c = &clips[0];
        assert_eq!(c.points.len(), c.point_valid.len());
        assert!(matches!(frames(c), Frames::Files(ref f) if f.len() == c.points.len()));
        assert_eq!(homographies(c).map(|h| h.len()), Some(9 * c.points.len()));
        let e = load("nope", &dir, "train").unwrap_err();
        assert!(e.message.contains("format"), "{}", e.message);
        std::fs::remove_dir_all(&dir).ok();
    }
}
