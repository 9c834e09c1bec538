//! The Transformer denoiser in the Diff-IP2D style (a motion-aware Transformer
//! with cross-attention to the encoded homographies; the paper's "0 (trans)" baseline).
//!
//! Pre-norm blocks over all frames (no causal mask, as Diff-IP2D's DiT-style denoiser):
//! `h ← h + SelfAttn(LN1(u))`, then with Concat fusion `h ← h + CrossAttn(LN2(h), μ)`, then
//! `h ← h + FF(LN3(h))`. The block input u is `h + μ` for Sum and `h` otherwise; Early adds μ once
//! before the first block; None has no motion at all. The denoiser sees no masks, so valid frames
//! also attend to padding slots (the training noise makes them uninformative).

use super::attention::Attention;
use super::embedding::{BlockMotion, BlockStack, DenoiserBlock};
use super::layers::{FeedForward, LayerNorm};
use crate::config::{ModelConfig, MotionFusion};
use crate::error::Result;
use crate::params::Scope;
use candle_core::Tensor;

/// x̂0 = Transformer(x_t, t, m), parameters under `model_denoise.` (`time_embed`,
/// `position_embeddings`, `LayerNorm` as HOIMamba, then `blocks.<i>.*`), with
/// [`ModelConfig::attn_heads`] heads.
pub type TransformerDenoiser = BlockStack<TransformerBlock>;

/// One pre-norm block: `norm1`/`self_attn`, optional `norm2`/`cross_attn`, `norm3`/`ff`.
#[derive(Debug, Clone)]
pub struct TransformerBlock {
    norm1: LayerNorm,
    self_attn: Attention,
    cross: Option<(LayerNorm, Attention)>,
    norm3: LayerNorm,
    ff: FeedForward,
}

impl DenoiserBlock for TransformerBlock {
    const SCOPE: &'static str = "blocks";

    fn build(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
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

    fn apply(&self, h: &Tensor, motion: BlockMotion<'_>) -> candle_core::Result<Tensor> {
        let u = match motion {
            BlockMotion::Sum(mu) => (h + mu)?,
            _ => h.clone(),
        };
        let n = self.norm1.forward(&u)?;
        let mut h = (h + self.self_attn.forward(&n, &n)?)?;
        if let (Some((norm, attn)), BlockMotion::Concat(mu)) = (&self.cross, motion) {
            h = (&h + attn.forward(&norm.forward(&h)?, mu)?)?;
        }
        &h + self.ff.forward(&self.norm3.forward(&h)?)?
    }
}
