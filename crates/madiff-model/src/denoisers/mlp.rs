//! The MLP denoiser: the paper's "0 (MLP)" baseline (Mamba blocks removed, "equivalent to an
//! MLP-based diffusion model"), as a plain strong baseline with pre-norm residual blocks.
//!
//! Each block maps every frame on its own, `h ← h + FF(LN(u))`, where u carries the egomotion as
//! [`MotionFusion`] says (`[h, μ]` for Concat, as MDSS builds its block input; `h + μ` for Sum;
//! `h` otherwise). With [`ModelConfig::mlp_temporal_mix`] each block then adds a causal temporal
//! mixing, `h ← h + W·mean_{j≤l}(LN(h_j))`, so future frames see a summary of the past; without
//! it the denoiser is purely per-frame.

use super::embedding::FrameEmbedding;
use super::layers::{causal_mean, FeedForward, LayerNorm};
use crate::config::{ModelConfig, MotionFusion};
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::params::Scope;
use candle_core::Tensor;

/// One residual block: `norm` + `ff` (+ `mix_norm` + `mix`).
#[derive(Debug, Clone)]
struct MlpBlock {
    norm: LayerNorm,
    ff: FeedForward,
    mix: Option<(LayerNorm, Linear)>,
}

impl MlpBlock {
    fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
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

    /// `u` is the block input built from h and μ; the residual is added to h.
    fn forward(&self, h: &Tensor, u: &Tensor) -> candle_core::Result<Tensor> {
        let h = (h + self.ff.forward(&self.norm.forward(u)?)?)?;
        match &self.mix {
            Some((norm, lin)) => &h + lin.forward(&causal_mean(&norm.forward(&h)?)?)?,
            None => Ok(h),
        }
    }
}

/// x̂0 = MLP(x_t, t, m), parameters under `model_denoise.` (`time_embed`, `position_embeddings`,
/// `LayerNorm` as HOIMamba, then `blocks.<i>.*`).
#[derive(Debug, Clone)]
pub struct MlpDenoiser {
    embed: FrameEmbedding,
    blocks: Vec<MlpBlock>,
    fusion: MotionFusion,
}

impl MlpDenoiser {
    /// Creates every parameter (`cfg.n_layers` blocks of width `cfg.hidden`).
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let embed = FrameEmbedding::new(cfg, s)?;
        let blocks = (0..cfg.n_layers)
            .map(|i| MlpBlock::new(cfg, &s.pp(format!("blocks.{i}"))))
            .collect::<Result<_>>()?;
        Ok(Self { embed, blocks, fusion: cfg.motion_fusion })
    }

    /// Predicts the clean latent from x_t (B, L, H) at timesteps `t` (B,) under encoded
    /// egomotion m (B, L, H).
    pub fn forward(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<Tensor> {
        self.embed.check(x_t, t, m)?;
        let mut h = self.embed.latents(x_t, t)?;
        let mu = match self.fusion {
            MotionFusion::None => None,
            _ => Some(self.embed.motion(m)?),
        };
        if let (MotionFusion::Early, Some(mu)) = (self.fusion, &mu) {
            h = (h + mu)?;
        }
        for blk in &self.blocks {
            let u = match (self.fusion, &mu) {
                (MotionFusion::Concat, Some(mu)) => Tensor::cat(&[&h, mu], 2)?,
                (MotionFusion::Sum, Some(mu)) => (&h + mu)?,
                _ => h.clone(),
            };
            h = blk.forward(&h, &u)?;
        }
        Ok(self.embed.output(&h)?)
    }
}
