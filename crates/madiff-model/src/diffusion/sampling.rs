//! Sampling loops: the official skipped-step ancestral DDPM with past anchoring, DDIM, and the
//! paper's CDC operation between steps (paper, "Inference with CDC").

use super::schedule::{NoiseSchedule, WhereF32};
use crate::error::Result;
use crate::madiff::{Encoded, Madiff, Masks};
use crate::params::standard_normal;
use candle_core::{Device, Tensor};
use rand::{rngs::StdRng, SeedableRng};

/// Which reverse update is applied at each listed timestep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SamplerKind {
    /// The official loop: at each listed t an ordinary DDPM step t → t−1 with that t's posterior
    /// coefficients, the result fed to the next listed t unchanged.
    SkippedDdpm,
    /// DDIM between consecutive listed timesteps; `eta` = 0 is deterministic.
    Ddim {
        /// Stochasticity η of DDIM (0: deterministic, 1: DDPM-like variance).
        eta: f64,
    },
}

/// The pixel grid of the canvas for CDC rounding: normalised = pixel / size · scale − offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CdcGrid {
    /// Image width in pixels.
    pub width: f32,
    /// Image height in pixels.
    pub height: f32,
    /// Scale of the normalisation (1 for EgoPAT3D's [−0.5, 0.5], 2 for H2O's [−1, 1]).
    pub scale: f32,
    /// Offset of the normalisation (0.5 for EgoPAT3D, 1 for H2O).
    pub offset: f32,
}

impl CdcGrid {
    /// EgoPAT3D-DT clips: 960×540, coordinates x/960 − 0.5.
    pub fn egopat3d() -> Self {
        Self { width: 960.0, height: 540.0, scale: 1.0, offset: 0.5 }
    }

    /// Rounds centred waypoints (…, 2) to the nearest pixel centre of the grid.
    pub fn round(&self, traj: &Tensor) -> candle_core::Result<Tensor> {
        let size = Tensor::new(&[self.width / self.scale, self.height / self.scale], traj.device())?;
        let px = (traj + self.offset as f64)?.broadcast_mul(&size)?.round()?;
        px.broadcast_div(&size)? - self.offset as f64
    }
}

/// Options of a sampling run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleOptions {
    /// Stride through the T timesteps (333 → 999, 666, 333, 0).
    pub gap: usize,
    /// Reverse update.
    pub kind: SamplerKind,
    /// CDC between steps (paper preset), or none (official release).
    pub cdc: Option<CdcGrid>,
    /// Scale of every Gaussian draw (start state and step noise): 1 samples the learned
    /// distribution (official); below 1 concentrates the samples around its mode, trading
    /// diversity for accuracy under mean-over-samples metrics.
    pub temperature: f64,
}

impl SampleOptions {
    /// The official EgoPAT3D-DT sampler: gap 333, skipped DDPM, no CDC.
    pub fn official() -> Self {
        Self { gap: 333, kind: SamplerKind::SkippedDdpm, cdc: None, temperature: 1.0 }
    }
}

/// Where the Gaussian draws of a sampling run come from: one draw for the start state, then
/// one per listed timestep (also at t = 0, where it is unused, so sources stay aligned).
pub trait NoiseSource {
    /// A standard-normal tensor of `shape`.
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor>;
}

/// Standard-normal draws from a seeded generator: the same seed gives the same samples.
pub struct SeededNoise(StdRng);

impl SeededNoise {
    /// A source seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(StdRng::seed_from_u64(seed))
    }
}

impl NoiseSource for SeededNoise {
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| standard_normal(&mut self.0)).collect();
        Ok(Tensor::from_vec(v, shape, device)?)
    }
}

/// Given tensors, handed out in order (golden-file replay).
pub struct GivenNoise(pub std::collections::VecDeque<Tensor>);

impl NoiseSource for GivenNoise {
    fn draw(&mut self, shape: &[usize], _device: &Device) -> Result<Tensor> {
        let t = self
            .0
            .pop_front()
            .ok_or_else(|| crate::Error::input("noise", "ran out of given noise tensors"))?;
        if t.dims() != shape {
            return Err(crate::Error::input("noise", format!("given {:?}, needed {:?}", t.dims(), shape)));
        }
        Ok(t)
    }
}

/// The result of a sampling run.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// The listed timesteps, in the order applied.
    pub steps: Vec<usize>,
    /// The latent state after each step (past anchored), (B, L, H) each.
    pub states: Vec<Tensor>,
    /// Decoded waypoints of the final state (B, L, 2), centred coordinates.
    pub waypoints: Tensor,
}

fn per_batch(v: f64, b: usize, device: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_vec(vec![v as f32; b], (b, 1, 1), device)
}

