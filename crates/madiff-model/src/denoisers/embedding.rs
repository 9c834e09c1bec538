//! What every denoiser does to its inputs before its blocks and after them: the sinusoidal
//! timestep embedding and its MLP, the learned position table shared by the latent and motion
//! streams, and the one LayerNorm used on both streams and on the output (official-code.md §4.2,
//! steps 1-4 and 6).

use super::layers::LayerNorm;
use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::params::{Init, Scope};
use candle_core::{Device, Tensor};

/// Sinusoidal timestep embedding, cosines first then sines (DiffuSeq's `timestep_embedding`,
/// official-code.md §5.4).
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

/// `time_embed.{0,2}`, `position_embeddings` and `LayerNorm` of a denoiser.
#[derive(Debug, Clone)]
pub struct FrameEmbedding {
    time_in: Linear,
    time_out: Linear,
    positions: Tensor,
    norm: LayerNorm,
    hidden: usize,
}

impl FrameEmbedding {
    /// Creates the parameters under `s` (a `model_denoise` scope), in the official order.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let h = cfg.hidden;
        let time_in = Linear::new(&s.pp("time_embed.0"), h, 2 * h, true)?;
        let time_out = Linear::new(&s.pp("time_embed.2"), 2 * h, h, true)?;
        let positions =
            s.pp("position_embeddings").param("weight", &[cfg.max_positions, h], Init::Normal(1.0))?;
        let norm = LayerNorm::new(&s.pp("LayerNorm"), h, cfg.ln_eps)?;
        Ok(Self { time_in, time_out, positions, norm, hidden: h })
    }

    /// Checks the shapes of a denoiser call: x_t and m (B, L, H), t (B,), L within the table.
    pub fn check(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<()> {
        let (b, l, h) = x_t.dims3()?;
        if h != self.hidden || t.len() != b || m.dims() != x_t.dims() {
            return Err(Error::input(
                "denoiser input",
                format!("x_t {:?}, t ({}), m {:?} for hidden {}", x_t.dims(), t.len(), m.dims(), self.hidden),
            ));
        }
        let rows = self.positions.dim(0)?;
        if l > rows {
            return Err(Error::input("x_t", format!("length {l} exceeds the position table ({rows})")));
        }
        Ok(())
    }

    /// The 2-layer SiLU MLP on the sinusoidal embedding of `t` (B,) → (B, H).
    pub fn time(&self, t: &[f32], device: &Device) -> candle_core::Result<Tensor> {
        let e = timestep_embedding(t, self.hidden, device)?;
        self.time_out.forward(&self.time_in.forward(&e)?.silu()?)
    }

    /// Rows 0…L−1 of the position table as (1, L, H).
    fn positions(&self, l: usize) -> candle_core::Result<Tensor> {
        self.positions.narrow(0, 0, l)?.unsqueeze(0)
    }

    /// The latent stream h0 = LN(P + x_t + e) (§4.2 step 3).
    pub fn latents(&self, x_t: &Tensor, t: &[f32]) -> candle_core::Result<Tensor> {
        let emb = self.time(t, x_t.device())?;
        let pos = self.positions(x_t.dim(1)?)?;
        self.norm.forward(&pos.broadcast_add(x_t)?.broadcast_add(&emb.unsqueeze(1)?)?)
    }

    /// The motion stream μ = LN(P + m) (§4.2 step 4: same table, same LayerNorm).
    pub fn motion(&self, m: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(&self.positions(m.dim(1)?)?.broadcast_add(m)?)
    }

    /// The output x̂0 = LN(h) (§4.2 step 6: the shared LayerNorm a third time).
    pub fn output(&self, h: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(h)
    }
}
