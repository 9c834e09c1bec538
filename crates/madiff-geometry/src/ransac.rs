//! Robust homography fitting: RANSAC over minimal 4-point samples with an adaptive iteration
//! count (Fischler & Bolles 1981; H&Z Alg. 4.6), degenerate samples rejected, then sampling
//! stages at tighter thresholds over all correspondences and a Cauchy IRLS, scoring and
//! minimising the transfer error whitened by the localisation noise of both images.
//!
//! The 4 px RANSAC threshold of the reference pipelines admits matches that are several
//! pixels off; least squares over them biases the model (OpenCV's estimate is 4.4 px off in
//! mean corner error on graf1/graf3). Worse, on a scene with a second surface (graf's lower
//! wall strip) the best-scoring 4 px model can be a compromise between both surfaces, and
//! its inliers then lack part of the dominant one: the tighter stages therefore sample from
//! all correspondences, with enough iterations to find samples precise enough for their
//! threshold, and the final pool is re-selected under the refined model.

use crate::homography::{
    self, apply, has_collinear_triple, normalizing_transform, orientation_consistent, Homography,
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
    /// Inlier thresholds of the successive refinement rounds (whitened pixels, see
    /// [`find_homography_two_sided`]); each round samples a model at that threshold from all
    /// correspondences, starting from the current one, re-selects its inliers and refits it
    /// by Levenberg-Marquardt. An empty list keeps the RANSAC model.
    pub refine_thresholds: Vec<f64>,
    /// Scale of the final Cauchy IRLS over the inliers of the refined model at `threshold`, in
    /// units of their noise scale (estimated from the median whitened error); 2.385 gives 95 %
    /// efficiency under Gaussian noise; 0 = off.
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
            robust_scale: 2.385,
        }
    }
}

/// Result of a successful fit.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// The homography, `dst ~ H src`, `H[2][2] = 1`.
    pub h: Homography,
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
fn err2(h: &Homography, s: [f64; 2], d: [f64; 2]) -> f64 {
    match apply(h, s) {
        Some(p) => (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2),
        None => f64::INFINITY,
    }
}

/// Information matrix (inverse covariance) of one transfer residual `H s - d`, stored as
/// `[a, b, c]` for the symmetric `[[a, b], [b, c]]`; the squared error of a residual `r` is
/// `r^T W r`. `[w, 0, w]` is the scalar weight `w` of a forward error with exact sources.
pub type Info = [f64; 3];

/// Squared whitened transfer error `r^T W r` with `r = H s - d` (infinite if `s` maps to infinity).
#[inline]
fn err2w(h: &Homography, s: [f64; 2], d: [f64; 2], w: &Info) -> f64 {
    match apply(h, s) {
        Some(p) => {
            let (x, y) = (p[0] - d[0], p[1] - d[1]);
            w[0] * x * x + 2.0 * w[1] * x * y + w[2] * y * y
        }
        None => f64::INFINITY,
    }
}

/// Jacobian `d(H s)/ds` of the point mapping at `s` (`None` where `s` maps to infinity).
pub fn transfer_jacobian(h: &Homography, s: [f64; 2]) -> Option<[[f64; 2]; 2]> {
    let w = h[2][0] * s[0] + h[2][1] * s[1] + h[2][2];
    if w.abs() < madiff_linalg::homography::MIN_W || !w.is_finite() {
        return None;
    }
    let u = (h[0][0] * s[0] + h[0][1] * s[1] + h[0][2]) / w;
    let v = (h[1][0] * s[0] + h[1][1] * s[1] + h[1][2]) / w;
    Some([
        [(h[0][0] - u * h[2][0]) / w, (h[0][1] - u * h[2][1]) / w],
        [(h[1][0] - v * h[2][0]) / w, (h[1][1] - v * h[2][1]) / w],
    ])
}

/// Information matrix of `H s - d` when `s` and `d` carry isotropic noise of variances `var_s`
/// and `var_d` (first order: covariance `var_d I + var_s J J^T`, `J` the Jacobian of `H` at `s`).
/// With `var_s = 0` this is the scalar weight `1 / var_d`.
pub fn transfer_info(h: &Homography, s: [f64; 2], var_s: f64, var_d: f64) -> Info {
    if var_s == 0.0 {
        let w = 1.0 / var_d;
        return [w, 0.0, w];
    }
    let Some(j) = transfer_jacobian(h, s) else { return [0.0; 3] };
    let a = var_d + var_s * (j[0][0] * j[0][0] + j[0][1] * j[0][1]);
    let b = var_s * (j[0][0] * j[1][0] + j[0][1] * j[1][1]);
    let c = var_d + var_s * (j[1][0] * j[1][0] + j[1][1] * j[1][1]);
    let det = a * c - b * b;
    if det <= 0.0 || !det.is_finite() {
        return [0.0; 3];
    }
    [c / det, -b / det, a / det]
}

