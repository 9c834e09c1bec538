//! The figure error type: which file and what went wrong.

use std::path::PathBuf;
use thiserror::Error;

/// Why a figure could not be produced.
#[derive(Debug, Error)]
pub enum VizError {
    /// Writing or renaming the output file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: PNG encoding failed: {message}")]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
    /// The plotting library refused to draw.
    #[error("{path}: drawing failed: {message}")]
    Draw {
        /// The file being drawn.
        path: PathBuf,
        /// The drawing library's message.
        message: String,
    },
    /// The data cannot be drawn (empty, non-finite, mismatched sizes).
    #[error("{path}: bad input `{field}`: {reason}")]
    BadInput {
        /// The file that was requested.
        path: PathBuf,
        /// The offending argument.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, VizError>;
