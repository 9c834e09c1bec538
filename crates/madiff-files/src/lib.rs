//! # madiff-files
//!
//! The one atomic file writer ([`atomic`]: [`AtomicFile`], [`write_atomic`]) every crate writes
//! its outputs through, and the one lookup of installed assets ([`assets`]: ffmpeg, ONNX
//! Runtime, the hand models, the MobileNetV2 weights).
//!
//! What it is for: files that are complete or absent, and assets found by one convention. What
//! it is not: no formats (`madiff-data` reads and writes them).

#![warn(missing_docs)]

pub mod assets;
pub mod atomic;

pub use atomic::{write_atomic, write_atomic_io, AtomicFile, WriteError};
