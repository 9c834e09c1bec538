//! The loss-aware second-moment timestep sampler with importance weights, as in
//! the official code.

use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Losses remembered per timestep before the sampler leaves its uniform warm-up.
pub const HISTORY: usize = 10;
/// Probability mass mixed in uniformly once warmed up.
pub const UNIFORM_MIX: f64 = 0.001;

/// A batch of timesteps with their importance weights w = 1/(T·p_t).
#[derive(Debug, Clone, PartialEq)]
pub struct TimestepDraw {
    /// One timestep per batch item.
    pub t: Vec<usize>,
    /// One importance weight per batch item.
    pub weights: Vec<f32>,
}

/// Samples timesteps ∝ sqrt(E\[loss²\]) over each timestep's last [`HISTORY`] losses.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LossAwareSampler {
    history: Vec<VecDeque<f64>>,
    /// The timesteps drawn from (`history[k]` belongs to `support[k]`); empty = all of
    /// `0..history.len()`.
    #[serde(default)]
    support: Vec<usize>,
    rng_state: u64,
    #[serde(skip, default = "fresh_rng")]
    rng: Option<StdRng>,
    draws: u64,
}

fn fresh_rng() -> Option<StdRng> {
    None
}

impl LossAwareSampler {
    /// A sampler over `steps` timesteps seeded with `seed`.
    pub fn new(steps: usize, seed: u64) -> Self {
        Self::over(Vec::new(), steps, seed)
    }

    /// A sampler over the given timesteps only (for instance the sampler's skipped grid
    /// 999, 666, 333, 0), seeded with `seed`; importance weights are w = 1/(|support|·p_t).
    /// An empty support means timestep 0 alone.
    pub fn on_support(support: Vec<usize>, seed: u64) -> Self {
        let n = support.len().max(1);
        Self::over(support, n, seed)
    }

    fn over(support: Vec<usize>, steps: usize, seed: u64) -> Self {
        Self {
            history: vec![VecDeque::with_capacity(HISTORY); steps],
            support,
            rng_state: seed,
            rng: None,
            draws: 0,
        }
    }

    /// The timestep of history slot `k`.
    fn timestep(&self, k: usize) -> usize {
        self.support.get(k).copied().unwrap_or(k)
    }

    /// The history slot of timestep `t`, if drawn from.
    fn slot(&self, t: usize) -> Option<usize> {
        if self.support.is_empty() {
            (t < self.history.len()).then_some(t)
        } else {
            self.support.iter().position(|&s| s == t)
        }
    }

    /// True once every timestep has [`HISTORY`] recorded losses.
    pub fn warmed_up(&self) -> bool {
        self.history.iter().all(|h| h.len() == HISTORY)
    }

    /// The sampling probabilities p_t.
    pub fn probabilities(&self) -> Vec<f64> {
        let n = self.history.len();
        if !self.warmed_up() {
            return vec![1.0 / n as f64; n];
        }
        let w: Vec<f64> = self
            .history
            .iter()
            .map(|h| (h.iter().map(|l| l * l).sum::<f64>() / h.len() as f64).sqrt())
            .collect();
        let total: f64 = w.iter().sum();
        w.iter().map(|wi| (1.0 - UNIFORM_MIX) * wi / total + UNIFORM_MIX / n as f64).collect()
    }

    fn rng(&mut self) -> &mut StdRng {
        let (seed, draws) = (self.rng_state, self.draws);
        self.rng.get_or_insert_with(|| {
            // Resumable: the generator is re-derived from the seed and the number of draws.
            let mut r = StdRng::seed_from_u64(seed);
            for _ in 0..draws {
                let _: f64 = r.random();
            }
            r
        })
    }

    /// Draws `batch` timesteps and their importance weights.
    pub fn sample(&mut self, batch: usize) -> TimestepDraw {
        let p = self.probabilities();
        let n = p.len();
        let mut cdf = Vec::with_capacity(n);
        let mut acc = 0.0;
        for pi in &p {
            acc += pi;
            cdf.push(acc);
        }
        let mut slots = Vec::with_capacity(batch);
        for _ in 0..batch {
            let u: f64 = self.rng().random::<f64>() * acc;
            self.draws += 1;
            slots.push(cdf.partition_point(|&c| c <= u).min(n - 1));
        }
        let weights = slots.iter().map(|&k| (1.0 / (n as f64 * p[k])) as f32).collect();
        TimestepDraw { t: slots.iter().map(|&k| self.timestep(k)).collect(), weights }
    }

    /// Records each sample's total loss at its timestep (a FIFO of [`HISTORY`] per timestep).
    pub fn update(&mut self, t: &[usize], losses: &[f64]) {
        for (&ti, &l) in t.iter().zip(losses) {
            let Some(k) = self.slot(ti) else { continue };
            let h = &mut self.history[k];
            if h.len() == HISTORY {
                h.pop_front();
            }
            h.push_back(l);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_until_warm_then_weighted() {
        let mut s = LossAwareSampler::new(4, 1);
        let d = s.sample(8);
        assert!(d.weights.iter().all(|&w| (w - 1.0).abs() < 1e-6));
        for _ in 0..HISTORY {
            s.update(&[0, 1, 2, 3], &[1.0, 1.0, 1.0, 3.0]);
        }
        assert!(s.warmed_up());
        let p = s.probabilities();
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((p[3] - (0.999 * 0.5 + 0.001 / 4.0)).abs() < 1e-12);
        let d = s.sample(4);
        for (&t, &w) in d.t.iter().zip(&d.weights) {
            assert!((w as f64 - 1.0 / (4.0 * p[t])).abs() < 1e-5);
        }
    }

    #[test]
    fn a_support_draws_only_its_timesteps_and_learns_their_losses() {
        let grid = vec![999, 666, 333, 0];
        let mut s = LossAwareSampler::on_support(grid.clone(), 3);
        let d = s.sample(64);
        assert!(d.t.iter().all(|t| grid.contains(t)));
        assert!(d.t.iter().any(|&t| t == 999) && d.t.iter().any(|&t| t == 0));
        assert!(d.weights.iter().all(|&w| (w - 1.0).abs() < 1e-6));
        for _ in 0..HISTORY {
            s.update(&[999, 666, 333, 0, 500], &[3.0, 1.0, 1.0, 1.0, 9.0]);
        }
        assert!(s.warmed_up());
        let p = s.probabilities();
        assert!((p[0] - (0.999 * 0.5 + 0.001 / 4.0)).abs() < 1e-12);
        let d = s.sample(2000);
        let top = d.t.iter().filter(|&&t| t == 999).count();
        assert!((800..1200).contains(&top), "{top}");
    }

    #[test]
    fn deterministic_and_resumable() {
        let mut a = LossAwareSampler::new(1000, 7);
        let first = a.sample(5);
        let saved = serde_json::to_string(&a).unwrap();
        let next = a.sample(5);
        let mut b: LossAwareSampler = serde_json::from_str(&saved).unwrap();
        assert_eq!(b.sample(5), next);
        let mut c = LossAwareSampler::new(1000, 7);
        assert_eq!(c.sample(5), first);
    }
}
