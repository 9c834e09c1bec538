//! `[augment]`: training-time augmentation.

use super::error::{check, FieldError};
use serde::{Deserialize, Serialize};

/// Training-time augmentation (`crate::augment`): off by default, as official.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Mirror half of the clips left ↔ right (frame, waypoints and homographies together).
    pub flip: bool,
    /// Shift each clip by up to this much of the frame size in x and y (uniform; 0 = off).
    pub shift: f64,
}

impl AugmentConfig {
    /// Whether any augmentation is on.
    pub fn enabled(&self) -> bool {
        self.flip || self.shift > 0.0
    }

    /// Checks the section's values; keys are relative to `[augment]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        let shift = self.shift;
        check(
            shift.is_finite() && (0.0..0.5).contains(&shift),
            "shift",
            format!("{shift}: expected 0 ≤ shift < 0.5"),
        )
    }
}
