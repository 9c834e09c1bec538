//! The training objective of the official code: embedding jitter, partial noising of the future
//! and padding slots, x0 prediction and every loss term, weighted per sample by the timestep
//! sampler's importance weights. It runs any [`LatentDiffusionModel`].

use super::latent::LatentDiffusionModel;
use super::sampling::NoiseSource;
use super::schedule::{NoiseSchedule, WhereF32};
use super::timestep_sampler::TimestepDraw;
use crate::error::{Error, Result};
use crate::losses::{self, LossWeights};
use crate::madiff::{Batch, Masks};
use candle_core::Tensor;

/// Every per-sample term (each (B,)) and the weighted batch loss (a scalar).
#[derive(Debug, Clone)]
pub struct TrainingLosses {
    /// Latent MSE against x̃0 (f at t = 0).
    pub mse: Tensor,
    /// Prior term.
    pub prior: Tensor,
    /// Decoded-trajectory error on valid frames.
    pub decoded: Tensor,
    /// Decoded clean-latent ("vanilla") error on valid frames.
    pub reg: Tensor,
    /// Angle loss on future frames.
    pub angle: Tensor,
    /// Length loss on future frames.
    pub length: Tensor,
    /// Weighted per-sample total (what the loss-aware sampler records).
    pub total: Tensor,
    /// mean_b(w_b · total_b): the loss to back-propagate.
    pub loss: Tensor,
}

/// Computes the training losses of one batch at the drawn timesteps (one per clip, each inside
/// the schedule). `noise` supplies the jitter ε0 and the forward-process noise ε, in that order.
pub fn training_losses(
    model: &dyn LatentDiffusionModel,
    batch: &Batch,
    masks: &Masks,
    schedule: &NoiseSchedule,
    draw: &TimestepDraw,
    weights: &LossWeights,
    noise: &mut dyn NoiseSource,
) -> Result<TrainingLosses> {
    let bs = batch.n_valid.len();
    if draw.t.len() != bs || draw.weights.len() != bs {
        return Err(Error::input(
            "draw",
            format!("{} timesteps and {} weights for a batch of {bs}", draw.t.len(), draw.weights.len()),
        ));
    }
    if let Some(t) = draw.t.iter().find(|&&t| t >= schedule.len()) {
        return Err(Error::input(
            "draw",
            format!("timestep {t} outside a schedule of {} steps", schedule.len()),
        ));
    }
    let enc = model.encode(batch, masks)?;
    let f = &enc.latent;
    let dev = f.device();
    // Embedding jitter on every slot, then noise on future and padding slots only.
    let x_tilde = (f + noise.draw(f.dims(), dev)?.affine(schedule.jitter_std(), 0.0)?)?;
    let noised = (1.0 - &masks.obs)?;
    let x_t = schedule.q_sample(&x_tilde, &draw.t, &noise.draw(f.dims(), dev)?, &noised)?;
    let x0_hat = model.denoise(&x_t, &draw.t, &enc)?;
    // At t = 0 the target is the un-jittered f.
    let at_zero: Vec<f32> = draw.t.iter().map(|&v| if v == 0 { 1.0 } else { 0.0 }).collect();
    let at_zero = Tensor::from_vec(at_zero, (draw.t.len(), 1), dev)?.broadcast_as(masks.obs.shape())?;
    let target = at_zero.unsqueeze(2)?.broadcast_as(f.shape())?.where_cond_f32(f, &x_tilde)?;
    let mse = losses::latent_mse(&target, &x0_hat, &masks.valid)?;
    let prior = losses::prior_term(&x_tilde, *schedule.alphas_cumprod.last().unwrap_or(&0.0))?;
    let gt = batch.traj.broadcast_mul(&masks.valid.unsqueeze(2)?)?;
    let pred = model.decode(&x0_hat)?;
    let vanilla = model.decode(f)?;
    let decoded = losses::trajectory_sq_error(&pred, &gt, &masks.valid)?;
    let reg = losses::trajectory_sq_error(&vanilla, &gt, &masks.valid)?;
    let angle = losses::angle_loss(&pred, &gt, &masks.future)?;
    let length = losses::length_loss(&pred, &gt, &masks.future)?;
    let w = weights;
    let total = (mse.affine(w.latent, 0.0)?
        + prior.affine(w.prior, 0.0)?
        + decoded.affine(w.decoded, 0.0)?
        + reg.affine(w.reg, 0.0)?
        + angle.affine(w.angle, 0.0)?
        + length.affine(w.length, 0.0)?)?;
    let iw = Tensor::from_vec(draw.weights.clone(), draw.weights.len(), dev)?;
    let loss = (&total * iw)?.mean_all()?;
    Ok(TrainingLosses { mse, prior, decoded, reg, angle, length, total, loss })
}
