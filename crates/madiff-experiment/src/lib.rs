//! # madiff-experiment
//!
//! An experiment and its runs: the definition (TOML), clips prepared for batching, feature
//! sources (a residual CNN, pretrained backbones, precomputed `.npy` maps, or none), the goal
//! detector's network, the network + features + detector assembled over one parameter store,
//! checkpoints read back, and predictions scored with the benchmarks' metrics. Training it is
//! `madiff-train`; forecasting on a video is `madiff-video`.
//!
//! Which file owns which stage of a run:
//!
//! | stage | module |
//! |---|---|
//! | the experiment definition (plain data, no other module) | [`config`] |
//! | clips → padded arrays, once per run | [`prepare`] (and [`dataset`] to load a split) |
//! | clips a run cannot use, screened before it starts | [`bad_clips`] |
//! | goal detector: the network, and its answers stored in the prepared clips | [`goal`] |
//! | visual maps of a batch (the backbone appends the goal annotations) | [`features`] |
//! | network + features + detector, batching, loss, sampling, checkpoints | [`experiment`] |
//! | predictions and their scores | [`predictions`] |
//! | a run folder: its checkpoint, `madiff eval`, `madiff predict`, `madiff report` | [`runs`] |
//! | figures and tables | [`figures`], [`report`] |
//!
//! Shared helpers: [`seeds`] (named random streams), [`progress`] (progress bars),
//! [`state_file`] (flat safetensors files), [`frames`] (a clip's frame as RGB), [`error`].
//!
//! What it is not for: network code (`madiff-model`), dataset formats (`madiff-data`) or metric
//! definitions (`madiff-eval`).

#![warn(missing_docs)]

pub mod bad_clips;
pub mod config;
pub mod dataset;
pub mod error;
pub mod experiment;
pub mod features;
pub mod figures;
pub mod frames;
pub mod goal;
pub mod predictions;
pub mod prepare;
pub mod progress;
pub mod report;
pub mod runs;
pub mod seeds;
pub mod state_file;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
pub use experiment::Experiment;
pub use runs::resolve_checkpoint;
