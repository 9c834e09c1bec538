//! # madiff-train
//!
//! Training an experiment (`madiff-experiment`): the goal detector's fit, then the training
//! loop with exact resumption, augmentation, the parameters' moving average and the learning
//! rate schedule, and `madiff train`'s operation on a run folder.
//!
//! | stage | module |
//! |---|---|
//! | goal detector: fit (or load), measure, write `goal.json` | [`goal`] |
//! | the training loop and its saved state | [`trainer`] (with [`augment`], [`ema`], [`lr`]) |
//! | the loss curves of a run | [`plots`] |
//! | `madiff train` on a run folder | [`commands`] |
//!
//! What it is not for: the experiment definition, clip preparation, prediction or scoring
//! (`madiff-experiment`), network code (`madiff-model`).

#![warn(missing_docs)]

pub mod augment;
pub mod commands;
pub mod ema;
pub mod goal;
pub mod lr;
pub mod plots;
pub mod trainer;

pub use trainer::{train, TrainOptions, TrainSummary};
