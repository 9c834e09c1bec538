//! Errors of the perception stages; every one names the file or the field it is about.

use std::path::PathBuf;

/// What can go wrong loading or running a perception model.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// ONNX Runtime's shared library was not found.
    #[error("ONNX Runtime's library (libonnxruntime.so) was not found: {}", madiff_files::assets::ONNXRUNTIME.hint())]
    RuntimeMissing,
    /// ONNX Runtime's shared library could not be loaded.
    #[error("cannot load ONNX Runtime from {path}: {message}")]
    RuntimeLoad {
        /// The library file.
        path: PathBuf,
        /// What the loader said.
        message: String,
    },
    /// A model file is missing.
    #[error("model file {path} not found: {hint}")]
    ModelMissing {
        /// The model file looked for.
        path: PathBuf,
        /// How to provide it (the setup script, an option or a variable).
        hint: String,
    },
    /// ONNX Runtime refused or failed on a model.
    #[error("ONNX model {path}: {message}")]
    Onnx {
        /// The model file.
        path: PathBuf,
        /// What ONNX Runtime said.
        message: String,
    },
    /// A model's inputs or outputs are not what the caller expects.
    #[error("ONNX model {path}: {field}: {message}")]
    Interface {
        /// The model file.
        path: PathBuf,
        /// The input or output name.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// The requested execution provider is not available.
    #[error("{0}")]
    Provider(String),
    /// An image given to a stage has the wrong size or layout.
    #[error("frame {what}: {message}")]
    Frame {
        /// Which frame (file or index).
        what: String,
        /// What is wrong with it.
        message: String,
    },
}

/// Result with a [`VisionError`].
pub type Result<T> = std::result::Result<T, VisionError>;