/// Samples future latents for an encoded batch and decodes them.
///
/// Start state: f with the future slots (n_obs ≤ l < n) replaced by noise; padding keeps f.
/// After every step the past slots are reset to f (anchoring). `enc.motion` should carry the
/// test-time egomotion (future frames holding the last observed homography).
pub fn sample(
    model: &Madiff,
    enc: &Encoded,
    masks: &Masks,
    schedule: &NoiseSchedule,
    opts: &SampleOptions,
    noise: &mut dyn NoiseSource,
) -> Result<Trajectory> {
    let f = &enc.latent;
    let (b, _, _) = f.dims3()?;
    let dev = f.device();
    let fut = &masks.future;
    let obs3 = masks.obs.unsqueeze(2)?.broadcast_as(f.shape())?;
    let fut3 = fut.unsqueeze(2)?.broadcast_as(f.shape())?;
    let tau = opts.temperature;
    let start = fut3.where_cond_f32(&noise.draw(f.dims(), dev)?.affine(tau, 0.0)?, f)?;
    let steps = schedule.skipped_timesteps(opts.gap);
    let mut x = start.clone();
    let mut states = Vec::with_capacity(steps.len());
    for (k, &t) in steps.iter().enumerate() {
        let mut x0 = model.denoiser.forward(&x, &vec![t as f32; b], &enc.motion)?;
        if let Some(grid) = &opts.cdc {
            // CDC: continuous latents → discrete pixels → continuous latents.
            let px = grid.round(&model.decode(&x0)?)?;
            x0 = fut3.where_cond_f32(&model.reencode(&px, &enc.glip)?, &x0)?;
        }
        let z = noise.draw(f.dims(), dev)?.affine(tau, 0.0)?;
        x = match opts.kind {
            SamplerKind::SkippedDdpm => {
                let mean = (x0.broadcast_mul(&per_batch(schedule.coef1[t], b, dev)?)?
                    + x.broadcast_mul(&per_batch(schedule.coef2[t], b, dev)?)?)?;
                if t == 0 {
                    mean
                } else {
                    (mean + z.affine((0.5 * schedule.model_log_variance[t]).exp(), 0.0)?)?
                }
            }
            SamplerKind::Ddim { eta } => {
                let a_t = schedule.alphas_cumprod[t];
                let a_prev = steps.get(k + 1).map_or(1.0, |&p| schedule.alphas_cumprod[p]);
                let eps = ((&x - x0.affine(a_t.sqrt(), 0.0)?)? / (1.0 - a_t).sqrt())?;
                let sigma =
                    eta * ((1.0 - a_prev) / (1.0 - a_t)).sqrt() * (1.0 - a_t / a_prev).max(0.0).sqrt();
                let dir = (1.0 - a_prev - sigma * sigma).max(0.0).sqrt();
                let mut next = (x0.affine(a_prev.sqrt(), 0.0)? + eps.affine(dir, 0.0)?)?;
                if sigma > 0.0 {
                    next = (next + z.affine(sigma, 0.0)?)?;
                }
                next
            }
        };
        x = obs3.where_cond_f32(&start, &x)?;
        states.push(x.clone());
    }
    let waypoints = model.decode(&x)?;
    Ok(Trajectory { steps, states, waypoints })
}

/// Draws `k` samples per clip in one batched run: the batch is tiled k times (sample-major),
/// each copy with its own noise. Returns waypoints of shape (k, B, L, 2).
pub fn sample_many(
    model: &Madiff,
    enc: &Encoded,
    masks: &Masks,
    schedule: &NoiseSchedule,
    opts: &SampleOptions,
    noise: &mut dyn NoiseSource,
    k: usize,
) -> Result<Tensor> {
    let (b, l, _) = enc.latent.dims3()?;
    let tile = |t: &Tensor| -> candle_core::Result<Tensor> { Tensor::cat(&vec![t; k.max(1)], 0) };
    let enc_k = Encoded {
        motion: tile(&enc.motion)?,
        glip: tile(&enc.glip)?,
        loc: tile(&enc.loc)?,
        latent: tile(&enc.latent)?,
    };
    let n_obs: Vec<usize> = (0..k.max(1)).flat_map(|_| masks.n_obs.iter().copied()).collect();
    let n_valid: Vec<usize> = (0..k.max(1)).flat_map(|_| masks.n_valid.iter().copied()).collect();
    let masks_k = Masks::with_observed(&n_valid, &n_obs, l, enc.latent.device())?;
    let run = sample(model, &enc_k, &masks_k, schedule, opts, noise)?;
    Ok(run.waypoints.reshape((k.max(1), b, l, 2))?)
}
