//! # madiff-py
//!
//! The Rust side of the `madiff` Python package: the library crates behind a thin layer that
//! takes and returns flat arrays with their shapes, so that the Python extension module
//! (`madiff._madiff`, built by maturin with the `python` feature) only converts NumPy arrays and
//! exceptions. Everything the package computes runs here, through the same functions as the CLI:
//!
//! | Python | module | calls |
//! |---|---|---|
//! | `madiff.Forecaster` | [`forecaster`] | `madiff_experiment` `prepare_clips` + `predictions::predict_prepared` (what `madiff predict` runs) |
//! | `madiff.metrics` | [`metrics`] | `madiff_eval::evaluate` (what `madiff eval` scores with) |
//! | `madiff.datasets` | [`datasets`] | `madiff_data::load` |
//! | `madiff.homography` | [`geometry`] | `madiff_geometry::{estimate_images, clip_homographies}` |
//! | `madiff.hands` | [`hands`] | `madiff_vision::hands` (MediaPipe on ONNX Runtime) |
//! | `madiff.train`, `madiff.evaluate`, `madiff.synth` | [`commands`] | `madiff_train::commands`, `madiff_experiment::runs`, `madiff_synth` |
//!
//! Errors are [`BindError`]s: the library's message unchanged and a [`ErrorKind`] that picks the
//! Python exception class. Without the `python` feature (the default, so `cargo test` links no
//! libpython) the crate is this plain Rust layer and its tests.

#![warn(missing_docs)]

pub mod arrays;
pub mod commands;
pub mod datasets;
pub mod error;
pub mod forecaster;
pub mod geometry;
pub mod hands;
pub mod metrics;

#[cfg(feature = "python")]
mod python;

pub use error::{BindError, ErrorKind, Result};
