//! Plausibility gates on a pair estimate, and the fill of the pairs that fail or are rejected.
//!
//! RANSAC returns a homography whenever four matches agree; on low-texture frames (a plain
//! table, a few dozen keypoints, most of them on the moving hand) that can be a model of a
//! handful of matches that moves the frame by hundreds of pixels or folds it over. Chained, one
//! such pair makes every later matrix of the clip wrong, and a folded one makes it degenerate.
//! [`PairGates`] checks each estimate of a consecutive-frame pair before it is accepted:
//!
//! | gate | default | rejects |
//! |---|---|---|
//! | `min_inliers` | 12 | fewer RANSAC inliers |
//! | `min_inlier_ratio` | 0.2 | inliers / ratio-test matches below it |
//! | `min_inlier_spread` | 0.1 | the inliers' bounding box in the later frame covering less of the frame (one small patch: a hand, one object) |
//! | `det_range` | [0.5, 2] | `det` of the upper-left 2×2 block (`H[2][2] = 1`) outside it: a frame shrunk or grown more than 2× in area, or mirrored |
//! | `max_perspective` | 0.2 | `|H[2][0]|·W + |H[2][1]|·H` above it: the projective scale varies by more than 20 % across the frame |
//! | `max_corner_shift` | 0.25 | a frame corner moving by more than this fraction of the frame's longer side |
//! | (always) | | a warped frame that is not a convex quadrilateral of the frame's orientation, or has a corner at or beyond the horizon |
//!
//! The defaults are for consecutive frames of a video (the pairs of `madiff prepare` and
//! `madiff homography clip`); `PairGates::off()` disables all of them (for wide-baseline
//! pairs such as two photos of a scene).
//!
//! A pair that failed or was rejected gets a stand-in when its clip is chained ([`Fill`]):
//! the identity, or the interpolation of its nearest accepted neighbours.

use crate::homography::{apply, mul, Homography, IDENTITY};
use serde::{Deserialize, Serialize};

/// Which gate rejected an estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gate {
    /// Fewer inliers than [`PairGates::min_inliers`].
    MinInliers,
    /// Inlier ratio below [`PairGates::min_inlier_ratio`].
    InlierRatio,
    /// Inliers' bounding box smaller than [`PairGates::min_inlier_spread`] of the frame.
    InlierSpread,
    /// Determinant of the linear part outside [`PairGates::det_range`].
    Determinant,
    /// Perspective terms above [`PairGates::max_perspective`].
    Perspective,
    /// A corner moved more than [`PairGates::max_corner_shift`] of the frame.
    CornerShift,
    /// The warped frame is not convex, is mirrored, or reaches the horizon.
    NotConvex,
    /// The pair is plausible alone, but the clip's chain through it would map the frame
    /// degenerately (mirrored, folded or past the horizon): see [`guard_chain`].
    Chain,
}

/// Plausibility limits of one consecutive-frame pair estimate (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PairGates {
    /// Whether the gates are applied at all.
    pub enabled: bool,
    /// Fewest RANSAC inliers (12).
    pub min_inliers: usize,
    /// Lowest inliers / ratio-test matches (0.2).
    pub min_inlier_ratio: f64,
    /// Smallest area of the inliers' bounding box in the later frame, as a fraction of the
    /// frame (0.1): a model supported by one small patch (a hand, one object) says little
    /// about the camera.
    pub min_inlier_spread: f64,
    /// Allowed range of `H[0][0]·H[1][1] − H[0][1]·H[1][0]` with `H[2][2] = 1` ([0.5, 2]).
    pub det_range: [f64; 2],
    /// Largest `|H[2][0]|·W + |H[2][1]|·H` (0.2).
    pub max_perspective: f64,
    /// Largest corner displacement as a fraction of the frame's longer side (0.25).
    pub max_corner_shift: f64,
}

