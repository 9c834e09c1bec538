//! Reverse-process schedulers as objects, kept apart from the network as diffusers keeps its
//! schedulers apart from its models: each owns the noise schedule and the timesteps it visits,
//! adds noise for training, and turns a predicted clean latent x̂0 at a listed timestep t into
//! the next state. Anchoring, CDC and the noise draws belong to the sampling pipeline.
//!
//! Two updates: the official skipped-step ancestral DDPM ([`SkippedDdpm`]) and DDIM
//! ([`Ddim`], Song et al. 2021, Eqs. 12 and 16).

use super::schedule::NoiseSchedule;
use crate::error::{Error, Result};
use candle_core::{Device, Tensor};

/// A reverse-process update over a fixed list of timesteps of one noise schedule.
pub trait Scheduler: Send + Sync {
    /// The noise schedule stepped through.
    fn schedule(&self) -> &NoiseSchedule;

    /// The timesteps visited, in the order applied (gap 333 over T = 1000: 999, 666, 333, 0).
    fn timesteps(&self) -> &[usize];

    /// The forward process q(x_t | x0) with partial noising: sqrt(ᾱ_t)·x0 + sqrt(1 − ᾱ_t)·ε
    /// where `mask` (B, L) is 1, x0 elsewhere; `t` holds one timestep per batch item.
    fn add_noise(&self, x0: &Tensor, noise: &Tensor, t: &[usize], mask: &Tensor) -> Result<Tensor> {
        check_timesteps(self.schedule(), t)?;
        Ok(self.schedule().q_sample(x0, t, noise, mask)?)
    }

    /// One reverse update: from the state `x_t` (B, L, H) at the listed timestep `t` and the
    /// model's clean-latent prediction `model_output` = x̂0, the state the next listed timestep
    /// starts from. `noise` is the (already tempered) Gaussian draw of this step, of the shape of
    /// `x_t`; an update may leave it unused ([`Scheduler::uses_noise`]).
    fn step(&self, model_output: &Tensor, t: usize, x_t: &Tensor, noise: &Tensor) -> Result<Tensor>;

    /// Whether [`Scheduler::step`] at `t` reads its noise (where it does not, any tensor of the
    /// state's shape gives the same update).
    fn uses_noise(&self, t: usize) -> Result<bool> {
        let _ = t;
        Ok(true)
    }
}

/// Errors unless every timestep of `t` lies in the schedule.
fn check_timesteps(schedule: &NoiseSchedule, t: &[usize]) -> Result<()> {
    match t.iter().find(|&&v| v >= schedule.len()) {
        Some(v) => {
            Err(Error::input("t", format!("timestep {v} outside a schedule of {} steps", schedule.len())))
        }
        None => Ok(()),
    }
}

/// One value per batch item, shaped (B, 1, 1) to broadcast over (B, L, H).
fn per_batch(v: f64, b: usize, device: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_vec(vec![v as f32; b], (b, 1, 1), device)
}

/// The official sampler: at each listed t an ordinary ancestral DDPM step t → t−1 with that
/// t's posterior mean coefficients and the "fixed large" variance, the result fed to the next
/// listed t unchanged (the skipped timesteps between them are never visited). At t = 0 the
/// posterior mean is returned without noise.
#[derive(Debug, Clone)]
pub struct SkippedDdpm {
    schedule: NoiseSchedule,
    timesteps: Vec<usize>,
}

impl SkippedDdpm {
    /// The sampler visiting T−1, T−1−gap, … down to 0 of `schedule` (a gap of 0 counts as 1).
    pub fn new(schedule: &NoiseSchedule, gap: usize) -> Self {
        Self { schedule: schedule.clone(), timesteps: schedule.skipped_timesteps(gap) }
    }
}

impl Scheduler for SkippedDdpm {
    fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// x_{t−1} = coef1_t·x̂0 + coef2_t·x_t + exp(½·log σ²_t)·z, without the noise at t = 0.
    fn step(&self, model_output: &Tensor, t: usize, x_t: &Tensor, noise: &Tensor) -> Result<Tensor> {
        let s = &self.schedule;
        check_timesteps(s, &[t])?;
        let (b, dev) = (x_t.dim(0)?, x_t.device());
        let mean = (model_output.broadcast_mul(&per_batch(s.coef1[t], b, dev)?)?
            + x_t.broadcast_mul(&per_batch(s.coef2[t], b, dev)?)?)?;
        if t == 0 {
            return Ok(mean);
        }
        Ok((mean + noise.affine((0.5 * s.model_log_variance[t]).exp(), 0.0)?)?)
    }

    fn uses_noise(&self, t: usize) -> Result<bool> {
        Ok(t != 0)
    }
}

/// DDIM between consecutive listed timesteps t → s (after the last one, s is the clean data,
/// ᾱ_s = 1): x_s = sqrt(ᾱ_s)·x̂0 + sqrt(1 − ᾱ_s − σ²)·ε̂ + σ·z with
/// ε̂ = (x_t − sqrt(ᾱ_t)·x̂0)/sqrt(1 − ᾱ_t) and
/// σ = η·sqrt((1 − ᾱ_s)/(1 − ᾱ_t))·sqrt(1 − ᾱ_t/ᾱ_s).
#[derive(Debug, Clone)]
pub struct Ddim {
    /// Stochasticity η (0: deterministic, 1: the DDPM posterior variance between listed steps).
    pub eta: f64,
    schedule: NoiseSchedule,
    timesteps: Vec<usize>,
}

