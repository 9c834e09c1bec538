//! Errors of the experiment loop: each names the file and the field (or the step) at fault.

use std::path::PathBuf;

/// Everything that can go wrong while configuring, training, evaluating or predicting.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration file or value is invalid.
    #[error("{path}: {field}: {msg}")]
    Config {
        /// The configuration file (or `<defaults>`).
        path: PathBuf,
        /// The offending key, dotted (`optim.lr`).
        field: String,
        /// What is wrong.
        msg: String,
    },
    /// An input file (frames, features, checkpoint) is unreadable or malformed.
    #[error("{path}: {field}: {msg}")]
    Input {
        /// The file.
        path: PathBuf,
        /// The field or tensor.
        field: String,
        /// What is wrong.
        msg: String,
    },
    /// Training produced a non-finite or exploding loss.
    #[error("training diverged at epoch {epoch}, step {step}: {msg}; the last good checkpoint {last_good} is intact")]
    Diverged {
        /// Epoch (1-based) in which it happened.
        epoch: usize,
        /// Global step.
        step: usize,
        /// The loss seen.
        msg: String,
        /// The checkpoint left untouched.
        last_good: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The model crate failed.
    #[error(transparent)]
    Model(#[from] madiff_model::Error),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// The data crate failed.
    #[error(transparent)]
    Data(#[from] madiff_data::DataError),
}

impl TrainError {
    /// A configuration error.
    pub fn config(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self::Config { path: path.into(), field: field.into(), msg: msg.into() }
    }

    /// An input error.
    pub fn input(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self::Input { path: path.into(), field: field.into(), msg: msg.into() }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}

/// Result with [`TrainError`].
pub type Result<T, E = TrainError> = std::result::Result<T, E>;
