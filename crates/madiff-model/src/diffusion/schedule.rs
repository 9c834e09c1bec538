//! The Diffusion-LM "sqrt" schedule in f64 with its posterior coefficients.

use candle_core::{Result, Tensor};

/// Every per-timestep quantity of the diffusion, indexed 0…T−1.
#[derive(Debug, Clone)]
pub struct NoiseSchedule {
    /// β_i = min(1 − ᾱ((i+1)/T)/ᾱ(i/T), 0.999).
    pub betas: Vec<f64>,
    /// ᾱ_i = Π_{j≤i} (1 − β_j).
    pub alphas_cumprod: Vec<f64>,
    /// ᾱ_{i−1}, with ᾱ_{−1} = 1.
    pub alphas_cumprod_prev: Vec<f64>,
    /// β_i(1 − ᾱ_{i−1})/(1 − ᾱ_i).
    pub posterior_variance: Vec<f64>,
    /// Posterior mean coefficient of x̂0: β_i·sqrt(ᾱ_{i−1})/(1 − ᾱ_i).
    pub coef1: Vec<f64>,
    /// Posterior mean coefficient of x_t: (1 − ᾱ_{i−1})·sqrt(α_i)/(1 − ᾱ_i).
    pub coef2: Vec<f64>,
    /// log of the "fixed large" sampling variance [posterior_variance_1, β_1, …, β_{T−1}].
    pub model_log_variance: Vec<f64>,
}

impl NoiseSchedule {
    /// The sqrt schedule ᾱ(s) = 1 − sqrt(s + 1e-4) over `steps` steps (official T = 1000).
    pub fn sqrt(steps: usize) -> Self {
        let abar = |s: f64| 1.0 - (s + 1e-4).sqrt();
        let t = steps as f64;
        let betas: Vec<f64> =
            (0..steps).map(|i| (1.0 - abar((i + 1) as f64 / t) / abar(i as f64 / t)).min(0.999)).collect();
        Self::from_betas(betas)
    }

    /// All derived quantities from a β sequence.
    pub fn from_betas(betas: Vec<f64>) -> Self {
        let n = betas.len();
        let mut alphas_cumprod = Vec::with_capacity(n);
        let mut acc = 1.0;
        for b in &betas {
            acc *= 1.0 - b;
            alphas_cumprod.push(acc);
        }
        let alphas_cumprod_prev: Vec<f64> =
            (0..n).map(|i| if i == 0 { 1.0 } else { alphas_cumprod[i - 1] }).collect();
        let mut posterior_variance = vec![0.0; n];
        let mut coef1 = vec![0.0; n];
        let mut coef2 = vec![0.0; n];
        for i in 0..n {
            let (b, a, ap) = (betas[i], alphas_cumprod[i], alphas_cumprod_prev[i]);
            posterior_variance[i] = b * (1.0 - ap) / (1.0 - a);
            coef1[i] = b * ap.sqrt() / (1.0 - a);
            coef2[i] = (1.0 - ap) * (1.0 - b).sqrt() / (1.0 - a);
        }
        let model_log_variance =
            (0..n).map(|i| if i == 0 { posterior_variance[1.min(n - 1)] } else { betas[i] }.ln()).collect();
        Self {
            betas,
            alphas_cumprod,
            alphas_cumprod_prev,
            posterior_variance,
            coef1,
            coef2,
            model_log_variance,
        }
    }

    /// Number of diffusion steps T.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// True for an empty schedule.
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// σ0 = sqrt(1 − ᾱ_0): the embedding jitter of the clean latent (0.1529714 for the sqrt schedule).
    pub fn jitter_std(&self) -> f64 {
        (1.0 - self.alphas_cumprod[0]).sqrt()
    }

    /// The official sampling timesteps: T−1, T−1−gap, … down to 0 (gap 333 → 999, 666, 333, 0).
    pub fn skipped_timesteps(&self, gap: usize) -> Vec<usize> {
        let gap = gap.max(1);
        (0..self.len()).rev().step_by(gap).collect()
    }

    /// Partial noising q(x_t | x0): sqrt(ᾱ_t)·x0 + sqrt(1 − ᾱ_t)·ε where `mask` (B, L) is 1,
    /// x0 elsewhere; `t` holds one timestep per batch item.
    pub fn q_sample(&self, x0: &Tensor, t: &[usize], noise: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let dev = x0.device();
        let a: Vec<f32> = t.iter().map(|&i| self.alphas_cumprod[i].sqrt() as f32).collect();
        let s: Vec<f32> = t.iter().map(|&i| (1.0 - self.alphas_cumprod[i]).sqrt() as f32).collect();
        let a = Tensor::from_vec(a, (t.len(), 1, 1), dev)?;
        let s = Tensor::from_vec(s, (t.len(), 1, 1), dev)?;
        let noised = (x0.broadcast_mul(&a)? + noise.broadcast_mul(&s)?)?;
        let m = mask.unsqueeze(2)?.broadcast_as(x0.shape())?;
        m.where_cond_f32(&noised, x0)
    }
}

/// `where(mask != 0, a, b)` for float 0/1 masks, differentiable in `a` and `b`.
pub trait WhereF32 {
    /// Selects `a` where `self` is 1 and `b` where it is 0.
    fn where_cond_f32(&self, a: &Tensor, b: &Tensor) -> Result<Tensor>;
}

impl WhereF32 for Tensor {
    fn where_cond_f32(&self, a: &Tensor, b: &Tensor) -> Result<Tensor> {
        let m = self.to_dtype(a.dtype())?;
        a.mul(&m)? + b.mul(&(1.0 - &m)?)?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs().max(1e-300)
    }

    #[test]
    fn matches_the_reference_table() {
        let s = NoiseSchedule::sqrt(1000);
        assert!(close(s.betas[0], 0.0234003, 1e-5));
        assert!(close(s.alphas_cumprod[0], 0.9765997, 1e-6));
        assert!(close(s.jitter_std(), 0.1529714, 1e-6));
        assert!(close(s.betas[1], 0.0130938, 1e-5));
        assert!(close(s.alphas_cumprod[333], 0.4262486, 1e-6));
        assert!(close(s.alphas_cumprod[666], 0.1850890, 1e-6));
        assert!(close(s.betas[998], 0.5264343, 1e-6));
        assert_eq!(s.betas[999], 0.999);
        assert!(close(s.alphas_cumprod[999], 4.5465e-7, 1e-4));
        assert!(close(s.coef1[999], 0.0213012, 1e-5));
        assert!(close(s.coef2[999], 0.0316084, 1e-5));
        assert!(close(s.coef1[666], 0.00176148, 1e-5));
        assert!(close(s.coef2[666], 0.997575, 1e-6));
        assert!(close(s.model_log_variance[666].exp(), 0.00333098, 1e-5));
        assert!(close(s.coef1[333], 0.00233196, 1e-5));
        assert!(close(s.model_log_variance[333].exp(), 0.00204724, 1e-5));
        assert_eq!((s.coef1[0], s.coef2[0]), (1.0, 0.0));
    }

    #[test]
    fn skipped_timesteps_follow_the_gap() {
        let s = NoiseSchedule::sqrt(1000);
        assert_eq!(s.skipped_timesteps(333), vec![999, 666, 333, 0]);
        assert_eq!(s.skipped_timesteps(999), vec![999, 0]);
    }
}
