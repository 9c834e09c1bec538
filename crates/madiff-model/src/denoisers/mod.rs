//! The denoisers x̂0 = f(x_t, t, m) MADiff can run: HOIMamba (the model) and the ablation
//! baselines that replace it (paper "Ablation Study on the Number of Mamba Blocks": 0 (MLP) and
//! 0 (trans)), behind one [`Denoiser`] with the call shape the diffusion code uses.

pub mod attention;
pub mod embedding;
pub mod layers;
pub mod mlp;
pub mod transformer;

use crate::config::{DenoiserKind, ModelConfig};
use crate::denoiser::HoiMamba;
use crate::error::Result;
use crate::params::Scope;
use candle_core::Tensor;
pub use mlp::MlpDenoiser;
pub use transformer::TransformerDenoiser;

/// The denoiser selected by [`ModelConfig::denoiser`], parameters under `model_denoise.`.
#[derive(Debug, Clone)]
pub enum Denoiser {
    /// HOIMamba (official names and numerics).
    Mamba(HoiMamba),
    /// Residual MLP blocks (optionally with causal temporal mixing).
    Mlp(MlpDenoiser),
    /// Diff-IP2D-style Transformer with cross-attention to the egomotion.
    Transformer(TransformerDenoiser),
}

impl Denoiser {
    /// Builds the denoiser `cfg.denoiser` under `s` (a `model_denoise` scope).
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        Ok(match cfg.denoiser {
            DenoiserKind::Mamba => Self::Mamba(HoiMamba::new(cfg, s)?),
            DenoiserKind::Mlp => Self::Mlp(MlpDenoiser::new(cfg, s)?),
            DenoiserKind::Transformer => Self::Transformer(TransformerDenoiser::new(cfg, s)?),
        })
    }

    /// Which kind this is.
    pub fn kind(&self) -> DenoiserKind {
        match self {
            Self::Mamba(_) => DenoiserKind::Mamba,
            Self::Mlp(_) => DenoiserKind::Mlp,
            Self::Transformer(_) => DenoiserKind::Transformer,
        }
    }

    /// Predicts the clean latent from x_t (B, L, H) at timesteps `t` (B,) under encoded
    /// egomotion m (B, L, H); errors name the input with the wrong shape.
    pub fn forward(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<Tensor> {
        match self {
            Self::Mamba(d) => d.forward(x_t, t, m),
            Self::Mlp(d) => d.forward(x_t, t, m),
            Self::Transformer(d) => d.forward(x_t, t, m),
        }
    }
}