impl Default for PairGates {
    fn default() -> Self {
        Self {
            enabled: true,
            min_inliers: 12,
            min_inlier_ratio: 0.2,
            min_inlier_spread: 0.1,
            det_range: [0.5, 2.0],
            max_perspective: 0.2,
            max_corner_shift: 0.25,
        }
    }
}

impl PairGates {
    /// No gate: every RANSAC model is accepted (the behaviour of the reference pipelines).
    pub fn off() -> Self {
        Self { enabled: false, ..Self::default() }
    }

    /// Checks the limits themselves; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let [lo, hi] = self.det_range;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= 1.0 && hi >= 1.0) {
            return Err(format!("det_range [{lo}, {hi}]: needs 0 < low <= 1 <= high, both finite"));
        }
        if !(self.min_inlier_ratio.is_finite() && (0.0..=1.0).contains(&self.min_inlier_ratio)) {
            return Err(format!("min_inlier_ratio {}: must be in [0, 1]", self.min_inlier_ratio));
        }
        if !(self.min_inlier_spread.is_finite() && (0.0..=1.0).contains(&self.min_inlier_spread)) {
            return Err(format!("min_inlier_spread {}: must be in [0, 1]", self.min_inlier_spread));
        }
        if !(self.max_perspective.is_finite() && self.max_perspective >= 0.0) {
            return Err(format!("max_perspective {}: must be a finite number >= 0", self.max_perspective));
        }
        if !(self.max_corner_shift.is_finite() && self.max_corner_shift > 0.0) {
            return Err(format!("max_corner_shift {}: must be a finite number > 0", self.max_corner_shift));
        }
        Ok(())
    }

    /// The first gate that `h` (mapping a `w × h_px` frame into its predecessor, with
    /// `support`) fails, or `None` if it passes all (or the gates are off).
    pub fn check(&self, h: &Homography, support: &Support, w: usize, h_px: usize) -> Option<Gate> {
        if !self.enabled {
            return None;
        }
        if support.inliers < self.min_inliers {
            return Some(Gate::MinInliers);
        }
        if (support.inliers as f64) < self.min_inlier_ratio * support.matches as f64 {
            return Some(Gate::InlierRatio);
        }
        if w > 0 && h_px > 0 && support.spread < self.min_inlier_spread {
            return Some(Gate::InlierSpread);
        }
        self.check_geometry(h, w, h_px)
    }

    /// The geometric gates alone (determinant, perspective, convexity, corner shift).
    pub fn check_geometry(&self, h: &Homography, w: usize, h_px: usize) -> Option<Gate> {
        if !self.enabled {
            return None;
        }
        // Without a frame size (features not from an image) only the determinant is checked.
        let (fw, fh) = if w == 0 || h_px == 0 { (0.0, 0.0) } else { (w as f64, h_px as f64) };
        match shape_of(h, fw, fh) {
            Some(s) => {
                if !(s.det >= self.det_range[0] && s.det <= self.det_range[1]) {
                    Some(Gate::Determinant)
                } else if fw == 0.0 {
                    None
                } else if !(s.perspective <= self.max_perspective) {
                    Some(Gate::Perspective)
                } else if !s.convex {
                    Some(Gate::NotConvex)
                } else if !(s.corner_shift <= self.max_corner_shift * fw.max(fh)) {
                    Some(Gate::CornerShift)
                } else {
                    None
                }
            }
            None => Some(Gate::NotConvex),
        }
    }
}

/// The matches behind an estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// RANSAC inliers.
    pub inliers: usize,
    /// Ratio-test matches.
    pub matches: usize,
    /// Area of the inliers' bounding box in the later frame, as a fraction of the frame.
    pub spread: f64,
}

