//! HOIMamba, the motion-aware Mamba denoiser (paper Eq. mdss_par).

use crate::config::ModelConfig;
use crate::denoisers::embedding::{BlockMotion, BlockStack, DenoiserBlock};
use crate::error::Result;
use crate::mamba::MambaBlock;
use crate::params::Scope;
use candle_core::Tensor;

pub use crate::denoisers::embedding::timestep_embedding;
pub use crate::denoisers::Denoiser;

/// The denoiser x̂0 = HOIMamba(x_t, t, m), parameters under `model_denoise.` (the official
/// names: `time_embed`, `position_embeddings`, `LayerNorm`, `mamba_encoder.layers.<i>.*`).
pub type HoiMamba = BlockStack<MambaBlock>;

impl DenoiserBlock for MambaBlock {
    const SCOPE: &'static str = "mamba_encoder.layers";

    fn build(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        MambaBlock::new(cfg, s)
    }

    fn apply(&self, h: &Tensor, motion: BlockMotion<'_>) -> candle_core::Result<Tensor> {
        match motion {
            // Motion re-injected before every block (Eq. mdss3): u = [h, μ]. The block's output
            // is u + Mixer(RMSNorm(u)), of which only the first H channels survive (the motion
            // half is replaced by μ again), so only those are computed:
            // h ← h + Mixer(RMSNorm(u))[..H], identical to the official result.
            BlockMotion::Concat(mu) => h + self.mix_head(&Tensor::cat(&[h, mu], 2)?, Some(h.dim(2)?))?,
            BlockMotion::Sum(mu) => h + self.mix(&(h + mu)?)?,
            // Ablations v1 (no motion) and v2 (μ merged once into h0): vanilla selective scans.
            BlockMotion::Absent => self.forward(h),
        }
    }
}
