//! HOIMamba, the motion-aware Mamba denoiser (official-code.md §4.2; paper Eq. mdss_par).

use crate::config::{ModelConfig, MotionFusion};
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::mamba::MambaBlock;
use crate::ops::{self, reference};
use crate::params::{Init, Kernels, Scope};
use candle_core::{Device, Tensor};

/// Sinusoidal timestep embedding, cosines first then sines (DiffuSeq's `timestep_embedding`).
///
/// Computed as PyTorch does in f32: freq_k = exp(−ln(10⁴)·k/half), arg = t·freq_k.
pub fn timestep_embedding(t: &[f32], dim: usize, device: &Device) -> candle_core::Result<Tensor> {
    let half = dim / 2;
    let freqs: Vec<f32> =
        (0..half).map(|k| ((-(10000f64.ln()) * k as f64 / half as f64).exp()) as f32).collect();
    let mut out = vec![0f32; t.len() * dim];
    for (b, &tb) in t.iter().enumerate() {
        for (k, &f) in freqs.iter().enumerate() {
            let arg = (tb * f) as f64;
            out[b * dim + k] = arg.cos() as f32;
            out[b * dim + half + k] = arg.sin() as f32;
        }
    }
    Tensor::from_vec(out, (t.len(), dim), device)
}

/// The denoiser x̂0 = HOIMamba(x_t, t, m), parameters under `model_denoise.`.
#[derive(Debug, Clone)]
pub struct HoiMamba {
    time_in: Linear,
    time_out: Linear,
    positions: Tensor,
    ln_w: Tensor,
    ln_b: Tensor,
    blocks: Vec<MambaBlock>,
    cfg: ModelConfig,
    kernels: Kernels,
}

impl HoiMamba {
    /// Creates every `model_denoise.*` parameter with the official initialisation.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let h = cfg.hidden;
        let time_in = Linear::new(&s.pp("time_embed.0"), h, 2 * h, true)?;
        let time_out = Linear::new(&s.pp("time_embed.2"), 2 * h, h, true)?;
        let positions =
            s.pp("position_embeddings").param("weight", &[cfg.max_positions, h], Init::Normal(1.0))?;
        let ln = s.pp("LayerNorm");
        let ln_w = ln.param("weight", &[h], Init::Const(1.0))?;
        let ln_b = ln.param("bias", &[h], Init::Const(0.0))?;
        let layers = s.pp("mamba_encoder.layers");
        let blocks = (0..cfg.n_layers)
            .map(|i| MambaBlock::new(cfg, &layers.pp(i.to_string())))
            .collect::<Result<_>>()?;
        Ok(Self { time_in, time_out, positions, ln_w, ln_b, blocks, cfg: cfg.clone(), kernels: s.kernels() })
    }

    fn layer_norm(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self.kernels {
            Kernels::Fused => ops::layer_norm(x, &self.ln_w, &self.ln_b, self.cfg.ln_eps),
            Kernels::Reference => reference::layer_norm(x, &self.ln_w, &self.ln_b, self.cfg.ln_eps),
        }
    }

    /// The 2-layer SiLU MLP on the sinusoidal embedding of `t` (B,) → (B, H).
    pub fn time_embedding(&self, t: &[f32], device: &Device) -> candle_core::Result<Tensor> {
        let e = timestep_embedding(t, self.cfg.hidden, device)?;
        self.time_out.forward(&self.time_in.forward(&e)?.silu()?)
    }

    /// Predicts the clean latent from x_t (B, L, H) at timesteps `t` (B,) under encoded
    /// egomotion m (B, L, H).
    pub fn forward(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<Tensor> {
        let (b, l, h) = x_t.dims3()?;
        if h != self.cfg.hidden || t.len() != b || m.dims() != x_t.dims() {
            return Err(Error::input(
                "denoiser input",
                format!(
                    "x_t {:?}, t ({}), m {:?} for hidden {}",
                    x_t.dims(),
                    t.len(),
                    m.dims(),
                    self.cfg.hidden
                ),
            ));
        }
        if l > self.cfg.max_positions {
            return Err(Error::input(
                "x_t",
                format!("length {l} exceeds the position table ({})", self.cfg.max_positions),
            ));
        }
        let emb = self.time_embedding(t, x_t.device())?;
        let pos = self.positions.narrow(0, 0, l)?.unsqueeze(0)?;
        // h0 = LN(P + x_t + e), μ = LN(P + m): one position table, one LayerNorm (§4.2).
        let h0 = self.layer_norm(&pos.broadcast_add(x_t)?.broadcast_add(&emb.unsqueeze(1)?)?)?;
        let mut hs = h0;
        match self.cfg.motion_fusion {
            MotionFusion::Concat => {
                let mu = self.layer_norm(&pos.broadcast_add(m)?)?;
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
                let mu = self.layer_norm(&pos.broadcast_add(m)?)?;
                for blk in &self.blocks {
                    hs = (&hs + blk.mix(&(&hs + &mu)?)?)?;
                }
            }
            MotionFusion::None => {
                for blk in &self.blocks {
                    hs = blk.forward(&hs)?;
                }
            }
        }
        Ok(self.layer_norm(&hs)?)
    }
}
