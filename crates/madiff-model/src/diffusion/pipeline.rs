//! The sampling pipeline: a [`LatentDenoiser`] and a [`Scheduler`] composed with the past
//! anchoring of the official sampler, the paper's CDC operation between steps ("Inference with
//! CDC") and the noise temperature.

use super::latent::{LatentDenoiser, Precision, PreparedDenoiser, Tiling};
use super::sampling::{CdcGrid, NoiseSource, SampleOptions, Trajectory};
use super::schedule::{NoiseSchedule, WhereF32};
use super::scheduler::Scheduler;
use crate::error::{Error, Result};
use crate::madiff::{Encoded, Masks};
use crate::mamba::{CacheStats, PrefixCache};
use candle_core::Tensor;

/// A denoiser and a scheduler with what happens around each step.
///
/// Start state: the clean latent f with its future slots (n_obs ≤ l < n) replaced by a tempered
/// Gaussian draw; padding keeps f. At each of the scheduler's timesteps t the denoiser predicts
/// x̂0 = f(x_t, t, c); with CDC the future slots of x̂0 are decoded, rounded to the pixel grid
/// and encoded again; the scheduler steps with a fresh tempered draw; the past slots are reset
/// to the start state (anchoring, as the official sampler does). The final state is decoded.
///
/// With `reuse` (the default) the denoiser is bound to the run first
/// ([`LatentDenoiser::prepare`]): what depends only on the clips is computed once, and with
/// several samples per clip the anchored past frames, equal in every sample, once per clip. The
/// result equals the plain path's up to the order of floating-point sums.
pub struct SamplingPipeline<'a> {
    /// The network predicting x̂0.
    pub denoiser: &'a dyn LatentDenoiser,
    /// The reverse update and the timesteps it visits.
    pub scheduler: Box<dyn Scheduler + 'a>,
    /// CDC between steps (paper preset), or none (official release).
    pub cdc: Option<CdcGrid>,
    /// Scale of every Gaussian draw (start state and step noise): 1 samples the learned
    /// distribution (official); below 1 concentrates the samples around its mode.
    pub temperature: f64,
    /// Bind the denoiser to the run ([`LatentDenoiser::prepare`]); without it every step calls
    /// [`LatentDenoiser::denoise`] on the whole (tiled) batch, the plain path.
    pub reuse: bool,
    /// The arithmetic of the bound denoiser's large products (with `reuse`; f32 by default).
    pub precision: Precision,
}

/// The plain path: [`LatentDenoiser::denoise`] on the tiled conditioning at every step.
struct Plain<'a> {
    model: &'a dyn LatentDenoiser,
    cond: &'a Encoded,
}

impl PreparedDenoiser for Plain<'_> {
    fn denoise(&self, x_t: &Tensor, t: usize) -> Result<Tensor> {
        self.model.denoise(x_t, &vec![t; x_t.dim(0)?], self.cond)
    }
}

/// Errors unless the masks are (B, L) for latents (B, L, H).
fn check_masks(cond: &Encoded, masks: &Masks) -> Result<()> {
    let (b, l, _) = cond.latent.dims3()?;
    if masks.obs.dims() != [b, l] || masks.future.dims() != [b, l] {
        return Err(Error::input(
            "masks",
            format!(
                "shape {:?}, expected {:?} for latents {:?}",
                masks.obs.dims(),
                [b, l],
                cond.latent.dims()
            ),
        ));
    }
    Ok(())
}

/// `k` sample-major copies of every tensor of `cond` and of the masks' clips.
fn tile(cond: &Encoded, masks: &Masks, k: usize) -> Result<(Encoded, Masks)> {
    if k == 1 {
        return Ok((cond.clone(), masks.clone()));
    }
    let t = |t: &Tensor| -> candle_core::Result<Tensor> { Tensor::cat(&vec![t; k], 0) };
    let cond_k = Encoded {
        motion: t(&cond.motion)?,
        visual: t(&cond.visual)?,
        loc: t(&cond.loc)?,
        latent: t(&cond.latent)?,
    };
    let n_obs: Vec<usize> = (0..k).flat_map(|_| masks.n_obs.iter().copied()).collect();
    let n_valid: Vec<usize> = (0..k).flat_map(|_| masks.n_valid.iter().copied()).collect();
    let masks_k = Masks::with_observed(&n_valid, &n_obs, cond.latent.dim(1)?, cond.latent.device())?;
    Ok((cond_k, masks_k))
}

