//! The crate's error type: every failure names the file or the knob that caused it.

use std::path::PathBuf;

/// Why generating or writing a synthetic dataset failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A configuration value is out of range or malformed.
    #[error("synth config: {0}")]
    Config(String),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Encoding a frame as JPEG failed.
    #[error("{path}: encoding JPEG: {message}")]
    Jpeg {
        /// The frame file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The data crate's pickle / npy writer failed.
    #[error("{path}: {message}")]
    Data {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A generated clip violates an invariant of the world (a bug, reported instead of writing
    /// inconsistent ground truth).
    #[error("clip {clip}: {message}")]
    Clip {
        /// The clip id.
        clip: String,
        /// What went wrong.
        message: String,
    },
}
