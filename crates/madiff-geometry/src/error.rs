//! The crate's error type: every failure names the file (or input) and what was wrong with it.

use std::path::PathBuf;

/// Errors of image loading, frame reading and video decoding. Estimation failures on valid
/// images are not errors: they give the identity with a [`crate::PairFailure`] flag.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// An image file could not be decoded (corrupt, truncated, unsupported format).
    #[error("{path}: cannot decode image: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// Image dimensions or pixel buffer are inconsistent or unusable.
    #[error("{what}: {message}")]
    BadImage {
        /// The image (file name or description).
        what: String,
        /// What is wrong.
        message: String,
    },
    /// A folder holds no PNG/JPEG frames, or a video decoded to no frames.
    #[error("{path}: no frames ({message})")]
    NoFrames {
        /// The folder or video.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// No ffmpeg executable was found.
    #[error("no ffmpeg executable found to decode {path}: {}, or put ffmpeg on PATH", madiff_files::assets::FFMPEG.hint())]
    FfmpegMissing {
        /// The video that needed decoding.
        path: PathBuf,
    },
    /// ffmpeg ran but failed or printed something unexpected.
    #[error("{path}: ffmpeg: {message}")]
    Ffmpeg {
        /// The video.
        path: PathBuf,
        /// What went wrong (ffmpeg's own message where there is one).
        message: String,
    },
    /// A mask-box file is unreadable JSON or does not have the expected layout.
    #[error("{path}: bad mask boxes: {message}")]
    BadMasks {
        /// The file.
        path: PathBuf,
        /// The field and what is wrong with it.
        message: String,
    },
    /// An invalid parameter value.
    #[error("invalid parameter {name}: {message}")]
    BadParam {
        /// The parameter.
        name: &'static str,
        /// Why it is invalid.
        message: String,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, GeometryError>;