/// The measures the geometric gates look at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpShape {
    /// Determinant of the upper-left 2×2 block of `H / H[2][2]`.
    pub det: f64,
    /// `|H[2][0]|·W + |H[2][1]|·H` of `H / H[2][2]`.
    pub perspective: f64,
    /// Largest distance a frame corner moves (pixels).
    pub corner_shift: f64,
    /// The warped corners form a convex quadrilateral of the frame's orientation, each with a
    /// positive projective scale.
    pub convex: bool,
}

/// Determinant, perspective, corner shift and convexity of `h` on a `w × h` frame; `None` if
/// `h` is not finite or `H[2][2]` is zero.
pub fn shape_of(h: &Homography, w: f64, hgt: f64) -> Option<WarpShape> {
    if h.iter().flatten().any(|v| !v.is_finite()) || h[2][2].abs() < 1e-300 {
        return None;
    }
    let s = 1.0 / h[2][2];
    let m = |r: usize, c: usize| h[r][c] * s;
    let det = m(0, 0) * m(1, 1) - m(0, 1) * m(1, 0);
    let perspective = m(2, 0).abs() * w + m(2, 1).abs() * hgt;
    let corners = [[0.0, 0.0], [w, 0.0], [w, hgt], [0.0, hgt]];
    let mut mapped = [[0.0; 2]; 4];
    let mut convex = true;
    let mut corner_shift = 0.0f64;
    for (k, c) in corners.iter().enumerate() {
        let denom = m(2, 0) * c[0] + m(2, 1) * c[1] + 1.0;
        match apply(h, *c) {
            Some(p) if denom > 1e-9 => {
                mapped[k] = p;
                corner_shift = corner_shift.max(((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt());
            }
            _ => {
                convex = false;
                corner_shift = f64::INFINITY;
            }
        }
    }
    if convex {
        // Image coordinates (y down): the frame's corners in this order turn the same way at
        // every vertex; a convex warp of the same orientation keeps every turn's sign.
        let turn = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
            (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        };
        convex = (0..4).all(|k| turn(mapped[k], mapped[(k + 1) % 4], mapped[(k + 2) % 4]) > 0.0);
    }
    Some(WarpShape { det, perspective, corner_shift, convex })
}

/// The stand-in of a pair whose estimate failed or was rejected, when a clip is chained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fill {
    /// The identity (the reference pipelines' stand-in: no camera motion on that pair).
    #[default]
    Identity,
    /// Element-wise linear interpolation, by frame distance, of the nearest accepted pairs
    /// before and after (the one that exists where only one does; the identity where none
    /// does), kept only if it passes the geometric gates (else the identity): the camera's
    /// motion continued through the gap.
    Interpolate,
}

/// The matrices a clip is chained from: `pairs[i]` where `accepted[i]`, the stand-in of
/// `fill` elsewhere. Returns the matrices and, per pair, whether it was filled by interpolation.
pub fn fill_pairs(
    pairs: &[Homography],
    accepted: &[bool],
    fill: Fill,
    gates: &PairGates,
    size: (usize, usize),
) -> (Vec<Homography>, Vec<bool>) {
    let n = pairs.len();
    let mut out: Vec<Homography> = (0..n).map(|i| if accepted[i] { pairs[i] } else { IDENTITY }).collect();
    let mut interpolated = vec![false; n];
    if fill == Fill::Identity {
        return (out, interpolated);
    }
    for i in (0..n).filter(|&i| !accepted[i]) {
        let before = (0..i).rev().find(|&j| accepted[j]);
        let after = (i + 1..n).find(|&j| accepted[j]);
        let norm = |m: &Homography| {
            let s = 1.0 / m[2][2];
            m.map(|r| r.map(|v| v * s))
        };
        let cand = match (before, after) {
            (Some(b), Some(a)) => {
                let t = (i - b) as f64 / (a - b) as f64;
                let (hb, ha) = (norm(&pairs[b]), norm(&pairs[a]));
                let mut m = IDENTITY;
                for r in 0..3 {
                    for c in 0..3 {
                        m[r][c] = (1.0 - t) * hb[r][c] + t * ha[r][c];
                    }
                }
                Some(m)
            }
            (Some(j), None) | (None, Some(j)) => Some(norm(&pairs[j])),
            (None, None) => None,
        };
        let geometry = PairGates { enabled: true, ..gates.clone() };
        if let Some(m) = cand.filter(|m| geometry.check_geometry(m, size.0, size.1).is_none()) {
            out[i] = m;
            interpolated[i] = true;
        }
    }
    (out, interpolated)
}

/// True if `m` is no usable frame → canvas map of a `w × h` frame: not finite, mirroring, or
/// sending part of the frame to or past the horizon (the frame's image is then no convex
/// quadrilateral of the frame's orientation).
pub fn degenerate(m: &Homography, w: usize, h: usize) -> bool {
    match shape_of(m, w as f64, h as f64) {
        Some(s) => !(s.det > 0.0) || !s.convex,
        None => true,
    }
}

/// Chains `pairs` (H(k → k−1)) from the first frame and replaces by the identity every pair
/// through which the chain would become [`degenerate`], so that no frame → first-frame matrix
/// of the clip is; returns the indices replaced. A zero `size` checks nothing.
pub fn guard_chain(pairs: &mut [Homography], size: (usize, usize)) -> Vec<usize> {
    let mut replaced = Vec::new();
    if size.0 == 0 || size.1 == 0 {
        return replaced;
    }
    let mut acc = IDENTITY;
    for (k, p) in pairs.iter_mut().enumerate() {
        let next = mul(&acc, p);
        if degenerate(&next, size.0, size.1) {
            *p = IDENTITY;
            replaced.push(k);
        } else {
            acc = next;
        }
    }
    replaced
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 320;
    const H: usize = 180;

    fn s(inliers: usize, matches: usize) -> Support {
        Support { inliers, matches, spread: 0.5 }
    }

    fn shift(dx: f64, dy: f64) -> Homography {
        [[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]]
    }

    #[test]
    fn small_motion_passes_every_gate() {
        let g = PairGates::default();
        let h = [[1.01, 0.02, -3.0], [-0.015, 0.99, 2.0], [2e-5, -1e-5, 1.0]];
        assert_eq!(g.check(&h, &s(40, 60), W, H), None);
        assert_eq!(g.check(&IDENTITY, &s(12, 60), W, H), None);
    }

    #[test]
    fn each_gate_rejects_its_case() {
        let g = PairGates::default();
        assert_eq!(g.check(&IDENTITY, &s(11, 20), W, H), Some(Gate::MinInliers));
        assert_eq!(g.check(&IDENTITY, &s(12, 61), W, H), Some(Gate::InlierRatio));
        let patch = Support { spread: 0.09, ..s(40, 60) };
        assert_eq!(g.check(&IDENTITY, &patch, W, H), Some(Gate::InlierSpread));
        let shrink = [[0.6, 0.0, 0.0], [0.0, 0.6, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(g.check(&shrink, &s(40, 60), W, H), Some(Gate::Determinant));
        let mirror = [[-1.0, 0.0, 320.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert_eq!(g.check(&mirror, &s(40, 60), W, H), Some(Gate::Determinant));
        let tilt = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1e-3, 0.0, 1.0]];
        assert_eq!(g.check(&tilt, &s(40, 60), W, H), Some(Gate::Perspective));
        assert_eq!(g.check(&shift(81.0, 0.0), &s(40, 60), W, H), Some(Gate::CornerShift));
        assert_eq!(g.check(&shift(79.0, 0.0), &s(40, 60), W, H), None);
        // The horizon crosses the frame: the warped frame is no quadrilateral any more.
        let wide = PairGates { max_perspective: 10.0, ..PairGates::default() };
        let horizon = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.004, 0.0, 1.0]];
        assert_eq!(wide.check(&horizon, &s(40, 60), W, H), Some(Gate::NotConvex));
        let nan = [[f64::NAN; 3]; 3];
        assert_eq!(g.check(&nan, &s(40, 60), W, H), Some(Gate::NotConvex));
        assert_eq!(PairGates::off().check(&nan, &s(0, 60), W, H), None);
        // Without a frame size only the determinant is checked.
        assert_eq!(g.check(&shift(500.0, 0.0), &s(40, 60), 0, 0), None);
        assert_eq!(g.check(&shrink, &s(40, 60), 0, 0), Some(Gate::Determinant));
    }

    #[test]
    fn convexity_and_horizon() {
        // A corner behind the camera: the projective scale changes sign inside the frame.
        let behind = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.004, 0.0, 1.0]];
        let s = shape_of(&behind, W as f64, H as f64).unwrap();
        assert!(!s.convex && s.corner_shift.is_infinite());
        let s = shape_of(&shift(3.0, 4.0), W as f64, H as f64).unwrap();
        assert!(s.convex && (s.corner_shift - 5.0).abs() < 1e-12 && s.det == 1.0);
        // Scaling H by a negative number changes nothing.
        let neg = shift(3.0, 4.0).map(|r| r.map(|v| -2.0 * v));
        assert_eq!(shape_of(&neg, W as f64, H as f64), Some(s));
    }

    #[test]
    fn the_chain_guard_drops_the_pair_that_folds_the_chain() {
        // Each pair is plausible alone (w = 0.872 at the right edge); seven in a row leave
        // w = 0.104 there, eight reach past the horizon.
        let tilt = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.0004, 0.0, 1.0]];
        assert_eq!(PairGates::default().check_geometry(&tilt, W, H), None);
        let mut pairs = vec![tilt; 9];
        let replaced = guard_chain(&mut pairs, (W, H));
        assert_eq!(replaced, vec![7, 8]);
        assert!(pairs[..7].iter().all(|p| *p == tilt));
        let chain = crate::chain::chain_to_canvas(&pairs, crate::CanvasChoice::First);
        assert!(chain.iter().all(|m| !degenerate(m, W, H)));
        let eight = (0..8).fold(IDENTITY, |a, _| mul(&a, &tilt));
        assert!(degenerate(&eight, W, H));
        assert!(guard_chain(&mut [tilt; 3], (0, 0)).is_empty());
    }

    #[test]
    fn validate_names_the_field() {
        assert!(PairGates::default().validate().is_ok());
        let bad = PairGates { det_range: [2.0, 3.0], ..PairGates::default() };
        assert!(bad.validate().unwrap_err().contains("det_range"));
        let bad = PairGates { max_corner_shift: f64::NAN, ..PairGates::default() };
        assert!(bad.validate().unwrap_err().contains("max_corner_shift"));
    }

    #[test]
    fn fill_identity_and_interpolation() {
        let pairs =
            vec![shift(2.0, 0.0), shift(50.0, 50.0), shift(4.0, 0.0), shift(0.0, 0.0), shift(6.0, 0.0)];
        let ok = [true, false, true, false, false];
        let g = PairGates::default();
        let (m, interp) = fill_pairs(&pairs, &ok, Fill::Identity, &g, (W, H));
        assert_eq!(m, vec![pairs[0], IDENTITY, pairs[2], IDENTITY, IDENTITY]);
        assert!(interp.iter().all(|&b| !b));
        let (m, interp) = fill_pairs(&pairs, &ok, Fill::Interpolate, &g, (W, H));
        assert_eq!(m[1], shift(3.0, 0.0));
        assert_eq!(m[3], shift(4.0, 0.0));
        assert_eq!(m[4], shift(4.0, 0.0));
        assert_eq!(interp, vec![false, true, false, true, true]);
        let (m, _) = fill_pairs(&pairs[..2], &[false, false], Fill::Interpolate, &g, (W, H));
        assert_eq!(m, vec![IDENTITY; 2]);
    }
}
