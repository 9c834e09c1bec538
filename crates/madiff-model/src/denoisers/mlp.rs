//! The MLP denoiser: the paper's "0 (MLP)" baseline (Mamba blocks removed, "equivalent to an
//! MLP-based diffusion model"), as a plain strong baseline with pre-norm residual blocks.
//!
//! Each block maps every frame on its own, `h ← h + FF(LN(u))`, where u carries the egomotion as
//! [`MotionFusion`] says (`[h, μ]` for Concat, as MDSS builds its block input; `h + μ` for Sum;
//! `h` otherwise). With [`ModelConfig::mlp_temporal_mix`] each block then adds a causal temporal
//! mixing, `h ← h + W·mean_{j≤l}(LN(h_j))`, so future frames see a summary of the past; without
//! it the denoiser is purely per-frame.

use super::embedding::{BlockMotion, BlockStack, DenoiserBlock};
use super::layers::{causal_mean, FeedForward, LayerNorm};
use crate::config::{ModelConfig, MotionFusion};
use crate::error::Result;
use crate::linear::Linear;
use crate::params::Scope;
use candle_core::Tensor;

/// x̂0 = MLP(x_t, t, m), parameters under `model_denoise.` (`time_embed`, `position_embeddings`,
/// `LayerNorm` as HOIMamba, then `blocks.<i>.*`).
pub type MlpDenoiser = BlockStack<MlpBlock>;

/// One residual block: `norm` + `ff` (+ `mix_norm` + `mix`).
#[derive(Debug, Clone)]
pub struct MlpBlock {
    norm: LayerNorm,
    ff: FeedForward,
    mix: Option<(LayerNorm, Linear)>,
}

impl DenoiserBlock for MlpBlock {
    const SCOPE: &'static str = "blocks";

    fn build(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let h = cfg.hidden;
        let d_in = if cfg.motion_fusion == MotionFusion::Concat { 2 * h } else { h };
        let mix = if cfg.mlp_temporal_mix {
            Some((LayerNorm::new(&s.pp("mix_norm"), h, cfg.ln_eps)?, Linear::new(&s.pp("mix"), h, h, true)?))
        } else {
            None
        };
        Ok(Self {
            norm: LayerNorm::new(&s.pp("norm"), d_in, cfg.ln_eps)?,
            ff: FeedForward::new(&s.pp("ff"), d_in, cfg.ff_mult * h, h)?,
            mix,
        })
    }

    /// The block input u is built from h and μ; the residual is added to h.
    fn apply(&self, h: &Tensor, motion: BlockMotion<'_>) -> candle_core::Result<Tensor> {
        let u = match motion {
            BlockMotion::Concat(mu) => Tensor::cat(&[h, mu], 2)?,
            BlockMotion::Sum(mu) => (h + mu)?,
            BlockMotion::Absent => h.clone(),
        };
        let h = (h + self.ff.forward(&self.norm.forward(&u)?)?)?;
        match &self.mix {
            Some((norm, lin)) => &h + lin.forward(&causal_mean(&norm.forward(&h)?)?)?,
            None => Ok(h),
        }
    }
}
