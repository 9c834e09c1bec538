//! The ways to run MADiff as one bundle each: network sizes, sampler and loss weights. The
//! released code and the paper differ in the mixer, CDC and the length loss; `small` is the
//! released recipe at tiny widths, for tests and the demo.

use crate::config::ModelConfig;
use crate::diffusion::{CdcGrid, SampleOptions};
use crate::losses::LossWeights;
use serde::{Deserialize, Serialize};

/// The name of a [`Preset`] (`official`, `paper` or `small`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PresetName {
    /// [`Preset::official`].
    Official,
    /// [`Preset::paper`].
    Paper,
    /// [`Preset::small`].
    Small,
}

impl PresetName {
    /// Every preset, in the order of their documentation.
    pub const ALL: [PresetName; 3] = [Self::Official, Self::Paper, Self::Small];
}

impl std::str::FromStr for PresetName {
    type Err = String;

    /// Parses the serialised name (`official`, `paper` or `small`).
    fn from_str(s: &str) -> Result<Self, String> {
        crate::config::from_name(s)
    }
}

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
    /// The preset called `name`.
    pub fn get(name: PresetName) -> Self {
        match name {
            PresetName::Official => Self::official(),
            PresetName::Paper => Self::paper(),
            PresetName::Small => Self::small(),
        }
    }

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

    /// The official sampler and losses on [`ModelConfig::small`] (tests and the demo).
    pub fn small() -> Self {
        Self { model: ModelConfig::small(), ..Self::official() }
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
    }

    #[test]
    fn every_name_parses_and_gets_its_preset() {
        for name in PresetName::ALL {
            let text = serde_json::to_value(name).unwrap();
            let parsed: PresetName = text.as_str().unwrap().parse().unwrap();
            assert_eq!(parsed, name);
        }
        assert_eq!("small".parse::<PresetName>().unwrap(), PresetName::Small);
        assert_eq!(Preset::get(PresetName::Small).model, ModelConfig::small());
        assert_eq!(Preset::get(PresetName::Small).sampling, SampleOptions::official());
        assert_eq!(Preset::get(PresetName::Paper), Preset::paper());
        let err = "huge".parse::<PresetName>().unwrap_err();
        assert!(err.contains("huge") && err.contains("small"), "{err}");
    }
}
