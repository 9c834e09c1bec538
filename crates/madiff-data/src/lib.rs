//! Readers for the benchmarks' formats (pickle, npy, csv, json) and dataset adapters producing
//! [`Clip`]s.
//!
//! What it is for: turning what EgoPAT3D-DT, H2O-PT, EPIC-KITCHENS-55/100, EGTEA Gaze+, the
//! synthetic world and user folders put on disk into one [`Clip`] type ([`load`]), and exporting
//! clips as JSON lines ([`export`]), with errors that name the file and the field
//! ([`DataError`]). What it is not: no video decoding (frames are referenced by
//! [`FrameSource`]), no model code, no centring of coordinates (the model centres), no hold of
//! future homographies at test time (the model's `hold_future_motion`). Formats are documented
//! in `docs/formats.md`.
//!
//! Homographies and their maths are `madiff-linalg`'s; files are written through
//! `madiff-files`' atomic writer.

#![warn(missing_docs)]

pub mod adapters;
pub mod clip;
pub mod csv;
pub mod epic;
pub mod error;
pub mod export;
pub mod features;
mod fields;
pub mod npy;
pub mod oct;
pub mod pickle;
pub mod torch_legacy;
pub mod usst;

pub use adapters::{load, n_obs_for, Format, LoadOptions, Split};
pub use clip::{Canvas, Clip, FeatureRef, FrameSource, Hand, Homography};
pub use error::DataError;
pub use npy::{ArrayData, NdArray};
pub use pickle::{PickleError, Value};
