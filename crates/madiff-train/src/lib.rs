//! # madiff-train
//!
//! The experiment loop that joins the other crates: an experiment definition (TOML), clips
//! prepared for batching, feature sources (a residual CNN trained from scratch, precomputed
//! `.npy` maps, or none), the goal detector, the training loop with exact resumption,
//! evaluation with the benchmarks' metrics against the baselines, and prediction.
//!
//! Which file owns which stage of a run:
//!
//! | stage | module |
//! |---|---|
//! | the experiment definition (plain data, no other module) | [`config`] |
//! | clips → padded arrays, once per run | [`prepare`] (and [`dataset`] to load a split) |
//! | a raw dataset → the official loaders' egomotion and hand files (`madiff prepare`) | [`dataprep`] |
//! | goal detector: fit, then annotate the prepared clips | [`goal`] |
//! | visual maps of a batch (the backbone appends the goal annotations) | [`features`] |
//! | network + features + detector, batching, loss, sampling, checkpoints | [`experiment`] |
//! | the training loop and its saved state | [`trainer`] (with [`augment`], [`ema`], [`lr`]) |
//! | predictions and their scores | [`evaluate`] |
//! | figures and tables | [`figures`], [`plots`], [`report`] |
//! | the CLI's operations | [`commands`] |
//!
//! Shared helpers: [`seeds`] (named random streams), [`progress`] (progress bars),
//! [`state_file`] (flat safetensors files), [`error`].
//!
//! What it is not for: network code (`madiff-model`), dataset formats (`madiff-data`) or metric
//! definitions (`madiff-eval`).

#![warn(missing_docs)]

pub mod augment;
pub mod bad_clips;
pub mod commands;
pub mod config;
pub mod dataprep;
pub mod dataset;
pub mod ema;
pub mod error;
pub mod evaluate;
pub mod experiment;
pub mod features;
pub mod figures;
pub mod frames;
pub mod goal;
pub mod lr;
pub mod plots;
pub mod prepare;
pub mod progress;
pub mod report;
pub mod seeds;
pub mod state_file;
pub mod trainer;
pub mod video;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
pub use experiment::Experiment;
pub use trainer::{train, TrainOptions, TrainSummary};
