//! The Transformer denoiser in the Diff-IP2D style (peers.md §3.2: a motion-aware Transformer
//! with cross-attention to the encoded homographies; the paper's "0 (trans)" baseline).
//!
//! Pre-norm blocks over all frames (no causal mask, as Diff-IP2D's DiT-style denoiser):
//! `h ← h + SelfAttn(LN1(u))`, then with Concat fusion `h ← h + CrossAttn(LN2(h), μ)`, then
//! `h ← h + FF(LN3(h))`. The block input u is `h + μ` for Sum and `h` otherwise; Early adds μ once
//! before the first block; None has no motion at all. The denoiser sees no masks, so valid frames
//! also attend to padding slots (the training noise makes them uninformative).

use super::attention::Attention;
use super::embedding::FrameEmbedding;
use super::layers::{FeedForward, LayerNorm};
use crate::config::{ModelConfig, MotionFusion};
use crate::error::{Error, Result};
use crate::params::Scope;
use candle_core::Tensor;

/// One pre-norm block: `norm1`/`self_attn`, optional `norm2`/`cross_attn`, `norm3`/`ff`.
#[derive(Debug, Clone)]
struct TransformerBlock {
    norm1: LayerNorm,
    self_attn: Attention,
    cross: Option<(LayerNorm, Attention)>,
    norm3: LayerNorm,
    ff: FeedForward,
}

impl TransformerBlock {
    fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let (h, eps, heads) = (cfg.hidden, cfg.ln_eps, cfg.attn_heads());
        let cross = if cfg.motion_fusion == MotionFusion::Concat {
            Some((LayerNorm::new(&s.pp("norm2"), h, eps)?, Attention::new(&s.pp("cross_attn"), h, heads)?))
        } else {
            None
        };
        Ok(Self {
            norm1: LayerNorm::new(&s.pp("norm1"), h, eps)?,
            self_attn: Attention::new(&s.pp("self_attn"), h, heads)?,
            cross,
            norm3: LayerNorm::new(&s.pp("norm3"), h, eps)?,
            ff: FeedForward::new(&s.pp("ff"), h, cfg.ff_mult * h, h)?,
        })
    }

    fn forward(&self, h: &Tensor, u: &Tensor, mu: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let n = self.norm1.forward(u)?;
        let mut h = (h + self.self_attn.forward(&n, &n)?)?;
        if let (Some((norm, attn)), Some(mu)) = (&self.cross, mu) {
            h = (&h + attn.forward(&norm.forward(&h)?, mu)?)?;
        }
        &h + self.ff.forward(&self.norm3.forward(&h)?)?
    }
}

/// x̂0 = Transformer(x_t, t, m), parameters under `model_denoise.` (`time_embed`,
/// `position_embeddings`, `LayerNorm` as HOIMamba, then `blocks.<i>.*`).
#[derive(Debug, Clone)]
pub struct TransformerDenoiser {
    embed: FrameEmbedding,
    blocks: Vec<TransformerBlock>,
    fusion: MotionFusion,
}

impl TransformerDenoiser {
    /// Creates every parameter (`cfg.n_layers` blocks, [`ModelConfig::attn_heads`] heads).
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let embed = FrameEmbedding::new(cfg, s)?;
        let blocks = (0..cfg.n_layers)
            .map(|i| TransformerBlock::new(cfg, &s.pp(format!("blocks.{i}"))))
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
                (MotionFusion::Sum, Some(mu)) => (&h + mu)?,
                _ => h.clone(),
            };
            h = blk.forward(&h, &u, mu.as_ref())?;
        }
        Ok(self.embed.output(&h)?)
    }
}
