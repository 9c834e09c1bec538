//! `[run]`: cadence, clip length and coordinates.

use super::error::{check, FieldError};
use serde::{Deserialize, Serialize};

/// Units of the homographies fed to MotionEncoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionUnits {
    /// Pixel homographies, as the official loaders feed them.
    Pixels,
    /// Homographies between normalised \[0,1\] coordinates (S·H·S⁻¹, S = diag(1/w, 1/h, 1)):
    /// frame-size independent and well scaled.
    Normalised,
}

/// The point the model's waypoint coordinates are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The canvas centre: `x − 0.5, y − 0.5` (the official EgoPAT3D-DT centring).
    CanvasCentre,
    /// Each clip's last observed waypoint: the model sees and predicts displacements from where
    /// the hand is now (translation-invariant; predictions are shifted back before scoring).
    LastObserved,
}

/// Run cadence and data shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Write `last.safetensors` every N epochs (and at the end).
    pub checkpoint_every: usize,
    /// Validate every N epochs (0: never); the best checkpoint by validation ADE is kept.
    pub validate_every: usize,
    /// Padded clip length L (EgoPAT3D-DT 40, H2O-PT 64, EK 14).
    pub max_len: usize,
    /// Homography units fed to MotionEncoder.
    pub motion_units: MotionUnits,
    /// Stop when a loss exceeds this multiple of the first epoch's mean loss.
    pub divergence_factor: f64,
    /// Hold future homographies at the last observed one in training too, as evaluation does
    /// (false = the official loaders: real future egomotion in training, held only at test).
    pub hold_future_motion_in_training: bool,
    /// Where waypoint coordinates are measured from (homographies are left as they are).
    pub origin: Origin,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            checkpoint_every: 1,
            validate_every: 1,
            max_len: 40,
            motion_units: MotionUnits::Normalised,
            divergence_factor: 1e3,
            hold_future_motion_in_training: false,
            origin: Origin::CanvasCentre,
        }
    }
}

impl RunConfig {
    /// Checks the section's values; keys are relative to `[run]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.max_len >= 2, "max_len", "must be at least 2")?;
        check(self.divergence_factor > 0.0, "divergence_factor", "must be positive")
    }
}