impl<'a> SamplingPipeline<'a> {
    /// `denoiser` stepped by `scheduler`, without CDC, at temperature 1, with reuse.
    pub fn new(denoiser: &'a dyn LatentDenoiser, scheduler: Box<dyn Scheduler + 'a>) -> Self {
        Self { denoiser, scheduler, cdc: None, temperature: 1.0, reuse: true, precision: Precision::F32 }
    }

    /// The pipeline `opts` describe over `schedule`.
    pub fn from_options(
        denoiser: &'a dyn LatentDenoiser,
        schedule: &NoiseSchedule,
        opts: &SampleOptions,
    ) -> Self {
        Self {
            denoiser,
            scheduler: opts.scheduler(schedule),
            cdc: opts.cdc,
            temperature: opts.temperature,
            reuse: true,
            precision: Precision::F32,
        }
    }

    /// Samples future latents for an encoded batch and decodes them. `noise` gives one draw for
    /// the start state, then one per timestep (also where the update leaves it unused, so the
    /// draws of different updates stay aligned). `cond` should carry the test-time egomotion
    /// (future frames holding the last observed homography).
    pub fn run(&self, cond: &Encoded, masks: &Masks, noise: &mut dyn NoiseSource) -> Result<Trajectory> {
        self.run_tiled(cond, masks, noise, 1)
    }

    /// Draws `k` samples per clip (at least one) in one batched run: the batch is tiled k times
    /// (sample-major), each copy with its own noise. Returns waypoints of shape (k, B, L, 2).
    pub fn run_many(
        &self,
        cond: &Encoded,
        masks: &Masks,
        noise: &mut dyn NoiseSource,
        k: usize,
    ) -> Result<Tensor> {
        let k = k.max(1);
        let (b, l, _) = cond.latent.dims3()?;
        let run = self.run_tiled(cond, masks, noise, k)?;
        Ok(run.waypoints.reshape((k, b, l, 2))?)
    }

    /// [`SamplingPipeline::run_many`] for one clip (batch 1) continuing a prefix cache of its
    /// past: the cache is brought up to the clip's first n_obs tokens ([`PrefixCache::sync`]
    /// computes only the past tokens after the reused ones), and every step runs only the future
    /// tokens of the k samples from the cached states. Returns waypoints (k, 1, L, 2) equal to
    /// `run_many`'s for the same noise up to the order of floating-point sums, with what the
    /// sync reused and computed.
    ///
    /// Runs the same noise draws, CDC, anchoring and precision as `run_many`, whatever `reuse`
    /// says. Where the denoiser cannot continue a cache ([`LatentDenoiser::prepare_cached`]:
    /// other denoisers, bidirectional scans, summed egomotion, reference kernels, other devices)
    /// it runs `run_many` and reports [`CacheStats::cached`] false, leaving the cache as it was.
    pub fn run_many_cached(
        &self,
        cond: &Encoded,
        masks: &Masks,
        noise: &mut dyn NoiseSource,
        k: usize,
        cache: &mut PrefixCache,
    ) -> Result<(Tensor, CacheStats)> {
        let k = k.max(1);
        let (b, l, _) = cond.latent.dims3()?;
        check_masks(cond, masks)?;
        if b != 1 || masks.n_obs.len() != 1 {
            return Err(Error::input("cond", format!("a batch of {b} clips; a prefix cache holds one clip")));
        }
        let steps = self.scheduler.timesteps().to_vec();
        match self.denoiser.prepare_cached(cond, masks.n_obs[0], &steps, self.precision, cache)? {
            None => Ok((self.run_many(cond, masks, noise, k)?, CacheStats::default())),
            Some((den, stats)) => {
                let (cond_k, masks_k) = tile(cond, masks, k)?;
                let run = self.steps(den.as_ref(), &cond_k, &masks_k, noise)?;
                Ok((run.waypoints.reshape((k, b, l, 2))?, stats))
            }
        }
    }

