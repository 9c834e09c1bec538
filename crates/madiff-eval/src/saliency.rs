//! Saliency scores of a predicted hotspot map against a ground-truth map: SIM, AUC-Judd, NSS
//! (OCT's `affordance_eval.py::compute_score`), computed on `f32` maps as the peers'
//! numpy code does.

use crate::heatmap::{Heatmap, GRID};
use rand::{Rng, SeedableRng};

/// The three hotspot scores of one clip; NaN where the peers return None/NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HotspotScores {
    /// Histogram intersection of the sum-normalised maps.
    pub sim: f64,
    /// AUC-Judd.
    pub auc_j: f64,
    /// Normalised scanpath saliency.
    pub nss: f64,
}

fn flat(map: &Heatmap) -> Vec<f32> {
    map.iter().flatten().copied().collect()
}

/// SIM = Σ min(p/Σp, g/Σg), each sum + 1e-12. `sim` does not substitute a
/// uniform map for an all-zero ground truth; [`hotspot_scores`] does, as `compute_score`.
pub fn sim(pred: &[f32], gt: &[f32]) -> f64 {
    let sp: f64 = pred.iter().map(|&v| v as f64).sum::<f64>() + 1e-12;
    let sg: f64 = gt.iter().map(|&v| v as f64).sum::<f64>() + 1e-12;
    pred.iter().zip(gt).map(|(&p, &g)| (p as f64 / sp).min(g as f64 / sg)).sum()
}

/// AUC-Judd of a saliency map against a binary fixation map (`fixations[i]` true where the
/// ground truth is a fixation). NaN without fixations or when every pixel is a fixation.
///
/// Saliency is min-max normalised (+1e-12); the thresholds are the saliency values at the
/// fixations sorted descending; the k-th point is TPR = k/n_fix,
/// FPR = (#{S ≥ τ_k} − k)/(N − n_fix); (0,0) and (1,1) close the curve; trapezoidal area.
pub fn auc_judd(saliency: &[f32], fixations: &[bool]) -> f64 {
    let n_fix = fixations.iter().filter(|&&f| f).count();
    let n = saliency.len();
    if n_fix == 0 || n_fix == n {
        return f64::NAN;
    }
    let min = saliency.iter().copied().fold(f32::INFINITY, f32::min);
    let max = saliency.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // numpy: float32 array / (float64 scalar) → the scalar is cast to float32 first.
    let denom = ((max - min) as f64 + 1e-12) as f32;
    let s: Vec<f32> = saliency.iter().map(|&v| (v - min) / denom).collect();
    let mut thresholds: Vec<f32> = s.iter().zip(fixations).filter(|(_, &f)| f).map(|(&v, _)| v).collect();
    thresholds.sort_by(|a, b| b.total_cmp(a));
    let mut sorted = s.clone();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let mut tp = Vec::with_capacity(n_fix + 2);
    let mut fp = Vec::with_capacity(n_fix + 2);
    tp.push(0.0);
    fp.push(0.0);
    for (k, &tau) in thresholds.iter().enumerate() {
        // #{S ≥ τ}: the length of the prefix of the descending order that is ≥ τ.
        let above = sorted.partition_point(|&v| v >= tau);
        tp.push((k + 1) as f64 / n_fix as f64);
        fp.push((above as f64 - (k + 1) as f64) / (n - n_fix) as f64);
    }
    tp.push(1.0);
    fp.push(1.0);
    (1..tp.len()).map(|i| (fp[i] - fp[i - 1]) * (tp[i] + tp[i - 1]) / 2.0).sum()
}

/// NSS = mean over fixation pixels of (S − mean(S))/std(S), population std. NaN without
/// fixations or for a constant map.
pub fn nss(saliency: &[f32], fixations: &[bool]) -> f64 {
    let n = saliency.len() as f64;
    let mean = saliency.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = saliency.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt();
    let picked: Vec<f64> =
        saliency.iter().zip(fixations).filter(|(_, &f)| f).map(|(&v, _)| (v as f64 - mean) / std).collect();
    if picked.is_empty() {
        return f64::NAN;
    }
    picked.iter().sum::<f64>() / picked.len() as f64
}

