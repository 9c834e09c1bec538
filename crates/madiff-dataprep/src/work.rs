//! The per-clip jobs: hand tracks (MediaPipe's tracker, the `madiff hands` JSON), the frame →
//! canvas homography stack (SIFT + RANSAC, the official motion-file layout) and per-frame feature
//! maps of a frozen network (the official `glip_feats/` layout), each written atomically. Homographies ignore keypoints inside the tracked hands' boxes when the
//! clip has a hands file.

use super::jobs::{FrameInput, JobInput};
use madiff_data::npy::{self, NdArray};
use madiff_experiment::error::{Result, TrainError};
use madiff_geometry::{
    clip_homographies_stream_masked, frames, CanvasChoice, FrameMasks, FrameReader, PairCounts, PairParams,
};
use madiff_video::observe::{hand_mask, HAND_MASK_MARGIN};
use madiff_vision::hands::{track_stream, HandTracker, HandsFile};
use madiff_vision::input::{chw_input, InputScale};
use std::path::Path;

/// A reader over a job's frames.
fn open(input: &FrameInput) -> Result<FrameReader> {
    Ok(match input {
        FrameInput::Path(p) => frames::open(p)?,
        FrameInput::Files(files) => FrameReader::files(files.clone()),
    })
}

/// The path as the hands file records it: relative to the dataset root where it lies below it,
/// so that the file does not depend on where the dataset is mounted.
fn source_name(input: &FrameInput, root: &Path) -> String {
    let p = match input {
        FrameInput::Path(p) => p.as_path(),
        FrameInput::Files(files) => files.first().and_then(|f| f.parent()).unwrap_or(root),
    };
    p.strip_prefix(root).unwrap_or(p).display().to_string()
}

/// Tracks the hands of every frame of `job` (from a fresh track) and writes `job.hands`.
pub fn track_hands(job: &JobInput, root: &Path, tracker: &mut HandTracker) -> Result<()> {
    let mut reader = open(&job.frames)?;
    let frames = std::iter::from_fn(|| reader.next_rgb()).map(|f| f.map_err(TrainError::from));
    let (file, _) = track_stream(tracker, frames, source_name(&job.frames, root), |_, _, _| Ok(()))?;
    let json = serde_json::to_vec_pretty(&file)
        .map_err(|e| TrainError::input_from(&job.hands, "(json)", "cannot serialise the hand tracks", e))?;
    madiff_files::write_atomic(&job.hands, &json)?;
    Ok(())
}

/// The keypoint masks of a hands file: every tracked hand's box, grown as the video pipeline
/// grows it, per frame index.
pub fn hand_masks(path: &Path) -> Result<FrameMasks> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let file: HandsFile = serde_json::from_slice(&bytes)
        .map_err(|e| TrainError::input_from(path, "(json)", "not a hands file (madiff hands' format)", e))?;
    Ok(file
        .frames
        .iter()
        .filter(|f| !f.hands.is_empty())
        .map(|f| (f.frame, f.hands.iter().map(|h| hand_mask(h, HAND_MASK_MARGIN)).collect()))
        .collect())
}

/// Estimates the frame → first-frame homographies of `job` (keypoints inside `masks` ignored) and
/// writes them to `job.homographies` as an (F, 3, 3) float64 `.npy`; failed and rejected pairs
/// are written as `params.fill` says, and counted in the result.
pub fn homographies(job: &JobInput, params: &PairParams, masks: &FrameMasks) -> Result<PairCounts> {
    let reader = open(&job.frames)?;
    let (stack, reports) = clip_homographies_stream_masked(reader, CanvasChoice::First, params, masks)?;
    if let Some(bad) = stack.iter().position(|m| m.iter().flatten().any(|v| !v.is_finite())) {
        return Err(TrainError::input(
            &job.homographies,
            format!("[{bad}]"),
            "non-finite homography; not written",
        ));
    }
    let data: Vec<f64> = stack.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let arr = NdArray::from_f64(vec![stack.len(), 3, 3], data)
        .map_err(|e| TrainError::input(&job.homographies, "(array)", e.to_string()))?;
    npy::write(&job.homographies, &arr)?;
    Ok(PairCounts::of(&reports))
}

/// Frames per feature batch.
const FEATURE_BATCH: usize = 16;

