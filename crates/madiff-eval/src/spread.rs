//! Scores over several seeds: each metric's mean and sample standard deviation, and a ranking
//! that calls two methods tied when their means differ by less than their spread.

use crate::report::MetricSet;
use serde::{Deserialize, Serialize};

/// Mean and sample standard deviation (n − 1 in the denominator; 0 for a single value) of one
/// metric over the runs that gave a finite value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean over the runs.
    pub mean: f64,
    /// Sample standard deviation over the runs.
    pub std: f64,
    /// Runs with a finite value.
    pub n: usize,
}

impl Spread {
    /// The spread of the finite values in `values`; `None` when there is none.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Some(Spread { mean, std, n })
    }

    /// Whether `self` and `other` differ by less than the larger of their standard deviations
    /// (the runs do not tell them apart), or not at all.
    pub fn ties_with(&self, other: &Spread) -> bool {
        let d = (self.mean - other.mean).abs();
        d < self.std.max(other.std) || d == 0.0
    }

    /// `mean ± std` with `digits` decimals.
    pub fn display(&self, digits: usize) -> String {
        format!("{:.digits$} ± {:.digits$}", self.mean, self.std)
    }
}

/// [`Spread`] of every metric of a [`MetricSet`] over several runs. Serialised with the
/// benchmark tables' names, like [`MetricSet`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricSpread {
    /// Average displacement error.
    #[serde(rename = "ADE")]
    pub ade: Option<Spread>,
    /// Final displacement error.
    #[serde(rename = "FDE")]
    pub fde: Option<Spread>,
    /// Weighted displacement error.
    #[serde(rename = "WDE")]
    pub wde: Option<Spread>,
    /// Hotspot similarity.
    #[serde(rename = "SIM")]
    pub sim: Option<Spread>,
    /// Hotspot AUC-Judd.
    #[serde(rename = "AUC_J")]
    pub auc_j: Option<Spread>,
    /// Hotspot normalised scanpath saliency.
    #[serde(rename = "NSS")]
    pub nss: Option<Spread>,
}

impl MetricSpread {
    /// Each metric's spread over `runs` (a run without a metric does not count for it).
    pub fn of(runs: &[MetricSet]) -> MetricSpread {
        let pick =
            |f: fn(&MetricSet) -> Option<f64>| Spread::of(&runs.iter().filter_map(f).collect::<Vec<f64>>());
        MetricSpread {
            ade: pick(|m| m.ade),
            fde: pick(|m| m.fde),
            wde: pick(|m| m.wde),
            sim: pick(|m| m.sim),
            auc_j: pick(|m| m.auc_j),
            nss: pick(|m| m.nss),
        }
    }

    /// The means as a [`MetricSet`].
    pub fn means(&self) -> MetricSet {
        let m = |s: Option<Spread>| s.map(|s| s.mean);
        MetricSet {
            ade: m(self.ade),
            fde: m(self.fde),
            wde: m(self.wde),
            sim: m(self.sim),
            auc_j: m(self.auc_j),
            nss: m(self.nss),
        }
    }
}

/// Ranks of `items` (any order) by their spread's mean, best first, `lower_is_better` or not.
/// Returns, in the sorted order, each item's index in `items` and its rank: an item that ties
/// ([`Spread::ties_with`]) with the one ranked just above it shares that rank, so a chain of
/// ties is one group. Items without a spread come last, unranked (`None`).
pub fn rank_with_ties(items: &[Option<Spread>], lower_is_better: bool) -> Vec<(usize, Option<usize>)> {
    let mut order: Vec<usize> = (0..items.len()).collect();
    let key = |i: &usize| items[*i].map(|s| if lower_is_better { s.mean } else { -s.mean });
    order.sort_by(|a, b| match (key(a), key(b)) {
        (Some(x), Some(y)) => x.total_cmp(&y),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => a.cmp(b),
    });
    let mut out = Vec::with_capacity(order.len());
    let mut prev: Option<(Spread, usize)> = None;
    for (pos, &i) in order.iter().enumerate() {
        let rank = items[i].map(|s| match prev {
            Some((p, r)) if s.ties_with(&p) => r,
            _ => pos + 1,
        });
        if let (Some(s), Some(r)) = (items[i], rank) {
            prev = Some((s, r));
        }
        out.push((i, rank));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std() {
        let s = Spread::of(&[1.0, 2.0, 3.0, f64::NAN]).unwrap();
        assert_eq!((s.mean, s.n), (2.0, 3));
        assert!((s.std - 1.0).abs() < 1e-12);
        assert_eq!(Spread::of(&[4.0]).unwrap().std, 0.0);
        assert!(Spread::of(&[f64::INFINITY]).is_none());
        assert_eq!(Spread::of(&[0.05, 0.07]).unwrap().display(3), "0.060 ± 0.014");
    }

    #[test]
    fn metric_spread_skips_runs_without_a_metric() {
        let a = MetricSet { ade: Some(0.1), sim: Some(0.5), ..Default::default() };
        let b = MetricSet { ade: Some(0.3), ..Default::default() };
        let s = MetricSpread::of(&[a, b]);
        assert_eq!(s.ade.unwrap().n, 2);
        assert_eq!(s.sim.unwrap().n, 1);
        assert!(s.fde.is_none());
        assert!((s.means().ade.unwrap() - 0.2).abs() < 1e-12);
    }

    fn sp(mean: f64, std: f64) -> Option<Spread> {
        Some(Spread { mean, std, n: 3 })
    }

    #[test]
    fn ties_chain_and_a_clear_gap_starts_a_new_rank() {
        // 0.10 ± 0.01, 0.105 ± 0.002 (tie), 0.114 ± 0.01 (ties 0.105: within 0.01), 0.2 (clear).
        let items = [sp(0.2, 0.0), sp(0.105, 0.002), None, sp(0.10, 0.01), sp(0.114, 0.01)];
        let r = rank_with_ties(&items, true);
        assert_eq!(r, vec![(3, Some(1)), (1, Some(1)), (4, Some(1)), (0, Some(4)), (2, None)]);
        // Higher is better: the order flips.
        let r = rank_with_ties(&[sp(0.5, 0.01), sp(0.6, 0.01)], false);
        assert_eq!(r, vec![(1, Some(1)), (0, Some(2))]);
    }

    #[test]
    fn without_spread_only_equal_means_tie() {
        // One seed: no spread, so only the same value is a tie.
        let r = rank_with_ties(&[sp(0.1, 0.0), sp(0.1, 0.0), sp(0.1001, 0.0)], true);
        assert_eq!(r, vec![(0, Some(1)), (1, Some(1)), (2, Some(3))]);
    }
}
