//! `[sampling]`: the sampler of validation, evaluation and prediction.

use super::error::{check, FieldError};
use madiff_model::diffusion::SamplerKind;
use serde::{Deserialize, Serialize};

/// Sampling settings for validation, evaluation and prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingConfig {
    /// Stride through the 1000 timesteps (333: t = 999, 666, 333, 0); `None` = the preset's.
    pub gap: Option<usize>,
    /// `ddpm` (official skipped-step ancestral) or `ddim`; `None` = the preset's.
    pub kind: Option<SamplerKind>,
    /// DDIM η.
    pub eta: f64,
    /// CDC rounding between steps; `None` = the preset's.
    pub cdc: Option<bool>,
    /// Samples per clip at evaluation.
    pub samples: usize,
    /// Scale of the sampler's Gaussian draws (1: the learned distribution, as official).
    pub temperature: f64,
    /// Train the denoiser only at the timesteps this sampler visits (gap 333: t = 999, 666,
    /// 333, 0) instead of all 1000 (official); the loss-aware sampler then weighs those.
    pub train_on_grid: bool,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            gap: None,
            kind: None,
            eta: 0.0,
            cdc: None,
            samples: 10,
            temperature: 1.0,
            train_on_grid: false,
        }
    }
}

impl SamplingConfig {
    /// Checks the section's values; keys are relative to `[sampling]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.gap != Some(0), "gap", "must be at least 1")?;
        check(self.samples > 0, "samples", "must be at least 1")?;
        check(
            self.temperature >= 0.0 && self.temperature.is_finite(),
            "temperature",
            "must be finite and not negative",
        )?;
        check(self.eta >= 0.0 && self.eta.is_finite(), "eta", "must be finite and not negative")
    }
}
