//! MediaPipe's hand tracker on its ONNX models: palm detection ([`palm`]), the rotated hand
//! square ([`roi`]), 21 landmarks ([`landmarks`]), the tracking loop ([`tracker`]) and the
//! records `madiff hands` writes ([`record`]).

pub mod anchors;
pub mod landmarks;
pub mod palm;
pub mod record;
pub mod roi;
pub mod tracker;

use crate::error::{Result, VisionError};
use crate::runtime::Provider;
use std::path::{Path, PathBuf};

pub use record::{FrameRecord, HandRecord, HandsFile, Side};
pub use tracker::{HandTracker, StageTimes, TrackState, TrackedHand, TrackerConfig};

/// File names of the two models in the assets folder (`.assets/hands/`).
pub const PALM_MODEL: &str = "palm_detection_full.onnx";
/// See [`PALM_MODEL`].
pub const LANDMARK_MODEL: &str = "hand_landmark_full.onnx";

/// Finds a hand model: in `dir` when given, else `$MADIFF_HAND_MODELS/<name>`, else the assets
/// folder (`.assets/hands/<name>`, see `madiff_data::assets`).
pub fn model_path(dir: Option<&Path>, name: &str) -> Result<PathBuf> {
    let found = match dir {
        Some(d) => Some(d.join(name)).filter(|p| p.is_file()),
        None => std::env::var_os("MADIFF_HAND_MODELS")
            .map(|d| PathBuf::from(d).join(name))
            .filter(|p| p.is_file())
            .or_else(|| madiff_data::assets::find_installed(&format!("hands/{name}"))),
    };
    found.ok_or_else(|| VisionError::ModelMissing {
        path: dir.map(|d| d.join(name)).unwrap_or_else(|| PathBuf::from(".assets/hands").join(name)),
        hint: " (installs .assets/hands/), or pass --models DIR / set $MADIFF_HAND_MODELS".into(),
    })
}

/// Tracks the hands of the next frame and turns them into records in that frame's pixels.
pub fn track(tracker: &mut HandTracker, frame: &image::RgbImage) -> Result<(Vec<HandRecord>, StageTimes)> {
    let (found, times) = tracker.process(frame)?;
    let (w, h) = frame.dimensions();
    Ok((found.iter().map(|t| HandRecord::new(t, w, h)).collect(), times))
}

/// Loads both models (from `dir`, or the default places of [`model_path`]) into a tracker.
pub fn load_tracker(
    dir: Option<&Path>,
    provider: Provider,
    threads: usize,
    config: TrackerConfig,
) -> Result<HandTracker> {
    let palm = palm::PalmDetector::load(&model_path(dir, PALM_MODEL)?, provider, threads)?;
    let landmarks = landmarks::LandmarkModel::load(&model_path(dir, LANDMARK_MODEL)?, provider, threads)?;
    Ok(HandTracker::new(palm, landmarks, config))
}