/// A loaded frozen feature network.
pub enum FrameNet {
    /// MobileNetV2, its map and the device it runs on.
    MobileNetV2(madiff_vision::backbones::MobileNetV2, madiff_vision::backbones::Tap, candle_core::Device),
    /// The palm detector's map.
    Palm(madiff_vision::backbones::palm_map::PalmMap),
    /// A user's ONNX model and the frame size `[w, h]` it sees.
    Onnx(Box<madiff_vision::backbones::onnx_map::OnnxMap>, [usize; 2]),
}

impl FrameNet {
    /// Loads the network `f` names (MobileNetV2 on its device, the palm model on its ONNX
    /// Runtime provider, a user's ONNX model on ONNX Runtime's CPU provider).
    pub fn load(f: &super::FeatureSettings) -> Result<Self> {
        Ok(match f {
            super::FeatureSettings::MobileNetV2 { tap, weights, device } => Self::MobileNetV2(
                madiff_vision::backbones::MobileNetV2::load(weights, device)?,
                *tap,
                device.clone(),
            ),
            super::FeatureSettings::Handfeat { model, provider } => {
                Self::Palm(madiff_vision::backbones::palm_map::PalmMap::load(model, *provider, 1)?)
            }
            super::FeatureSettings::Onnx { spec, input_size } => {
                Self::Onnx(Box::new(madiff_experiment::features::onnx::load(spec)?), *input_size)
            }
        })
    }

    /// Channels of its maps.
    pub fn channels(&self) -> usize {
        match self {
            Self::MobileNetV2(_, tap, _) => madiff_vision::backbones::MobileNetV2::channels(*tap),
            Self::Palm(_) => madiff_vision::backbones::palm_map::CHANNELS,
            Self::Onnx(net, _) => net.channels(),
        }
    }

    /// The (C, 7, 12) maps of frames, concatenated.
    fn maps(&mut self, frames: &[image::RgbImage]) -> Result<Vec<f32>> {
        match self {
            Self::MobileNetV2(net, tap, device) => {
                let xs = frames
                    .iter()
                    .map(|f| madiff_vision::backbones::imagenet_input(f, 384, 224, device))
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                let map = net.grid_features(&candle_core::Tensor::stack(&xs, 0)?, *tap)?;
                Ok(map.flatten_all()?.to_vec1::<f32>()?)
            }
            Self::Palm(net) => {
                let mut out =
                    Vec::with_capacity(frames.len() * madiff_vision::backbones::palm_map::CHANNELS * 84);
                for f in frames {
                    // As the training clips' frames: 384×224, values in [0, 1].
                    let chw = chw_input(f, [384, 224], InputScale::Unit);
                    out.extend(net.map(&chw, 384, 224)?);
                }
                Ok(out)
            }
            Self::Onnx(net, size) => {
                // Exactly the training source's frames and map.
                let mut out = Vec::with_capacity(frames.len() * net.channels() * 84);
                for f in frames {
                    let frame = madiff_experiment::prepare::frame_values(f, *size);
                    out.extend(madiff_experiment::features::onnx::frame_map(net, &frame, *size)?);
                }
                Ok(out)
            }
        }
    }
}

/// Every frame's map of `job` from `net` (MobileNetV2: frames resized to 384×224,
/// ImageNet-normalised, the stride-16 map average-pooled to 7×12; the palm detector: frames
/// resized to 384×224 and letterboxed; a user's ONNX model: frames resized to its `input_size`
/// and normalised as its spec says, the tap average-pooled to 7×12), written to `out` as an
/// (F, C, 7, 12) float32 `.npy`: the official `glip_feats/` layout, which
/// `features.source = "npy"` reads with `model.visual_channels = C`.
pub fn feature_maps(job: &JobInput, out: &Path, net: &mut FrameNet) -> Result<()> {
    let mut reader = open(&job.frames)?;
    let (mut data, mut frames, mut batch) = (Vec::new(), 0usize, Vec::new());
    while let Some(frame) = reader.next_rgb() {
        batch.push(frame?);
        frames += 1;
        if batch.len() == FEATURE_BATCH {
            data.extend(net.maps(&batch)?);
            batch.clear();
        }
    }
    if !batch.is_empty() {
        data.extend(net.maps(&batch)?);
    }
    if frames == 0 {
        return Err(TrainError::input(out, "frames", "the clip has no frames"));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(TrainError::input(out, format!("[{i}]"), "non-finite feature; not written"));
    }
    let arr = NdArray::from_f32(vec![frames, net.channels(), 7, 12], data)
        .map_err(|e| TrainError::input(out, "(array)", e.to_string()))?;
    npy::write(out, &arr)?;
    Ok(())
}