/// Where the AUC-Judd tie-breaking jitter comes from.
#[derive(Debug)]
pub enum Jitter<'a> {
    /// No jitter (golden parity).
    Off,
    /// Add U(0, 1e-7) to every saliency pixel before AUC-Judd and NSS (in place, as the
    /// peers do, so NSS sees it too), drawn from this generator.
    From(&'a mut rand::rngs::StdRng),
}

/// A seeded generator for [`Jitter::From`].
pub fn jitter_rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

/// SIM, AUC-Judd and NSS of one clip as `compute_score` computes them: the prediction is divided
/// by (max + 1e-12); SIM uses a uniform map when the ground truth sums to 0; the fixations are
/// the pixels where g/max(g) + 1e-12 > 0.5.
pub fn hotspot_scores(pred: &Heatmap, gt: &Heatmap, jitter: Jitter<'_>) -> HotspotScores {
    let pmax = pred.iter().flatten().copied().fold(f32::NEG_INFINITY, f32::max);
    let pdiv = (pmax as f64 + 1e-12) as f32;
    let mut p: Vec<f32> = flat(pred).into_iter().map(|v| v / pdiv).collect();
    let g = flat(gt);
    let gsum: f64 = g.iter().map(|&v| v as f64).sum();
    let sim_score = if gsum == 0.0 {
        let uniform = vec![1.0 / (GRID * GRID) as f32; GRID * GRID];
        sim(&p, &uniform)
    } else {
        sim(&p, &g)
    };
    let gmax = g.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let fixations: Vec<bool> = if gmax > 0.0 {
        // numpy: float32 / float32 + 1e-12 stays float32, so 0.5 + 1e-12 rounds back to 0.5.
        g.iter().map(|&v| v / gmax + 1e-12f32 > 0.5).collect()
    } else {
        g.iter().map(|&v| v > 0.5).collect()
    };
    if let Jitter::From(rng) = jitter {
        if fixations.iter().any(|&f| f) {
            for v in p.iter_mut() {
                *v += (rng.random::<f64>() * 1e-7) as f32;
            }
        }
    }
    HotspotScores { sim: sim_score, auc_j: auc_judd(&p, &fixations), nss: nss(&p, &fixations) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heatmap::{compute_heatmap, PRED_SIGMA};

    #[test]
    fn identical_maps_have_sim_one() {
        let h = compute_heatmap(&[[0.3, 0.4], [0.7, 0.2]], PRED_SIGMA);
        let s = hotspot_scores(&h, &h, Jitter::Off);
        assert!((s.sim - 1.0).abs() < 1e-6);
        assert!(s.auc_j > 0.9 && s.auc_j <= 1.0);
        assert!(s.nss > 0.0);
    }

    #[test]
    fn auc_of_a_perfect_ranking_is_one() {
        let sal = [0.9f32, 0.8, 0.1, 0.0];
        let fix = [true, true, false, false];
        assert!((auc_judd(&sal, &fix) - 1.0).abs() < 1e-12);
        // Reversed ranking.
        let fix = [false, false, true, true];
        assert!(auc_judd(&sal, &fix) < 0.5);
    }

    #[test]
    fn no_fixation_gives_nan() {
        assert!(auc_judd(&[0.1, 0.2], &[false, false]).is_nan());
        assert!(nss(&[0.1, 0.2], &[false, false]).is_nan());
    }

    #[test]
    fn jitter_is_deterministic_for_a_seed() {
        let p = compute_heatmap(&[[0.5, 0.5]], PRED_SIGMA);
        let g = compute_heatmap(&[[0.52, 0.5]], 0.0);
        let a = hotspot_scores(&p, &g, Jitter::From(&mut jitter_rng(7)));
        let b = hotspot_scores(&p, &g, Jitter::From(&mut jitter_rng(7)));
        assert_eq!(a, b);
    }
}
