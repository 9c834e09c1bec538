//! Dataset preparation at scale (`madiff prepare`): the files the official loaders read, computed
//! from a raw dataset's frames, so that training runs on it exactly as on the official release.
//!
//! | file | job |
//! |---|---|
//! | which clips a process owns (`--shard I/N`, Slurm and Kubernetes indices) | [`shard`] |
//! | the split's jobs: frames in, outputs per format | [`jobs`] |
//! | one job's hand tracks, homographies and feature maps | [`work`] |
//! | the loop: skip finished outputs, parallel workers, progress, failure report | [`run`] |
//!
//! Every output is written atomically (a temporary file renamed over the target), so an output
//! that exists is complete; a rerun skips it and a killed run rerun ends with the same bytes
//! (estimation is deterministic: seeded RANSAC, results independent of the thread count).
//! Not to be confused with [`madiff_experiment::prepare`], which pads clips into batches.

pub mod jobs;
pub mod run;
pub mod shard;
pub mod work;

pub use jobs::{split_jobs, FrameInput, Job, JobInput};
pub use run::{prepare_dataset, BadPairs, Failure};
pub use shard::Shard;

use madiff_data::{Format, LoadOptions, Split};
use madiff_geometry::PairParams;
use madiff_vision::hands::TrackerConfig;
use madiff_vision::Provider;
use std::path::PathBuf;

/// Where the hand tracker's models come from and how it runs.
#[derive(Debug, Clone)]
pub struct TrackerSettings {
    /// Folder of the two ONNX models (default: `madiff_vision::hands::model_path`'s places).
    pub models: Option<PathBuf>,
    /// ONNX Runtime execution provider.
    pub provider: Provider,
    /// Detection and presence thresholds.
    pub config: TrackerConfig,
}

impl Default for TrackerSettings {
    fn default() -> Self {
        TrackerSettings { models: None, provider: Provider::Cpu, config: TrackerConfig::default() }
    }
}

/// A frozen feature source for `--features`.
#[derive(Debug, Clone)]
pub enum FeatureSettings {
    /// torchvision's ImageNet MobileNetV2.
    MobileNetV2 {
        /// Which map: stride 32 (1280×7×12) or stride 16 (96×14×24, pooled to 7×12).
        tap: madiff_vision::backbones::Tap,
        /// The weight file.
        weights: PathBuf,
        /// Where the network runs (candle's CPU, or a GPU in a `cuda` build).
        device: candle_core::Device,
    },
    /// The palm detector's hand-aware map (256×7×12).
    Handfeat {
        /// The palm model.
        model: PathBuf,
        /// ONNX Runtime's execution provider for it.
        provider: madiff_vision::Provider,
    },
    /// A user's ONNX model as an experiment's `[features.onnx]` sets it up (C×7×12, C =
    /// `spec.channels`), run as the training source `onnx` runs it (on ONNX Runtime's CPU
    /// provider).
    Onnx {
        /// The model, its tap and optional text prompt (relative paths from the current folder).
        spec: Box<madiff_vision::backbones::onnx_map::OnnxMapSpec>,
        /// The frame size `[w, h]` the model sees (`features.input_size`).
        input_size: [usize; 2],
    },
}

/// What to prepare.
#[derive(Debug, Clone)]
pub struct DatasetPrepOptions {
    /// The dataset layout.
    pub format: Format,
    /// Its name in the report (`egopat3d`, `ek100`, …).
    pub format_name: String,
    /// The dataset root.
    pub root: PathBuf,
    /// The split whose clips are prepared.
    pub split: Split,
    /// Protocol options of the loader that lists the clips.
    pub load: LoadOptions,
    /// Write the homography stacks.
    pub homographies: bool,
    /// Write the hand tracks (and mask the hands out of the homographies' keypoints).
    pub hands: bool,
    /// Write per-frame feature maps (`glip_feats/`-shaped `.npy`) of this frozen source.
    pub features: Option<FeatureSettings>,
    /// This process's part of the split.
    pub shard: Shard,
    /// SIFT + RANSAC parameters.
    pub pair: PairParams,
    /// The hand tracker, for [`DatasetPrepOptions::hands`].
    pub tracker: TrackerSettings,
    /// Clips in flight at once (worker threads).
    pub workers: usize,
    /// Report path (default `<root>/prepare-report[-shard-I-of-N].json`).
    pub report: Option<PathBuf>,
    /// Draw the progress bar.
    pub progress: bool,
}

/// The pairs of the homography stacks a run wrote: failed (no estimate) and rejected (a
/// plausibility gate) pairs are written as [`PairParams::fill`] says and do not fail their
/// clip; they are counted here and listed per clip.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PairTotals {
    /// Pairs estimated.
    pub pairs: usize,
    /// Pairs without an estimate.
    pub failed: usize,
    /// Pairs whose estimate a gate rejected.
    pub rejected: usize,
    /// Failed or rejected pairs filled by interpolation (the others got the identity).
    pub interpolated: usize,
    /// The clips with failed or rejected pairs, in job order.
    pub clips: Vec<BadPairs>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct DatasetPrepSummary {
    /// Jobs in the whole split.
    pub split_jobs: usize,
    /// Jobs in this shard.
    pub jobs: usize,
    /// Jobs for which something was written.
    pub written: usize,
    /// Jobs whose outputs all existed.
    pub skipped: usize,
    /// Jobs that failed, in job order.
    pub failed: Vec<Failure>,
    /// Pairs of the homography stacks written by this run.
    pub pairs: PairTotals,
    /// Wall time of the run.
    pub seconds: f64,
    /// The report written.
    pub report: PathBuf,
}
