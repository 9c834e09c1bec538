//! `[optim]`: the optimiser and its schedule.

use super::error::{check, FieldError};
use serde::{Deserialize, Serialize};

/// Learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// Constant after warm-up (what the official release trains with: it builds a cosine
    /// schedule but never steps it).
    Constant,
    /// Cosine decay to zero over the run after warm-up.
    Cosine,
}

/// Optimiser settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// Schedule after warm-up.
    pub schedule: LrSchedule,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// Weight decay of every module but the denoiser (the denoiser gets 0, as official).
    pub weight_decay: f64,
    /// Clips per batch.
    pub batch_size: usize,
    /// Passes over the training clips.
    pub epochs: usize,
    /// Decay of the parameters' exponential moving average (`crate::ema`); 0 = off (official).
    /// With it, validation and `best.safetensors` use the averaged weights.
    pub ema_decay: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            schedule: LrSchedule::Cosine,
            warmup_steps: 0,
            weight_decay: 0.01,
            batch_size: 64,
            epochs: 800,
            ema_decay: 0.0,
        }
    }
}

impl OptimConfig {
    /// Checks the section's values; keys are relative to `[optim]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.lr > 0.0 && self.lr.is_finite(), "lr", "must be positive")?;
        check(self.batch_size > 0, "batch_size", "must be at least 1")?;
        check(self.epochs > 0, "epochs", "must be at least 1")?;
        check(
            self.weight_decay.is_finite() && self.weight_decay >= 0.0,
            "weight_decay",
            "must be finite and not negative",
        )?;
        check(
            (0.0..1.0).contains(&self.ema_decay),
            "ema_decay",
            format!("{}: expected 0 (off) ≤ decay < 1", self.ema_decay),
        )
    }
}
