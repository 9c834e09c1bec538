//! Errors of the experiment loop: each names the file and the field (or the step) at fault,
//! and carries the underlying error where there is one.

use crate::config::ConfigError;
use std::path::PathBuf;

/// An underlying error kept as the source of a [`TrainError`].
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Everything that can go wrong while configuring, training, evaluating or predicting.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration file or value is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An input file (frames, features, checkpoint) is unreadable or malformed.
    #[error("{path}: {field}: {msg}")]
    Input {
        /// The file.
        path: PathBuf,
        /// The field or tensor.
        field: String,
        /// What is wrong.
        msg: String,
        /// The underlying error, when there is one.
        #[source]
        source: Option<BoxError>,
    },
    /// Training produced a non-finite or exploding loss, or non-finite parameters.
    #[error("training diverged at epoch {epoch}, step {step}: {msg}; the last good checkpoint {last_good} is intact")]
    Diverged {
        /// Epoch (1-based) in which it happened.
        epoch: usize,
        /// Global step.
        step: usize,
        /// What was seen (the loss, or the parameters).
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
    /// Frame input or egomotion failed.
    #[error(transparent)]
    Geometry(#[from] madiff_geometry::GeometryError),
    /// A perception model (the hand tracker) failed.
    #[error(transparent)]
    Vision(#[from] madiff_vision::VisionError),
}

impl TrainError {
    /// A configuration error.
    pub fn config(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self::Config(ConfigError::new(path, field, msg))
    }

    /// An input error.
    pub fn input(path: impl Into<PathBuf>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Self::Input { path: path.into(), field: field.into(), msg: msg.into(), source: None }
    }

    /// An input error caused by `source` (a JSON or safetensors error): `msg` says what could
    /// not be done, the source why.
    pub fn input_from(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        msg: impl Into<String>,
        source: impl Into<BoxError>,
    ) -> Self {
        Self::Input { path: path.into(), field: field.into(), msg: msg.into(), source: Some(source.into()) }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}

/// Result with [`TrainError`].
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

impl From<madiff_files::WriteError> for TrainError {
    fn from(e: madiff_files::WriteError) -> Self {
        Self::Io { path: e.path, source: e.source }
    }
}
