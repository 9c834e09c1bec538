//! Robust homography fitting: RANSAC over minimal 4-point samples with an adaptive iteration
//! count (Fischler & Bolles 1981; H&Z Alg. 4.6), degenerate samples rejected, then
//! Levenberg-Marquardt refinement of the reprojection error, first on the RANSAC inliers and
//! then on tighter inlier sets re-selected under the refined model.
//!
//! The 4 px RANSAC threshold of the reference pipelines admits matches that are several
//! pixels off; least squares over them biases the model (OpenCV's estimate is 4.7 px off in
//! mean corner error on graf1/graf3). The tightening schedule fixes that.

use crate::homography::{
    self, apply, has_collinear_triple, normalizing_transform, orientation_consistent, Mat3,
};
use serde::{Deserialize, Serialize};

/// RANSAC and refinement settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RansacParams {
    /// Inlier threshold of the sampling stage, pixels of forward reprojection error (4).
    pub threshold: f64,
    /// Probability of drawing at least one all-inlier sample (0.995, OpenCV's default).
    pub confidence: f64,
    /// Upper bound of sampling iterations (2000, OpenCV's default).
    pub max_iters: usize,
    /// Seed of the sample generator (results are a function of the inputs and this seed).
    pub seed: u64,
    /// Inlier thresholds of the successive refinement rounds, pixels; each round re-selects
    /// the inliers under the current model and refits it by Levenberg-Marquardt. An empty list
    /// refines once on the RANSAC inliers (what OpenCV does).
    pub refine_thresholds: Vec<f64>,
    /// Scale of the final Cauchy IRLS refinement over the sampling-threshold inliers
    /// (scale-normalised pixels; 0 = off).
    pub robust_scale: f64,
    /// A refinement round is skipped if it would keep fewer matches than this.
    pub min_refine_inliers: usize,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            confidence: 0.995,
            max_iters: 2000,
            seed: 0x5eed,
            refine_thresholds: vec![2.0, 1.0],
            min_refine_inliers: 8,
            robust_scale: 0.5,
        }
    }
}

/// Result of a successful fit.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// The homography, `dst ~ H src`, `H[2][2] = 1`.
    pub h: Mat3,
    /// Inlier flags at the sampling threshold under the final model.
    pub inliers: Vec<bool>,
    /// Number of inliers at the sampling threshold under the final model.
    pub n_inliers: usize,
    /// Sampling iterations run.
    pub iterations: usize,
}

/// Why a fit failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FitFailure {
    /// Fewer than 4 correspondences.
    TooFewPoints,
    /// No non-degenerate sample produced a model with at least 4 inliers.
    NoModel,
}

/// SplitMix64: a small, portable, seedable generator (results do not depend on a crate version).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 11) as u128 * n as u128 >> 53) as usize
    }
}

/// Squared forward reprojection error `|H s - d|^2` (infinite if `s` maps to infinity).
#[inline]
fn err2(h: &Mat3, s: [f64; 2], d: [f64; 2]) -> f64 {
    match apply(h, s) {
        Some(p) => (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2),
        None => f64::INFINITY,
    }
}

