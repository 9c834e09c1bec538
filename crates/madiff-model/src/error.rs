//! The model crate's error type: every message names the file and the tensor or field at fault.

use std::path::PathBuf;

/// Errors of the model crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A file was read but its content is wrong (missing tensor, wrong shape, bad metadata).
    #[error("{path}: {field}: {msg}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The tensor name or metadata field at fault.
        field: String,
        /// What is wrong with it.
        msg: String,
    },
    /// A configuration is unusable.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// An input tensor has the wrong shape or holds non-finite values.
    #[error("invalid input `{field}`: {msg}")]
    Input {
        /// The input at fault.
        field: String,
        /// What is wrong with it.
        msg: String,
    },
}

/// Result alias of the model crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// A format error for `path` at `field`.
    pub fn format(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Format { path: path.into(), field: field.into(), msg: msg.into() }
    }
    /// An input error for `field`.
    pub fn input(field: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Input { field: field.into(), msg: msg.into() }
    }
}
