//! The two ways to run MADiff where the paper and the release differ, as one bundle each:
//! network sizes, sampler and loss weights.

use crate::config::ModelConfig;
use crate::diffusion::{CdcGrid, SampleOptions};
use crate::losses::LossWeights;

/// Everything a preset fixes.
#[derive(Debug, Clone, PartialEq)]
pub struct Preset {
    /// Network sizes and switches.
    pub model: ModelConfig,
    /// Sampling loop (gap, update rule, CDC).
    pub sampling: SampleOptions,
    /// Loss weights.
    pub losses: LossWeights,
}

impl Preset {
    /// What the released code and checkpoints do: expand 2, d_conv 4, skipped DDPM with gap 333,
    /// no CDC, no length loss.
    pub fn official() -> Self {
        Self {
            model: ModelConfig::official(),
            sampling: SampleOptions::official(),
            losses: LossWeights::official(),
        }
    }

    /// What the paper states: expand 1, d_conv 2, CDC rounding to the 960×540 canvas between
    /// denoising steps, and the length loss.
    pub fn paper() -> Self {
        Self {
            model: ModelConfig::paper(),
            sampling: SampleOptions { cdc: Some(CdcGrid::egopat3d()), ..SampleOptions::official() },
            losses: LossWeights::paper(),
        }
    }

    /// `official` or `paper`.
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "official" => Some(Self::official()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_differ_where_paper_and_code_differ() {
        let (o, p) = (Preset::official(), Preset::paper());
        assert_eq!((o.model.expand, o.model.d_conv), (2, 4));
        assert_eq!((p.model.expand, p.model.d_conv), (1, 2));
        assert!(o.sampling.cdc.is_none() && p.sampling.cdc.is_some());
        assert_eq!(o.losses.length, 0.0);
        assert!(p.losses.length > 0.0);
        assert!(Preset::named("other").is_none());
    }
}