/// Solves the dense system `a x = b` (n <= 8) by Gaussian elimination with partial pivoting.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| {
            a[i][col].abs().partial_cmp(&a[j][col].abs()).unwrap_or(std::cmp::Ordering::Equal)
        })?;
        if a[piv][col].abs() < 1e-14 || !a[piv][col].is_finite() {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..N {
            let f = a[r][col] / a[col][col];
            if f != 0.0 {
                for c in col..N {
                    a[r][c] -= f * a[col][c];
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = [0.0; N];
    for r in (0..N).rev() {
        let s: f64 = (r + 1..N).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Exact homography through 4 correspondences (8x8 system with `h33 = 1`, in normalised
/// coordinates for conditioning).
fn minimal_solve(s: &[[f64; 2]; 4], d: &[[f64; 2]; 4]) -> Option<Mat3> {
    let (ts, td) = (normalizing_transform(s), normalizing_transform(d));
    let mut a = [[0.0; 8]; 8];
    let mut b = [0.0; 8];
    for i in 0..4 {
        let (x, y) = (ts[0][0] * s[i][0] + ts[0][2], ts[1][1] * s[i][1] + ts[1][2]);
        let (u, v) = (td[0][0] * d[i][0] + td[0][2], td[1][1] * d[i][1] + td[1][2]);
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y];
        b[2 * i] = u;
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y];
        b[2 * i + 1] = v;
    }
    let h = solve(a, b)?;
    let hn = [[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]];
    let full = homography::mul(&homography::invert(&td)?, &homography::mul(&hn, &ts));
    homography::invert(&full)?;
    Some(homography::normalize(&full))
}

/// Iterations needed so that an all-inlier sample is drawn with probability `conf` given the
/// inlier ratio `w` (H&Z eq. 4.18: N = log(1 - p) / log(1 - w^4)).
fn needed_iterations(conf: f64, w: f64, max_iters: usize) -> usize {
    let denom = (1.0 - w.powi(4)).max(f64::MIN_POSITIVE).ln();
    if denom >= 0.0 || !denom.is_finite() {
        return max_iters;
    }
    if denom < -1e300 {
        return 1;
    }
    let n = ((1.0 - conf).max(f64::MIN_POSITIVE).ln() / denom).ceil();
    if n.is_finite() && n >= 0.0 {
        (n as usize).clamp(1, max_iters)
    } else {
        max_iters
    }
}

/// Levenberg-Marquardt on the 8 free entries (`h33 = 1`) minimising the sum of squared forward
/// reprojection errors of the selected correspondences (in normalised coordinates, which scales
/// all residuals by the same factor and so has the same minimiser as pixels).
pub fn refine_lm(
    h0: &Mat3,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    weights: &[f64],
    iters: usize,
) -> Option<Mat3> {
    if src.len() < 4 || weights.len() != src.len() {
        return None;
    }
    let (ts, td) = (normalizing_transform(src), normalizing_transform(dst));
    let tsi = homography::invert(&ts)?;
    let tdi = homography::invert(&td)?;
    let hn = homography::normalize(&homography::mul(&td, &homography::mul(h0, &tsi)));
    let map = |m: &Mat3, p: [f64; 2]| [m[0][0] * p[0] + m[0][2], m[1][1] * p[1] + m[1][2]];
    let s: Vec<[f64; 2]> = src.iter().map(|&p| map(&ts, p)).collect();
    let d: Vec<[f64; 2]> = dst.iter().map(|&p| map(&td, p)).collect();
    let to_vec = |m: &Mat3| [m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1]];
    let to_mat = |v: &[f64; 8]| [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], 1.0]];
    let cost = |v: &[f64; 8]| -> f64 {
        let m = to_mat(v);
        s.iter().zip(&d).zip(weights).map(|((&a, &b), &w)| w * err2(&m, a, b)).sum()
    };
    let mut v = to_vec(&hn);
    let mut c = cost(&v);
    if !c.is_finite() {
        return None;
    }
    let mut lambda = 1e-3;
    for _ in 0..iters {
        let mut jtj = [[0.0; 8]; 8];
        let mut jtr = [0.0; 8];
        for ((&a, &b), &wt) in s.iter().zip(&d).zip(weights) {
            let (x, y) = (a[0], a[1]);
            let w = v[6] * x + v[7] * y + 1.0;
            if w.abs() < 1e-12 {
                continue;
            }
            let u = (v[0] * x + v[1] * y + v[2]) / w;
            let vv = (v[3] * x + v[4] * y + v[5]) / w;
            let ju = [x / w, y / w, 1.0 / w, 0.0, 0.0, 0.0, -u * x / w, -u * y / w];
            let jv = [0.0, 0.0, 0.0, x / w, y / w, 1.0 / w, -vv * x / w, -vv * y / w];
            let (ru, rv) = (u - b[0], vv - b[1]);
            for i in 0..8 {
                jtr[i] += wt * (ju[i] * ru + jv[i] * rv);
                for j in i..8 {
                    jtj[i][j] += wt * (ju[i] * ju[j] + jv[i] * jv[j]);
                }
            }
        }
        for i in 0..8 {
            for j in 0..i {
                jtj[i][j] = jtj[j][i];
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for (i, row) in a.iter_mut().enumerate() {
                row[i] += lambda * jtj[i][i].max(1e-12);
            }
            let neg: [f64; 8] = std::array::from_fn(|i| -jtr[i]);
            let Some(step) = solve(a, neg) else {
                lambda *= 10.0;
                continue;
            };
            let cand: [f64; 8] = std::array::from_fn(|i| v[i] + step[i]);
            let cc = cost(&cand);
            if cc.is_finite() && cc < c {
                let rel = (c - cc) / c.max(1e-300);
                v = cand;
                c = cc;
                lambda = (lambda * 0.1).max(1e-12);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let h = homography::mul(&tdi, &homography::mul(&to_mat(&v), &ts));
    homography::invert(&h)?;
    Some(homography::normalize(&h))
}

/// One sampling stage over the correspondences `idx`: the 4-point model with the best MSAC
/// score (sum of squared errors truncated at `thr^2`, Torr & Zisserman 2000), the iteration
/// count adapted to the best inlier ratio so far. Returns the model and iterations run.
fn sample_stage(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    w: &[f64],
    idx: &[usize],
    thr: f64,
    p: &RansacParams,
    rng: &mut SplitMix64,
) -> Option<(Mat3, usize)> {
    let n = idx.len();
    if n < 4 {
        return None;
    }
    let thr2 = thr * thr;
    let mut best: Option<(Mat3, f64, usize)> = None;
    let mut needed = p.max_iters.max(1);
    let mut iterations = 0;
    // Degenerate draws do not count as iterations but are bounded too.
    let mut draws = 0;
    while iterations < needed && draws < 20 * p.max_iters.max(1) {
        draws += 1;
        let mut pick = [0usize; 4];
        for k in 0..4 {
            loop {
                let c = rng.below(n);
                if !pick[..k].contains(&c) {
                    pick[k] = c;
                    break;
                }
            }
        }
        let s4 = pick.map(|i| src[idx[i]]);
        let d4 = pick.map(|i| dst[idx[i]]);
        if has_collinear_triple(&s4) || has_collinear_triple(&d4) || !orientation_consistent(&s4, &d4) {
            continue;
        }
        iterations += 1;
        let Some(h) = minimal_solve(&s4, &d4) else { continue };
        let (cost, count) = msac(&h, src, dst, w, idx, thr2);
        if count >= 4 && best.as_ref().is_none_or(|b| cost < b.1) {
            // Local optimisation (LO-RANSAC, Chum et al. 2003): refit on the model's inliers
            // and keep the refit while it scores better.
            let (mut h, mut cost, mut count) = (h, cost, count);
            for _ in 0..4 {
                let sel = inliers_of(&h, src, dst, w, idx, thr2.sqrt());
                if sel.len() < 5 {
                    break;
                }
                let cand = refit(&h, src, dst, w, &sel);
                let (c2, n2) = msac(&cand, src, dst, w, idx, thr2);
                if c2 >= cost {
                    break;
                }
                (h, cost, count) = (cand, c2, n2);
            }
            best = Some((h, cost, count));
            needed = needed_iterations(p.confidence, count as f64 / n as f64, p.max_iters);
        }
    }
    best.map(|(h, _, _)| (h, iterations))
}

/// Iteratively reweighted least squares for the Cauchy loss `c^2 log(1 + e^2 / c^2)` of the
/// scale-normalised errors over `sel`: each round refits by LM with weights
/// `w_i / (1 + w_i e_i^2 / c^2)`. Smooth, so it does not jump between competing inlier sets.
fn irls_cauchy(
    h0: &Mat3,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    w: &[f64],
    sel: &[usize],
    c: f64,
    rounds: usize,
) -> Mat3 {
    let mut h = *h0;
    let s: Vec<[f64; 2]> = sel.iter().map(|&i| src[i]).collect();
    let d: Vec<[f64; 2]> = sel.iter().map(|&i| dst[i]).collect();
    let c2 = c * c;
    for _ in 0..rounds {
        let ws: Vec<f64> = sel.iter().map(|&i| w[i] / (1.0 + w[i] * err2(&h, src[i], dst[i]) / c2)).collect();
        match refine_lm(&h, &s, &d, &ws, 10) {
            Some(r) => {
                let change = crate::homography::mean_corner_error(&r, &h, 1000.0, 1000.0);
                h = r;
                if change < 1e-4 {
                    break;
                }
            }
            None => break,
        }
    }
    h
}

/// MSAC cost (squared errors truncated at `thr2`) and inlier count of `h` over `idx`.
fn msac(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], w: &[f64], idx: &[usize], thr2: f64) -> (f64, usize) {
    let (mut cost, mut count) = (0.0, 0usize);
    for &i in idx {
        let e = w[i] * err2(h, src[i], dst[i]);
        if e < thr2 {
            cost += e;
            count += 1;
        } else {
            cost += thr2;
        }
    }
    (cost, count)
}

/// Indices of the correspondences with forward error below `thr` under `h`.
fn inliers_of(
    h: &Mat3,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    w: &[f64],
    idx: &[usize],
    thr: f64,
) -> Vec<usize> {
    let t2 = thr * thr;
    idx.iter().copied().filter(|&i| w[i] * err2(h, src[i], dst[i]) < t2).collect()
}

/// LM refit on the correspondences `sel`; keeps `h` if the refit fails.
fn refit(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], w: &[f64], sel: &[usize]) -> Mat3 {
    let s: Vec<[f64; 2]> = sel.iter().map(|&i| src[i]).collect();
    let d: Vec<[f64; 2]> = sel.iter().map(|&i| dst[i]).collect();
    let ws: Vec<f64> = sel.iter().map(|&i| w[i]).collect();
    refine_lm(h, &s, &d, &ws, 10).unwrap_or(*h)
}

/// Robustly fits `dst ~ H src` (unweighted). See [`find_homography_weighted`].
pub fn find_homography(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    p: &RansacParams,
) -> Result<RansacFit, FitFailure> {
    find_homography_weighted(src, dst, None, p)
}

/// Robustly fits `dst ~ H src`:
/// 1. RANSAC (MSAC score, LO refits) at `threshold` pixels over all correspondences;
/// 2. for each `refine_thresholds` entry t: a second sampling stage restricted to the stage-1
///    inliers (so a biased stage-1 model is replaced, not just polished), scored on
///    scale-normalised errors `e_i / sigma_i` truncated at t, then LM on the correspondences
///    within t of that model, minimising `sum (e_i / sigma_i)^2`.
///
/// `sigma` gives each correspondence's localisation uncertainty (relative; normalised here to a
/// median of 1, so thresholds stay roughly in pixels); SIFT positions get less precise with
/// keypoint scale. `None` weighs all equally. A round that would keep fewer than
/// `min_refine_inliers` correspondences ends the refinement.
pub fn find_homography_weighted(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    sigma: Option<&[f64]>,
    p: &RansacParams,
) -> Result<RansacFit, FitFailure> {
    let n = src.len().min(dst.len());
    if n < 4 {
        return Err(FitFailure::TooFewPoints);
    }
    let ones = vec![1.0; n];
    let weights: Vec<f64> = match sigma {
        Some(sg) if sg.len() >= n && sg[..n].iter().all(|v| v.is_finite() && *v > 0.0) => {
            let mut sorted = sg[..n].to_vec();
            sorted.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
            let med = sorted[n / 2];
            sg[..n].iter().map(|v| (med / v).powi(2)).collect()
        }
        _ => ones.clone(),
    };
    let mut rng = SplitMix64(p.seed ^ (n as u64).wrapping_mul(0x2545_f491_4f6c_dd1d));
    let all: Vec<usize> = (0..n).collect();
    let (mut h, iterations) =
        sample_stage(src, dst, &ones, &all, p.threshold, p, &mut rng).ok_or(FitFailure::NoModel)?;
    let pool = inliers_of(&h, src, dst, &ones, &all, p.threshold);
    let min_keep = p.min_refine_inliers.max(4);
    for &t in &p.refine_thresholds {
        if pool.len() < min_keep {
            break;
        }
        let Some((cand, _)) = sample_stage(src, dst, &weights, &pool, t, p, &mut rng) else { break };
        let sel = inliers_of(&cand, src, dst, &weights, &pool, t);
        if sel.len() < min_keep {
            break;
        }
        h = refit(&cand, src, dst, &weights, &sel);
    }
    if p.robust_scale > 0.0 && pool.len() >= min_keep {
        h = irls_cauchy(&h, src, dst, &weights, &pool, p.robust_scale, 10);
    }
    let thr2 = p.threshold * p.threshold;
    let inliers: Vec<bool> = (0..n).map(|i| err2(&h, src[i], dst[i]) < thr2).collect();
    let n_inliers = inliers.iter().filter(|&&b| b).count();
    Ok(RansacFit { h, inliers, n_inliers, iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::homography::mean_corner_error;

    const H: Mat3 = [[0.95, -0.12, 20.0], [0.08, 1.05, -9.0], [1e-4, -5e-5, 1.0]];

    fn points(n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut r = SplitMix64(seed);
        (0..n).map(|_| [r.below(6400) as f64 / 10.0, r.below(4800) as f64 / 10.0]).collect()
    }

    #[test]
    fn recovers_h_with_outliers_and_noise() {
        let src = points(300, 1);
        let mut r = SplitMix64(7);
        let mut dst: Vec<[f64; 2]> = src.iter().map(|&p| apply(&H, p).unwrap()).collect();
        for (i, d) in dst.iter_mut().enumerate() {
            if i % 3 == 0 {
                *d = [r.below(640) as f64, r.below(480) as f64]; // 1/3 outliers
            } else {
                d[0] += (r.below(1000) as f64 / 1000.0 - 0.5) * 0.6;
                d[1] += (r.below(1000) as f64 / 1000.0 - 0.5) * 0.6;
            }
        }
        let fit = find_homography(&src, &dst, &RansacParams::default()).unwrap();
        assert!(mean_corner_error(&fit.h, &H, 640.0, 480.0) < 0.3, "{:?}", fit.h);
        assert!(fit.n_inliers >= 190 && fit.n_inliers <= 210, "{}", fit.n_inliers);
        assert!(fit.iterations < 200, "{}", fit.iterations);
        // Deterministic for a seed.
        assert_eq!(fit, find_homography(&src, &dst, &RansacParams::default()).unwrap());
    }

    #[test]
    fn failures() {
        let p = RansacParams::default();
        assert_eq!(find_homography(&[[0.0, 0.0]; 3], &[[0.0, 0.0]; 3], &p), Err(FitFailure::TooFewPoints));
        // All points on one line: every sample is degenerate.
        let line: Vec<[f64; 2]> = (0..20).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert_eq!(find_homography(&line, &line, &p), Err(FitFailure::NoModel));
        // Identical points.
        let same = vec![[5.0, 5.0]; 10];
        assert_eq!(find_homography(&same, &same, &p), Err(FitFailure::NoModel));
    }

    #[test]
    fn iteration_count_formula() {
        assert_eq!(needed_iterations(0.995, 1.0, 2000), 1);
        assert_eq!(needed_iterations(0.995, 0.0, 2000), 2000);
        // w = 0.5: log(0.005) / log(1 - 1/16) = 82.1 -> 83.
        assert_eq!(needed_iterations(0.995, 0.5, 2000), 83);
    }
}