/// Per-correspondence noise model of a fit: variances of the source and destination positions
/// (relative, already normalised), from which the information matrices are recomputed under
/// each new model.
struct Noise<'a> {
    var_s: &'a [f64],
    var_d: &'a [f64],
}

impl Noise<'_> {
    /// Information matrix of correspondence `i` (source point `s`) under `h`.
    fn info(&self, h: &Homography, s: [f64; 2], i: usize) -> Info {
        transfer_info(h, s, self.var_s[i], self.var_d[i])
    }

    /// Information matrices of all correspondences under `h`.
    fn infos(&self, h: &Homography, src: &[[f64; 2]]) -> Vec<Info> {
        src.iter().enumerate().map(|(i, &s)| self.info(h, s, i)).collect()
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
fn minimal_solve(s: &[[f64; 2]; 4], d: &[[f64; 2]; 4]) -> Option<Homography> {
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
    Some(homography::scale_to_unit_corner(&full))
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

/// Levenberg-Marquardt on the 8 free entries (`h33 = 1`) minimising the sum of weighted squared
/// forward reprojection errors of the selected correspondences (in normalised coordinates, which
/// scales all residuals by the same factor and so has the same minimiser as pixels).
pub fn refine_lm(
    h0: &Homography,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    weights: &[f64],
    iters: usize,
) -> Option<Homography> {
    let infos: Vec<Info> = weights.iter().map(|&w| [w, 0.0, w]).collect();
    refine_lm_info(h0, src, dst, &infos, iters)
}

/// [`refine_lm`] with a 2x2 information matrix per correspondence: minimises
/// `sum r_i^T W_i r_i`, `r_i = H s_i - d_i` (the matrices are held fixed during the call).
pub fn refine_lm_info(
    h0: &Homography,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    weights: &[Info],
    iters: usize,
) -> Option<Homography> {
    if src.len() < 4 || weights.len() != src.len() || dst.len() != src.len() {
        return None;
    }
    let (ts, td) = (normalizing_transform(src), normalizing_transform(dst));
    let tsi = homography::invert(&ts)?;
    let tdi = homography::invert(&td)?;
    let hn = homography::scale_to_unit_corner(&homography::mul(&td, &homography::mul(h0, &tsi)));
    let map = |m: &Homography, p: [f64; 2]| [m[0][0] * p[0] + m[0][2], m[1][1] * p[1] + m[1][2]];
    let s: Vec<[f64; 2]> = src.iter().map(|&p| map(&ts, p)).collect();
    let d: Vec<[f64; 2]> = dst.iter().map(|&p| map(&td, p)).collect();
    let to_vec = |m: &Homography| [m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1]];
    let to_mat = |v: &[f64; 8]| [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], 1.0]];
    let cost = |v: &[f64; 8]| -> f64 {
        let m = to_mat(v);
        s.iter().zip(&d).zip(weights).map(|((&a, &b), w)| err2w(&m, a, b, w)).sum()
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
        for ((&a, &b), wt) in s.iter().zip(&d).zip(weights) {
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
            // W J and W r, W = [[wt0, wt1], [wt1, wt2]].
            let wu: [f64; 8] = std::array::from_fn(|i| wt[0] * ju[i] + wt[1] * jv[i]);
            let wv: [f64; 8] = std::array::from_fn(|i| wt[1] * ju[i] + wt[2] * jv[i]);
            for i in 0..8 {
                jtr[i] += wu[i] * ru + wv[i] * rv;
                for j in i..8 {
                    jtj[i][j] += wu[i] * ju[j] + wv[i] * jv[j];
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
    Some(homography::scale_to_unit_corner(&h))
}

/// One sampling stage over all correspondences: the 4-point model with the best MSAC
/// score (sum of squared errors truncated at `thr^2`, Torr & Zisserman 2000), the iteration
/// count adapted to the best model's support so far. `init`, if given, is the model to beat (so
/// a stage never returns a worse-scoring model than the one it starts from) and marks a
/// refinement stage, whose support is counted within `thr / 2`. Returns the model and
/// iterations run.
fn sample_stage(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    w: &[Info],
    thr: f64,
    init: Option<&Homography>,
    p: &RansacParams,
    rng: &mut SplitMix64,
) -> Option<(Homography, usize)> {
    let n = src.len().min(dst.len()).min(w.len());
    if n < 4 {
        return None;
    }
    let thr2 = thr * thr;
    let mut best: Option<(Homography, f64, usize)> = None;
    let mut needed = p.max_iters.max(1);
    // The iteration count for a confidence: from the inlier ratio when any all-inlier sample
    // will do; in a refinement stage, whose threshold is near the noise level, from the ratio
    // within thr / 2: a sample's points must be that precise for its model to land within thr.
    let precise = init.is_some();
    let support = |h: &Homography, count: usize| {
        if precise {
            inliers_of(h, src, dst, w, 0.5 * thr).len()
        } else {
            count
        }
    };
    if let Some(h) = init {
        let (cost, count) = msac(h, src, dst, w, thr2);
        if count >= 4 {
            needed = needed_iterations(p.confidence, support(h, count) as f64 / n as f64, p.max_iters);
            best = Some((*h, cost, count));
        }
    }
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
        let s4 = pick.map(|i| src[i]);
        let d4 = pick.map(|i| dst[i]);
        if has_collinear_triple(&s4) || has_collinear_triple(&d4) || !orientation_consistent(&s4, &d4) {
            continue;
        }
        iterations += 1;
        let Some(h) = minimal_solve(&s4, &d4) else { continue };
        // Scoring stops as soon as the model cannot beat the best one (same decisions).
        let Some((cost, count)) =
            msac_below(&h, src, dst, w, thr2, best.as_ref().map_or(f64::INFINITY, |b| b.1))
        else {
            continue;
        };
        if count >= 4 {
            // Local optimisation (LO-RANSAC, Chum et al. 2003): refit on the model's inliers
            // and keep the refit while it scores better.
            let (mut h, mut cost, mut count) = (h, cost, count);
            for _ in 0..4 {
                let sel = inliers_of(&h, src, dst, w, thr2.sqrt());
                if sel.len() < 5 {
                    break;
                }
                let cand = refit(&h, src, dst, w, &sel);
                let (c2, n2) = msac(&cand, src, dst, w, thr2);
                if c2 >= cost {
                    break;
                }
                (h, cost, count) = (cand, c2, n2);
            }
            needed = needed_iterations(p.confidence, support(&h, count) as f64 / n as f64, p.max_iters);
            best = Some((h, cost, count));
        }
    }
    best.map(|(h, _, _)| (h, iterations))
}

/// Iteratively reweighted least squares for the Cauchy loss `c^2 log(1 + e^2 / c^2)` of the
/// whitened errors over `sel`: each round recomputes the information matrices under the current
/// model and refits by LM with them scaled by `1 / (1 + e_i^2 / c^2)`. Smooth, so it does not
/// jump between competing inlier sets.
fn irls_cauchy(
    h0: &Homography,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    noise: &Noise,
    sel: &[usize],
    c: f64,
    rounds: usize,
) -> Homography {
    let mut h = *h0;
    let s: Vec<[f64; 2]> = sel.iter().map(|&i| src[i]).collect();
    let d: Vec<[f64; 2]> = sel.iter().map(|&i| dst[i]).collect();
    let c2 = c * c;
    for _ in 0..rounds {
        let ws: Vec<Info> = sel
            .iter()
            .map(|&i| {
                let w = noise.info(&h, src[i], i);
                let f = 1.0 / (1.0 + err2w(&h, src[i], dst[i], &w) / c2);
                w.map(|v| v * f)
            })
            .collect();
        match refine_lm_info(&h, &s, &d, &ws, 10) {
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

/// MSAC cost (squared errors truncated at `thr2`) and inlier count of `h`, or `None` as soon
/// as the partial cost reaches `bound` (the model cannot score below it; checked every 16
/// correspondences).
fn msac_below(
    h: &Homography,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    w: &[Info],
    thr2: f64,
    bound: f64,
) -> Option<(f64, usize)> {
    let (mut cost, mut count) = (0.0, 0usize);
    let n = src.len().min(dst.len()).min(w.len());
    for start in (0..n).step_by(16) {
        let end = (start + 16).min(n);
        // Branch-free form of `err2w` (a point mapped to infinity gives a non-finite or huge
        // error, so an outlier, as there).
        for ((s, d), wi) in src[start..end].iter().zip(&dst[start..end]).zip(&w[start..end]) {
            let z = h[2][0] * s[0] + h[2][1] * s[1] + h[2][2];
            let x = (h[0][0] * s[0] + h[0][1] * s[1] + h[0][2]) / z - d[0];
            let y = (h[1][0] * s[0] + h[1][1] * s[1] + h[1][2]) / z - d[1];
            let e = wi[0] * x * x + 2.0 * wi[1] * x * y + wi[2] * y * y;
            let inlier = e < thr2;
            cost += if inlier { e } else { thr2 };
            count += inlier as usize;
        }
        if cost >= bound {
            return None;
        }
    }
    Some((cost, count))
}

/// MSAC cost (squared errors truncated at `thr2`) and inlier count of `h`.
fn msac(h: &Homography, src: &[[f64; 2]], dst: &[[f64; 2]], w: &[Info], thr2: f64) -> (f64, usize) {
    msac_below(h, src, dst, w, thr2, f64::INFINITY).unwrap_or((f64::INFINITY, 0))
}

/// Indices of the correspondences with whitened error below `thr` under `h`.
fn inliers_of(h: &Homography, src: &[[f64; 2]], dst: &[[f64; 2]], w: &[Info], thr: f64) -> Vec<usize> {
    let t2 = thr * thr;
    (0..src.len().min(dst.len()).min(w.len())).filter(|&i| err2w(h, src[i], dst[i], &w[i]) < t2).collect()
}

/// LM refit on the correspondences `sel`; keeps `h` if the refit fails.
fn refit(h: &Homography, src: &[[f64; 2]], dst: &[[f64; 2]], w: &[Info], sel: &[usize]) -> Homography {
    let s: Vec<[f64; 2]> = sel.iter().map(|&i| src[i]).collect();
    let d: Vec<[f64; 2]> = sel.iter().map(|&i| dst[i]).collect();
    let ws: Vec<Info> = sel.iter().map(|&i| w[i]).collect();
    refine_lm_info(h, &s, &d, &ws, 10).unwrap_or(*h)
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
/// 1. RANSAC (MSAC score, LO refits) at `threshold` pixels of forward error over all
///    correspondences;
/// 2. for each `refine_thresholds` entry t: a second sampling stage over all correspondences,
///    starting from the current model (so a model biased towards a second surface is replaced,
///    not just polished), scored on noise-normalised errors truncated at t, its iteration count
///    adapted to the support within t / 2; then LM on the correspondences within t of the
///    chosen model;
/// 3. Cauchy IRLS over the correspondences within `threshold` of the refined model.
///
/// `sigma` gives each correspondence's localisation uncertainty (relative; normalised here to a
/// median of 1, so thresholds stay roughly in pixels), all of it attributed to `dst` (sources
/// exact); SIFT positions get less precise with keypoint scale. `None` weighs all equally. A
/// round that would keep fewer than `min_refine_inliers` correspondences ends the refinement.
/// [`find_homography_two_sided`] takes the uncertainty of both points.
pub fn find_homography_weighted(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    sigma: Option<&[f64]>,
    p: &RansacParams,
) -> Result<RansacFit, FitFailure> {
    let n = src.len().min(dst.len());
    let zeros = vec![0.0; n];
    let ones = vec![1.0; n];
    let sigma_dst = match sigma {
        Some(sg) if sg.len() >= n => &sg[..n],
        _ => &ones[..],
    };
    find_homography_two_sided(src, dst, &zeros, sigma_dst, p)
}

/// Robustly fits `dst ~ H src` with localisation noise in both images: `sigma_src[i]` and
/// `sigma_dst[i]` are the (relative) standard deviations of correspondence `i`'s source and
/// destination positions. Stages as [`find_homography_weighted`], but the refinement stages
/// score and minimise the transfer error whitened by its first-order covariance
/// `sigma_d^2 I + sigma_s^2 J J^T` (`J` the Jacobian of `H` at the source point, recomputed under
/// each refined model) — to first order the Mahalanobis form of the geometric error in both
/// images, the same whichever image is the target (the stage-1 RANSAC keeps the forward pixel
/// error of the reference pipelines). A forward-only error treats the source points as exact
/// and weighs matches wrongly where `H` magnifies or shrinks the source's noise. The variances are normalised by the median of
/// `sigma_s^2 + sigma_d^2`, so thresholds stay roughly in pixels. Invalid sigmas (not finite,
/// negative, both zero, or a slice shorter than the points) fall back to unit noise in `dst`.
pub fn find_homography_two_sided(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    sigma_src: &[f64],
    sigma_dst: &[f64],
    p: &RansacParams,
) -> Result<RansacFit, FitFailure> {
    let n = src.len().min(dst.len());
    if n < 4 {
        return Err(FitFailure::TooFewPoints);
    }
    let valid = sigma_src.len() >= n
        && sigma_dst.len() >= n
        && (0..n).all(|i| {
            let (a, b) = (sigma_src[i], sigma_dst[i]);
            a.is_finite() && b.is_finite() && a >= 0.0 && b >= 0.0 && a * a + b * b > 0.0
        });
    let (mut var_s, mut var_d) = if valid {
        (sigma_src[..n].iter().map(|v| v * v).collect(), sigma_dst[..n].iter().map(|v| v * v).collect())
    } else {
        (vec![0.0; n], vec![1.0; n])
    };
    let mut total: Vec<f64> = (0..n).map(|i| var_s[i] + var_d[i]).collect();
    total.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    let med = total[n / 2];
    for v in var_s.iter_mut().chain(var_d.iter_mut()) {
        *v /= med;
    }
    let unit = vec![[1.0, 0.0, 1.0]; n];
    let mut rng = SplitMix64(p.seed ^ (n as u64).wrapping_mul(0x2545_f491_4f6c_dd1d));
    let (mut h, iterations) =
        sample_stage(src, dst, &unit, p.threshold, None, p, &mut rng).ok_or(FitFailure::NoModel)?;
    let noise = Noise { var_s: &var_s, var_d: &var_d };
    let min_keep = p.min_refine_inliers.max(4);
    for &t in &p.refine_thresholds {
        // Over all correspondences, not only the stage-1 inliers: a stage-1 model biased
        // towards a second surface lacks inliers of the dominant one. The information
        // matrices of the current model score the candidates (they change little between
        // models this close), then are recomputed under the chosen one.
        let infos = noise.infos(&h, src);
        let Some((cand, _)) = sample_stage(src, dst, &infos, t, Some(&h), p, &mut rng) else {
            break;
        };
        let infos = noise.infos(&cand, src);
        let sel = inliers_of(&cand, src, dst, &infos, t);
        if sel.len() < min_keep {
            break;
        }
        h = refit(&cand, src, dst, &infos, &sel);
    }
    // The final pool: inliers of the refined model at the sampling threshold (whitened).
    let infos = noise.infos(&h, src);
    let pool = inliers_of(&h, src, dst, &infos, p.threshold);
    if p.robust_scale > 0.0 && pool.len() >= min_keep {
        // Noise scale of the pool: the median whitened error of a 2-D Gaussian residual is
        // sqrt(2 ln 2) = 1.1774 sigma.
        let mut e: Vec<f64> = pool.iter().map(|&i| err2w(&h, src[i], dst[i], &infos[i]).sqrt()).collect();
        e.sort_by(|a, b| a.total_cmp(b));
        let sigma_hat = e[e.len() / 2] / 1.1774;
        let c = (p.robust_scale * sigma_hat).max(1e-3);
        h = irls_cauchy(&h, src, dst, &noise, &pool, c, 10);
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

    const H: Homography = [[0.95, -0.12, 20.0], [0.08, 1.05, -9.0], [1e-4, -5e-5, 1.0]];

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

    /// Gaussian noise from the generator (Box-Muller).
    fn gauss(r: &mut SplitMix64) -> f64 {
        let u = ((r.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let v = (r.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    #[test]
    fn transfer_info_matches_the_propagated_covariance() {
        // Exact sources: the scalar weight.
        assert_eq!(transfer_info(&H, [10.0, 20.0], 0.0, 4.0), [0.25, 0.0, 0.25]);
        // A uniform scale 2: covariance (1 + 4) I.
        let s2 = [[2.0, 0.0, 5.0], [0.0, 2.0, -3.0], [0.0, 0.0, 1.0]];
        let w = transfer_info(&s2, [7.0, 1.0], 1.0, 1.0);
        assert!((w[0] - 0.2).abs() < 1e-12 && w[1].abs() < 1e-12 && (w[2] - 0.2).abs() < 1e-12, "{w:?}");
        // The Jacobian of a perspective map against central differences.
        let (x, y, d) = (300.0, 200.0, 1e-4);
        let j = transfer_jacobian(&H, [x, y]).unwrap();
        let f = |x: f64, y: f64| apply(&H, [x, y]).unwrap();
        for (k, (a, b)) in [(f(x + d, y), f(x - d, y)), (f(x, y + d), f(x, y - d))].into_iter().enumerate() {
            for r in 0..2 {
                assert!((j[r][k] - (a[r] - b[r]) / (2.0 * d)).abs() < 1e-7, "J[{r}][{k}]");
            }
        }
        // A point mapped to infinity carries no information.
        let far = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.01, 0.0, 1.0]];
        assert_eq!(transfer_info(&far, [100.0, 0.0], 1.0, 1.0), [0.0; 3]);
    }

    /// Correspondences of a dominant plane under `H` (noise `noise` px per coordinate in both
    /// images), a second surface covering one corner, displaced `shift` px (growing by half
    /// towards the corner) from where `H` maps it, and 1/7 gross outliers.
    fn two_surfaces(seed: u64, noise: f64, shift: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let mut r = SplitMix64(seed);
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for i in 0..420 {
            let s = [r.below(6400) as f64 / 10.0, r.below(4800) as f64 / 10.0];
            let mut d = apply(&H, s).unwrap();
            if i % 7 == 0 {
                d = [r.below(700) as f64, r.below(520) as f64];
            } else if s[0] < 220.0 && s[1] > 330.0 {
                let k = shift * (1.0 + 0.5 * (s[1] - 330.0) / 150.0);
                d = [d[0] + 0.6 * k, d[1] - 0.8 * k];
            }
            let noisy = |p: [f64; 2], r: &mut SplitMix64| [p[0] + noise * gauss(r), p[1] + noise * gauss(r)];
            src.push(noisy(s, &mut r));
            dst.push(noisy(d, &mut r));
        }
        (src, dst)
    }

    #[test]
    fn dominant_surface_wins_over_a_compromise_in_both_directions() {
        // Noise 1.2 px in both images and a second surface 6-9 px off: the best 4 px model is
        // often a compromise between the two. Over 5 scenes x 2 seeds x both directions the
        // mean corner error is 0.86 px (the estimator without the tighter sampling stages
        // over all correspondences and the re-selected final pool: 2.07 px).
        let hi = homography::invert(&H).unwrap();
        let mut errors = Vec::new();
        for seed in 1..6 {
            let (src, dst) = two_surfaces(seed, 1.2, 6.0);
            for p_seed in [1u64, 77] {
                let p = RansacParams { seed: p_seed, ..RansacParams::default() };
                let fwd = find_homography(&src, &dst, &p).unwrap();
                let back = find_homography(&dst, &src, &p).unwrap();
                errors.push(mean_corner_error(&fwd.h, &H, 640.0, 480.0));
                errors.push(mean_corner_error(&back.h, &hi, 640.0, 480.0));
            }
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(mean < 1.2 && errors.iter().all(|&e| e < 2.5), "mean {mean:.3} px: {errors:?}");
    }

    #[test]
    fn weighted_fit_keeps_the_forward_error_model() {
        // `find_homography_weighted` is the two-sided fit with exact sources.
        let (src, dst) = two_surfaces(9, 0.7, 6.0);
        let sigma: Vec<f64> = (0..src.len()).map(|i| 1.0 + (i % 5) as f64).collect();
        let zeros = vec![0.0; src.len()];
        let p = RansacParams::default();
        assert_eq!(
            find_homography_weighted(&src, &dst, Some(&sigma), &p).unwrap(),
            find_homography_two_sided(&src, &dst, &zeros, &sigma, &p).unwrap()
        );
        // Invalid sigmas fall back to unit noise in `dst`.
        let ones = vec![1.0; src.len()];
        let bad = vec![f64::NAN; src.len()];
        assert_eq!(
            find_homography_two_sided(&src, &dst, &bad, &ones, &p).unwrap(),
            find_homography_weighted(&src, &dst, None, &p).unwrap()
        );
    }
}