    /// [`SamplingPipeline::run`] on `k` sample-major copies of the batch.
    fn run_tiled(
        &self,
        cond: &Encoded,
        masks: &Masks,
        noise: &mut dyn NoiseSource,
        k: usize,
    ) -> Result<Trajectory> {
        let l = cond.latent.dim(1)?;
        check_masks(cond, masks)?;
        let k = k.max(1);
        let (cond_k, masks_k) = tile(cond, masks, k)?;
        // Copies of a clip agree on its anchored past; one copy shares nothing.
        let shared_prefix = match k {
            1 => 0,
            _ => masks.n_obs.iter().copied().min().unwrap_or(0).min(l.saturating_sub(1)),
        };
        let prepared = match self.reuse {
            true => self.denoiser.prepare(cond, Tiling { samples: k, shared_prefix }, self.precision)?,
            false if self.precision == Precision::Bf16 => {
                return Err(Error::input("precision", "bf16 needs reuse (the plain path is f32)"));
            }
            false => None,
        };
        let plain = Plain { model: self.denoiser, cond: &cond_k };
        let den: &dyn PreparedDenoiser = prepared.as_deref().unwrap_or(&plain);
        self.steps(den, &cond_k, &masks_k, noise)
    }

    /// The sampling loop over the (tiled) batch `cond` with its masks, the denoiser `den`
    /// predicting x̂0 for the whole batch.
    fn steps(
        &self,
        den: &dyn PreparedDenoiser,
        cond: &Encoded,
        masks: &Masks,
        noise: &mut dyn NoiseSource,
    ) -> Result<Trajectory> {
        let f = &cond.latent;
        let dev = f.device();
        let obs3 = masks.obs.unsqueeze(2)?.broadcast_as(f.shape())?;
        let fut3 = masks.future.unsqueeze(2)?.broadcast_as(f.shape())?;
        let tau = self.temperature;
        // The observed rows of a draw are never read (they are anchored to f): only the others
        // (future and padding) are drawn.
        let used: Vec<bool> = masks.obs.flatten_all()?.to_vec1::<f32>()?.iter().map(|&v| v == 0.0).collect();
        let start = fut3.where_cond_f32(&noise.draw_rows(f.dims(), &used, dev)?.affine(tau, 0.0)?, f)?;
        let steps = self.scheduler.timesteps().to_vec();
        let mut x = start.clone();
        let mut states = Vec::with_capacity(steps.len());
        for &t in &steps {
            let mut x0 = den.denoise(&x, t)?;
            if let Some(grid) = &self.cdc {
                // CDC: continuous latents → discrete pixels → continuous latents.
                let px = grid.round(&self.denoiser.decode(&x0)?)?;
                x0 = fut3.where_cond_f32(&self.denoiser.reencode(&px, cond)?, &x0)?;
            }
            let z = match self.scheduler.uses_noise(t)? {
                true => noise.draw_rows(f.dims(), &used, dev)?.affine(tau, 0.0)?,
                // An update that reads no noise: its draw is skipped, not computed.
                false => {
                    noise.skip(f.dims(), dev)?;
                    x.zeros_like()?
                }
            };
            x = self.scheduler.step(&x0, t, &x, &z)?;
            x = obs3.where_cond_f32(&start, &x)?;
            states.push(x.clone());
        }
        let waypoints = self.denoiser.decode(&x)?;
        Ok(Trajectory { steps, states, waypoints })
    }
}

/// Samples an encoded batch with the pipeline `opts` describe ([`SamplingPipeline::run`]).
pub fn sample(
    model: &dyn LatentDenoiser,
    cond: &Encoded,
    masks: &Masks,
    schedule: &NoiseSchedule,
    opts: &SampleOptions,
    noise: &mut dyn NoiseSource,
) -> Result<Trajectory> {
    SamplingPipeline::from_options(model, schedule, opts).run(cond, masks, noise)
}

/// `k` samples per clip with the pipeline `opts` describe ([`SamplingPipeline::run_many`]):
/// waypoints of shape (k, B, L, 2).
pub fn sample_many(
    model: &dyn LatentDenoiser,
    cond: &Encoded,
    masks: &Masks,
    schedule: &NoiseSchedule,
    opts: &SampleOptions,
    noise: &mut dyn NoiseSource,
    k: usize,
) -> Result<Tensor> {
    SamplingPipeline::from_options(model, schedule, opts).run_many(cond, masks, noise, k)
}
