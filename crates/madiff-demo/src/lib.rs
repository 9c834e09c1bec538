//! # madiff-demo
//!
//! `madiff demo`, the embedded default: two synthetic egocentric worlds (one to learn on, one
//! of another seed to test on), every clip's egomotion estimated from its frames with
//! `madiff-geometry`'s SIFT + RANSAC, MADiff, its ablations and the baselines trained side by
//! side with `madiff-train` once per training seed, scored with `madiff-eval`'s metrics, and one
//! report of every seed's scores and their mean ± std.
//!
//! The world is made from what the binary carries (procedural textures), so the same seed on
//! the same machine gives the same `report.json`, byte for byte, wherever the command runs and
//! whatever else is installed. A richer world with real photos as table textures is an
//! explicit option ([`DemoOptions::photos`]).
//!
//! What it is not for: anything another crate depends on. Nothing below the CLI uses it.

#![warn(missing_docs)]

pub mod egomotion;
pub mod figures;
pub mod methods;
pub mod options;
pub mod report;
pub mod run;
pub mod world;

pub use options::DemoOptions;
pub use report::{DemoReport, MethodResult, Timings};
pub use run::run;
