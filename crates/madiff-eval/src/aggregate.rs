//! Reducing a per-sample metric over K stochastic samples (OCT's
//! `evaluate_traj_stochastic`).

use serde::{Deserialize, Serialize};

/// How the K samples of one clip are reduced to one number per metric.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleReduction {
    /// Mean over samples: the peers' reported convention (OCT, Diff-IP2D).
    #[default]
    Mean,
    /// Best of K: the minimum over samples (OCT's "min ADE/FDE").
    BestOfK,
}

/// Mean, minimum and population standard deviation of a metric over the samples of one clip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleStats {
    /// Arithmetic mean.
    pub mean: f64,
    /// Minimum.
    pub min: f64,
    /// Population standard deviation (divisor K, as OCT's numpy branch and its rescaled torch
    /// branch).
    pub std: f64,
}

impl SampleStats {
    /// Statistics of `values` (non-empty).
    pub fn of(values: &[f64]) -> SampleStats {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        SampleStats { mean, min, std: var.sqrt() }
    }

    /// The value selected by `reduction`.
    pub fn reduced(&self, reduction: SampleReduction) -> f64 {
        match reduction {
            SampleReduction::Mean => self.mean,
            SampleReduction::BestOfK => self.min,
        }
    }
}

/// Mean of the values that are finite; `None` when there are none (the hotspot dataset mean
/// skips None/NaN in OCT's `affordance_eval.py`).
pub fn finite_mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (sum, n) =
        values.into_iter().filter(|v| v.is_finite()).fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_samples() {
        let s = SampleStats::of(&[1.0, 3.0]);
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.min, 1.0);
        assert_eq!(s.std, 1.0);
        assert_eq!(s.reduced(SampleReduction::BestOfK), 1.0);
    }

    #[test]
    fn finite_mean_skips_nan() {
        assert_eq!(finite_mean([1.0, f64::NAN, 3.0]), Some(2.0));
        assert_eq!(finite_mean([f64::NAN]), None);
    }
}