impl Ddim {
    /// DDIM with stochasticity `eta` visiting T−1, T−1−gap, … of `schedule` (the official
    /// sampler's timesteps; a gap of 0 counts as 1).
    pub fn new(schedule: &NoiseSchedule, gap: usize, eta: f64) -> Self {
        Self { eta, schedule: schedule.clone(), timesteps: schedule.skipped_timesteps(gap) }
    }

    /// ᾱ of the listed timestep after `t` (1 after the last one); an error for an unlisted `t`.
    fn alpha_prev(&self, t: usize) -> Result<f64> {
        let k = self.timesteps.iter().position(|&v| v == t).ok_or_else(|| {
            Error::input("t", format!("timestep {t} is not one of the DDIM timesteps {:?}", self.timesteps))
        })?;
        Ok(self.timesteps.get(k + 1).map_or(1.0, |&p| self.schedule.alphas_cumprod[p]))
    }

    /// The step's noise scale σ at the listed timestep `t`.
    fn sigma(&self, t: usize) -> Result<f64> {
        let (a_prev, a_t) = (self.alpha_prev(t)?, self.schedule.alphas_cumprod[t]);
        Ok(self.eta * ((1.0 - a_prev) / (1.0 - a_t)).sqrt() * (1.0 - a_t / a_prev).max(0.0).sqrt())
    }
}

impl Scheduler for Ddim {
    fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    fn uses_noise(&self, t: usize) -> Result<bool> {
        Ok(self.sigma(t)? > 0.0)
    }

    fn step(&self, model_output: &Tensor, t: usize, x_t: &Tensor, noise: &Tensor) -> Result<Tensor> {
        let a_prev = self.alpha_prev(t)?;
        let a_t = self.schedule.alphas_cumprod[t];
        let x0 = model_output;
        let eps = ((x_t - x0.affine(a_t.sqrt(), 0.0)?)? / (1.0 - a_t).sqrt())?;
        let sigma = self.sigma(t)?;
        let dir = (1.0 - a_prev - sigma * sigma).max(0.0).sqrt();
        let mut next = (x0.affine(a_prev.sqrt(), 0.0)? + eps.affine(dir, 0.0)?)?;
        if sigma > 0.0 {
            next = (next + noise.affine(sigma, 0.0)?)?;
        }
        Ok(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_visit_the_official_timesteps() {
        let s = NoiseSchedule::sqrt(1000);
        assert_eq!(SkippedDdpm::new(&s, 333).timesteps(), &[999, 666, 333, 0]);
        assert_eq!(Ddim::new(&s, 250, 0.0).timesteps(), &[999, 749, 499, 249]);
    }

    #[test]
    fn unlisted_or_out_of_range_timesteps_are_errors() {
        let s = NoiseSchedule::sqrt(10);
        let x = Tensor::zeros((1, 2, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        let ddim = Ddim::new(&s, 3, 0.0);
        assert!(ddim.step(&x, 5, &x, &x).unwrap_err().to_string().contains("timestep 5"));
        assert!(ddim.step(&x, 9, &x, &x).is_ok());
        let ddpm = SkippedDdpm::new(&s, 3);
        assert!(ddpm.step(&x, 10, &x, &x).unwrap_err().to_string().contains("timestep 10"));
        let mask = Tensor::ones((1, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(ddpm.add_noise(&x, &x, &[10], &mask).is_err());
    }

    #[test]
    fn deterministic_ddim_ends_on_its_prediction() {
        // The last DDIM step goes to ᾱ = 1: x̂0 itself whatever x_t is.
        let s = NoiseSchedule::sqrt(100);
        let ddim = Ddim::new(&s, 50, 0.0);
        let x0 = Tensor::new(&[[[0.25f32, -1.0]]], &Device::Cpu).unwrap();
        let xt = Tensor::new(&[[[3.0f32, 2.0]]], &Device::Cpu).unwrap();
        let out = ddim.step(&x0, 49, &xt, &xt).unwrap();
        assert_eq!(out.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![0.25, -1.0]);
    }

    #[test]
    fn a_step_reads_its_noise_exactly_where_it_says_it_does() {
        let s = NoiseSchedule::sqrt(100);
        let dev = Device::Cpu;
        let x0 = Tensor::new(&[[[0.25f32, -1.0]]], &dev).unwrap();
        let xt = Tensor::new(&[[[3.0f32, 2.0]]], &dev).unwrap();
        let (z1, z2) =
            (Tensor::new(&[[[0.5f32, 0.1]]], &dev).unwrap(), Tensor::new(&[[[-2.0f32, 4.0]]], &dev).unwrap());
        let schedulers: [Box<dyn Scheduler>; 3] = [
            Box::new(SkippedDdpm::new(&s, 33)),
            Box::new(Ddim::new(&s, 33, 0.0)),
            Box::new(Ddim::new(&s, 33, 1.0)),
        ];
        for sch in &schedulers {
            for &t in sch.timesteps() {
                let a = sch.step(&x0, t, &xt, &z1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let b = sch.step(&x0, t, &xt, &z2).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert_eq!(sch.uses_noise(t).unwrap(), a != b, "timestep {t}");
            }
        }
        assert!(!SkippedDdpm::new(&s, 33).uses_noise(0).unwrap());
        assert!(SkippedDdpm::new(&s, 33).uses_noise(33).unwrap());
    }
}
