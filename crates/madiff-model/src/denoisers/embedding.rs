//! What every denoiser does to its inputs before its blocks and after them: the sinusoidal
//! timestep embedding and its MLP, the learned position table shared by the latent and motion
//! streams, and the one LayerNorm used on both streams and on the output (steps 1-4 and 6
//! of the official forward pass); and [`BlockStack`], that frame around a stack of residual blocks of one
//! kind ([`DenoiserBlock`]), with the egomotion fused as [`MotionFusion`] says.

use super::layers::LayerNorm;
use crate::config::{ModelConfig, MotionFusion};
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::params::{Init, Scope, WeightCache};
use candle_core::{Device, DeviceLocation, Tensor};

/// Sinusoidal timestep embedding, cosines first then sines (DiffuSeq's `timestep_embedding`,
/// which the official code uses).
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
    /// Time embeddings kept for their next call, by the bits of t and the device
    /// ([`FrameEmbedding::time`]): a sampler asks for the same few timesteps, each repeated over
    /// its batch, in every run.
    times: WeightCache<(Vec<u32>, DeviceLocation), Tensor>,
}

/// Time embeddings a [`FrameEmbedding`] keeps.
const KEPT_TIMES: usize = 8;

impl FrameEmbedding {
    /// Creates the parameters under `s` (a `model_denoise` scope), in the official order.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let h = cfg.hidden;
        let time_in = Linear::new(&s.pp("time_embed.0"), h, 2 * h, true)?;
        let time_out = Linear::new(&s.pp("time_embed.2"), 2 * h, h, true)?;
        let positions =
            s.pp("position_embeddings").param("weight", &[cfg.max_positions, h], Init::Normal(1.0))?;
        let norm = LayerNorm::new(&s.pp("LayerNorm"), h, cfg.ln_eps)?;
        Ok(Self { time_in, time_out, positions, norm, hidden: h, times: WeightCache::new(KEPT_TIMES) })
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
        let compute = || {
            let e = timestep_embedding(t, self.hidden, device)?;
            self.time_out.forward(&self.time_in.forward(&e)?.silu()?)
        };
        let mut weights = self.time_in.tensors();
        weights.extend(self.time_out.tensors());
        // The same computation as before for the same t and weights: reused bit for bit.
        let key = (t.iter().map(|v| v.to_bits()).collect(), device.location());
        self.times.get_or(&weights, key, compute)
    }

    /// Rows 0…L−1 of the position table as (1, L, H).
    fn positions(&self, l: usize) -> candle_core::Result<Tensor> {
        self.positions.narrow(0, 0, l)?.unsqueeze(0)
    }

    /// The latent stream h0 = LN(P + x_t + e) (step 3 of the official forward pass).
    pub fn latents(&self, x_t: &Tensor, t: &[f32]) -> candle_core::Result<Tensor> {
        let emb = self.time(t, x_t.device())?;
        let pos = self.positions(x_t.dim(1)?)?;
        self.norm.forward(&pos.broadcast_add(x_t)?.broadcast_add(&emb.unsqueeze(1)?)?)
    }

    /// [`FrameEmbedding::latents`] of the frames `first..first + len` of a longer sequence,
    /// held by x_t (B, len, H): their rows of the position table, the same time embedding and
    /// LayerNorm. Errors where those frames run past the table.
    pub fn latents_at(&self, x_t: &Tensor, t: &[f32], first: usize) -> candle_core::Result<Tensor> {
        let emb = self.time(t, x_t.device())?;
        let pos = self.positions.narrow(0, first, x_t.dim(1)?)?.unsqueeze(0)?;
        self.norm.forward(&pos.broadcast_add(x_t)?.broadcast_add(&emb.unsqueeze(1)?)?)
    }

    /// [`FrameEmbedding::motion`] of the frames `first..first + len` of a longer sequence, held
    /// by m (B, len, H).
    pub fn motion_at(&self, m: &Tensor, first: usize) -> candle_core::Result<Tensor> {
        let pos = self.positions.narrow(0, first, m.dim(1)?)?.unsqueeze(0)?;
        self.norm.forward(&pos.broadcast_add(m)?)
    }

    /// Every parameter tensor, in a fixed order (the time MLP, the position table, the
    /// LayerNorm).
    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        let mut v = self.time_in.tensors();
        v.extend(self.time_out.tensors());
        v.push(&self.positions);
        v.extend(self.norm.tensors());
        v
    }

    /// Width H of the latents.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// The motion stream μ = LN(P + m) (step 4: same table, same LayerNorm).
    pub fn motion(&self, m: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(&self.positions(m.dim(1)?)?.broadcast_add(m)?)
    }

    /// The output x̂0 = LN(h) (step 6: the shared LayerNorm a third time).
    pub fn output(&self, h: &Tensor) -> candle_core::Result<Tensor> {
        self.norm.forward(h)
    }
}

