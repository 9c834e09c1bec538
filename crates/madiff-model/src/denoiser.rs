//! HOIMamba, the motion-aware Mamba denoiser (official-code.md §4.2; paper Eq. mdss_par).

use crate::config::{ModelConfig, MotionFusion};
use crate::denoisers::embedding::FrameEmbedding;
use crate::error::{Error, Result};
use crate::mamba::MambaBlock;
use crate::params::Scope;
use candle_core::{Device, Tensor};

pub use crate::denoisers::embedding::timestep_embedding;
pub use crate::denoisers::Denoiser;

/// The denoiser x̂0 = HOIMamba(x_t, t, m), parameters under `model_denoise.`.
#[derive(Debug, Clone)]
pub struct HoiMamba {
    embed: FrameEmbedding,
    blocks: Vec<MambaBlock>,
    cfg: ModelConfig,
}

impl HoiMamba {
    /// Creates every `model_denoise.*` parameter with the official initialisation.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let embed = FrameEmbedding::new(cfg, s)?;
        let layers = s.pp("mamba_encoder.layers");
        let blocks = (0..cfg.n_layers)
            .map(|i| MambaBlock::new(cfg, &layers.pp(i.to_string())))
            .collect::<Result<_>>()?;
        Ok(Self { embed, blocks, cfg: cfg.clone() })
    }

    /// The 2-layer SiLU MLP on the sinusoidal embedding of `t` (B,) → (B, H).
    pub fn time_embedding(&self, t: &[f32], device: &Device) -> candle_core::Result<Tensor> {
        self.embed.time(t, device)
    }

    /// Predicts the clean latent from x_t (B, L, H) at timesteps `t` (B,) under encoded
    /// egomotion m (B, L, H).
    pub fn forward(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<Tensor> {
        self.embed.check(x_t, t, m)?;
        let h = self.cfg.hidden;
        // h0 = LN(P + x_t + e), μ = LN(P + m): one position table, one LayerNorm (§4.2).
        let mut hs = self.embed.latents(x_t, t)?;
        match self.cfg.motion_fusion {
            MotionFusion::Concat => {
                let mu = self.embed.motion(m)?;
                for blk in &self.blocks {
                    // Motion re-injected before every block (Eq. mdss3): u = [h, μ]. The block's
                    // output is u + Mixer(RMSNorm(u)), of which only the first H channels survive
                    // (the motion half is replaced by μ again), so only those are computed:
                    // h ← h + Mixer(RMSNorm(u))[..H], identical to the official result.
                    let u = Tensor::cat(&[&hs, &mu], 2)?;
                    hs = (&hs + blk.mix_head(&u, Some(h))?)?;
                }
            }
            MotionFusion::Sum => {
                let mu = self.embed.motion(m)?;
                for blk in &self.blocks {
                    hs = (&hs + blk.mix(&(&hs + &mu)?)?)?;
                }
            }
            MotionFusion::Early => {
                // Ablation v2: μ merged once into the latents, then vanilla selective scans.
                hs = (hs + self.embed.motion(m)?)?;
                for blk in &self.blocks {
                    hs = blk.forward(&hs)?;
                }
            }
            MotionFusion::None => {
                for blk in &self.blocks {
                    hs = blk.forward(&hs)?;
                }
            }
        }
        Ok(self.embed.output(&hs)?)
    }
}
