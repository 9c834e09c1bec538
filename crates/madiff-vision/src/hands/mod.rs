//! MediaPipe's hand tracker on its ONNX models: palm detection ([`palm`]), the rotated hand
//! square ([`roi`]), 21 landmarks ([`landmarks`]), the tracking loop ([`tracker`]), the
//! records `madiff hands` writes ([`record`]) and a whole stream tracked into them ([`stream`]).

pub mod anchors;
pub mod landmarks;
pub mod palm;
pub mod record;
pub mod roi;
pub mod stream;
pub mod tracker;

use crate::error::{Result, VisionError};
use crate::runtime::Provider;
use madiff_files::assets::Asset;
use std::path::{Path, PathBuf};

pub use record::{FrameRecord, HandRecord, HandsFile, Side};
pub use stream::{track_stream, StreamTimes};
pub use tracker::{HandTracker, StageTimes, TrackState, TrackedHand, TrackerConfig};

/// The palm detector, as installed (`hands/palm_detection_full.onnx` of the assets folder).
pub const PALM_MODEL: Asset = madiff_files::assets::PALM_MODEL;
/// The landmark model, as installed (`hands/hand_landmark_full.onnx` of the assets folder).
pub const LANDMARK_MODEL: Asset = madiff_files::assets::LANDMARK_MODEL;

/// Finds a hand model: `<dir>/<file name>` when `dir` is given (a `--models` folder holding
/// both), else where [`madiff_files::assets`] finds installed files.
pub fn model_path(dir: Option<&Path>, model: Asset) -> Result<PathBuf> {
    match dir {
        Some(d) => {
            let path = d.join(model.file_name());
            if path.is_file() {
                return Ok(path);
            }
            Err(VisionError::ModelMissing {
                path,
                hint: format!(
                    "the --models folder must hold {} and {} (scripts/setup-assets.sh installs both into .assets/hands/)",
                    PALM_MODEL.file_name(),
                    LANDMARK_MODEL.file_name()
                ),
            })
        }
        None => model
            .find()
            .ok_or_else(|| VisionError::ModelMissing { path: model.default_path(), hint: model.hint() }),
    }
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
