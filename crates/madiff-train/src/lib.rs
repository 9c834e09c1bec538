//! # madiff-train
//!
//! The experiment loop that joins the other crates: an experiment definition (TOML), clips
//! prepared for batching, feature sources (a residual CNN trained from scratch, precomputed
//! `.npy` maps, or none), the training loop with exact resumption, evaluation with the
//! benchmarks' metrics against the baselines, prediction and the end-to-end demo.
//!
//! What it is not for: network code (`madiff-model`), dataset formats (`madiff-data`) or metric
//! definitions (`madiff-eval`).

#![warn(missing_docs)]

pub mod atomic;
pub mod augment;
pub mod commands;
pub mod config;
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
pub mod report;
pub mod state_file;
pub mod trainer;

pub use config::TrainConfig;
pub use error::{Result, TrainError};
pub use experiment::Experiment;
pub use trainer::{train, TrainOptions, TrainSummary};
