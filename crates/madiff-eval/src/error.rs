//! The evaluation's error type: every way the inputs can be unusable, naming the clip and field.

use thiserror::Error;

/// Why an evaluation could not be computed.
#[derive(Debug, Error, PartialEq)]
pub enum EvalError {
    /// The number of predictions differs from the number of clips.
    #[error("{preds} predictions for {clips} clips: one prediction per clip is required")]
    CountMismatch {
        /// Number of clips.
        clips: usize,
        /// Number of predictions.
        preds: usize,
    },
    /// A prediction has no samples.
    #[error("clip `{clip}`: prediction has no samples (field `samples` is empty)")]
    NoSamples {
        /// Clip id.
        clip: String,
    },
    /// A sample has the wrong number of future waypoints.
    #[error("clip `{clip}`: sample {sample} has {got} waypoints, the clip has {expected} future points")]
    WrongLength {
        /// Clip id.
        clip: String,
        /// Sample index.
        sample: usize,
        /// Number of future points of the clip.
        expected: usize,
        /// Number of waypoints in the sample.
        got: usize,
    },
    /// A predicted or ground-truth coordinate is NaN or infinite.
    #[error("clip `{clip}`: field `{field}` holds a non-finite coordinate at index {index}")]
    NonFinite {
        /// Clip id.
        clip: String,
        /// `samples[k]`, `points` or `affordance`.
        field: String,
        /// Waypoint index within that field.
        index: usize,
    },
    /// The clip itself is malformed (no past, no future, inconsistent lengths).
    #[error("clip `{clip}`: {reason}")]
    BadClip {
        /// Clip id.
        clip: String,
        /// What is wrong.
        reason: String,
    },
    /// An option is out of its domain.
    #[error("invalid evaluation option `{option}`: {reason}")]
    BadOption {
        /// Option name.
        option: &'static str,
        /// What is wrong.
        reason: String,
    },
}