/// The egomotion stream μ as one block receives it.
#[derive(Debug, Clone, Copy)]
pub enum BlockMotion<'a> {
    /// [`MotionFusion::Concat`]: re-injected before every block as `[h, μ]` (MDSS, Eq. mdss3).
    Concat(&'a Tensor),
    /// [`MotionFusion::Sum`]: re-injected before every block as `h + μ` (ablation v3).
    Sum(&'a Tensor),
    /// [`MotionFusion::Early`] (μ already merged into h0) or [`MotionFusion::None`]: h alone.
    Absent,
}

/// One residual block kind of a denoiser: its parameters and its update of the latent stream.
pub trait DenoiserBlock: Sized {
    /// The sub-scope of the denoiser's scope that holds block `i` as `<SCOPE>.<i>`.
    const SCOPE: &'static str;

    /// Creates the block's parameters under `s` (a `<SCOPE>.<i>` scope).
    fn build(cfg: &ModelConfig, s: &Scope) -> Result<Self>;

    /// The updated latent stream from h (B, L, H) and the egomotion as this block sees it.
    fn apply(&self, h: &Tensor, motion: BlockMotion<'_>) -> candle_core::Result<Tensor>;
}

/// x̂0 = f(x_t, t, m) for a stack of blocks `B`, parameters under `model_denoise.`
/// (`time_embed`, `position_embeddings`, `LayerNorm`, then `<B::SCOPE>.<i>.*`):
/// h0 = LN(P + x_t + e) and μ = LN(P + m) ([`FrameEmbedding`]), μ added once to h0 for Early
/// fusion, the blocks in order, x̂0 = LN(h).
#[derive(Debug, Clone)]
pub struct BlockStack<B> {
    embed: FrameEmbedding,
    blocks: Vec<B>,
    fusion: MotionFusion,
}

impl<B: DenoiserBlock> BlockStack<B> {
    /// Creates every parameter (the embedding, then `cfg.n_layers` blocks), in the official order
    /// and with the official initialisation.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let embed = FrameEmbedding::new(cfg, s)?;
        let layers = s.pp(B::SCOPE);
        let blocks =
            (0..cfg.n_layers).map(|i| B::build(cfg, &layers.pp(i.to_string()))).collect::<Result<_>>()?;
        Ok(Self { embed, blocks, fusion: cfg.motion_fusion })
    }

    /// The frame embedding (time, positions, the shared LayerNorm).
    pub fn embedding(&self) -> &FrameEmbedding {
        &self.embed
    }

    /// The blocks, in order.
    pub fn blocks(&self) -> &[B] {
        &self.blocks
    }

    /// How the egomotion enters the blocks.
    pub fn fusion(&self) -> MotionFusion {
        self.fusion
    }

    /// The 2-layer SiLU MLP on the sinusoidal embedding of `t` (B,) → (B, H).
    pub fn time_embedding(&self, t: &[f32], device: &Device) -> candle_core::Result<Tensor> {
        self.embed.time(t, device)
    }

    /// Predicts the clean latent from x_t (B, L, H) at timesteps `t` (B,) under encoded
    /// egomotion m (B, L, H); errors name the input with the wrong shape.
    pub fn forward(&self, x_t: &Tensor, t: &[f32], m: &Tensor) -> Result<Tensor> {
        self.embed.check(x_t, t, m)?;
        let mut h = self.embed.latents(x_t, t)?;
        let mu = match self.fusion {
            MotionFusion::None => None,
            _ => Some(self.embed.motion(m)?),
        };
        let motion = match (self.fusion, &mu) {
            (MotionFusion::Concat, Some(mu)) => BlockMotion::Concat(mu),
            (MotionFusion::Sum, Some(mu)) => BlockMotion::Sum(mu),
            (MotionFusion::Early, Some(mu)) => {
                h = (h + mu)?;
                BlockMotion::Absent
            }
            _ => BlockMotion::Absent,
        };
        for blk in &self.blocks {
            h = blk.apply(&h, motion)?;
        }
        Ok(self.embed.output(&h)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamStore;

    #[test]
    fn time_embeddings_are_kept_until_the_weights_change() {
        let cfg = ModelConfig::small();
        let dev = Device::Cpu;
        let store = ParamStore::new(&dev, 5, false);
        let emb = FrameEmbedding::new(&cfg, &store.root().pp("model_denoise")).unwrap();
        let a = emb.time(&[666.0; 3], &dev).unwrap();
        assert_eq!(a.id(), emb.time(&[666.0; 3], &dev).unwrap().id(), "computed again");
        assert_eq!(a.id(), emb.clone().time(&[666.0; 3], &dev).unwrap().id(), "a clone computed again");
        assert_ne!(a.id(), emb.time(&[666.0; 2], &dev).unwrap().id());
        assert_ne!(a.id(), emb.time(&[333.0; 3], &dev).unwrap().id());
        // Weights loaded in place: the embedding is computed with the new ones.
        let (_, var) = store.vars().into_iter().find(|(n, _)| n.ends_with("time_embed.2.bias")).unwrap();
        var.set(&(var.as_tensor() + 1.0).unwrap()).unwrap();
        let b = emb.time(&[666.0; 3], &dev).unwrap();
        let diff = (&b - &a).unwrap().abs().unwrap().min_all().unwrap().to_scalar::<f32>().unwrap();
        assert!((diff - 1.0).abs() < 1e-5, "the bias moved every value by {diff}, not 1");
        // A trainable MLP is computed on every call.
        let train = ParamStore::new(&dev, 5, true);
        let emb = FrameEmbedding::new(&cfg, &train.root().pp("model_denoise")).unwrap();
        assert_ne!(emb.time(&[666.0], &dev).unwrap().id(), emb.time(&[666.0], &dev).unwrap().id());
    }
}
