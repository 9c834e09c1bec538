//! One frame pair: features (optionally on a downscaled frame), matching, robust homography.
//! Follows the reference pipelines: frame k's descriptors are the queries, frame k−1's the train
//! set, more than 4 ratio-test matches are required, and `H` maps frame-k pixels into frame k−1.

use crate::gates::{Fill, Gate, PairGates, Support};
use crate::homography::{self, Homography, IDENTITY};
use crate::image::GreyImage;
use crate::matching::match_features;
use crate::ransac::{find_homography_two_sided, FitFailure, RansacParams};
use crate::sift::{detect_masked, Features, MaskBox, SiftParams};
use serde::{Deserialize, Serialize};

/// Everything that controls a pair estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairParams {
    /// Keypoint detector settings.
    pub sift: SiftParams,
    /// Lowe's ratio (0.7 as the reference pipelines).
    pub ratio: f32,
    /// Keep only mutual nearest neighbours.
    pub mutual: bool,
    /// Fewer ratio-test matches than this fail the pair (5: the references need "> 4").
    pub min_matches: usize,
    /// RANSAC and refinement.
    pub ransac: RansacParams,
    /// Localisation noise of a keypoint in the refinement: `sigma = keypoint size^sigma_exponent`
    /// in its own image, both images of a match (0 = the same for all).
    pub sigma_exponent: f64,
    /// Detect on the frame shrunk by this factor (1 = native); keypoints are mapped back to
    /// native pixels, so homographies are always in native pixel coordinates.
    pub downscale: f64,
    /// Plausibility gates every estimate must pass (see [`crate::gates`]).
    #[serde(default)]
    pub gates: PairGates,
    /// The stand-in of failed and rejected pairs when a clip is chained.
    #[serde(default)]
    pub fill: Fill,
}

impl Default for PairParams {
    fn default() -> Self {
        Self {
            sift: SiftParams::default(),
            ratio: 0.7,
            mutual: false,
            min_matches: 5,
            ransac: RansacParams::default(),
            sigma_exponent: 1.0,
            downscale: 1.0,
            gates: PairGates::default(),
            fill: Fill::Identity,
        }
    }
}

/// Why a pair got the identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairFailure {
    /// One of the frames has fewer than 4 keypoints (blank, uniform or tiny image).
    TooFewKeypoints,
    /// Fewer ratio-test matches than `min_matches`.
    TooFewMatches,
    /// Every RANSAC sample was degenerate (collinear or orientation-flipping) or gave no model.
    NoModel,
    /// The estimate was singular or not finite.
    Singular,
    /// RANSAC gave a model, but it failed a plausibility gate ([`PairGates`]).
    Rejected(Gate),
}

impl PairFailure {
    /// True for an estimate that a gate rejected (as opposed to no estimate at all).
    pub fn is_rejection(&self) -> bool {
        matches!(self, PairFailure::Rejected(_))
    }
}

/// The homography of one pair (`h` maps pixels of the second/later frame into the first/earlier)
/// with its support; on failure `h` is the identity, `ok` is false and `failure` says why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    /// The homography, `h[2][2] = 1`.
    pub h: Homography,
    /// Matches consistent with `h` within the RANSAC threshold.
    pub inliers: usize,
    /// Ratio-test matches.
    pub matches: usize,
    /// False if `h` is the identity stand-in of a failed estimate.
    pub ok: bool,
    /// The reason of a failure.
    pub failure: Option<PairFailure>,
    /// The model a gate rejected (`failure` is [`PairFailure::Rejected`]), for inspection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected: Option<Homography>,
    /// Area of the inliers' bounding box in the later frame as a fraction of the frame (0 when
    /// there is no model).
    #[serde(default)]
    pub inlier_spread: f64,
}

impl PairResult {
    /// The identity with a failure flag.
    pub fn failed(failure: PairFailure, matches: usize) -> Self {
        Self {
            h: IDENTITY,
            inliers: 0,
            matches,
            ok: false,
            failure: Some(failure),
            rejected: None,
            inlier_spread: 0.0,
        }
    }
}

/// Features of one frame under `params` (downscale applied, coordinates in native pixels),
/// keypoints inside `masks` (native pixels) dropped.
pub fn frame_features(img: &GreyImage, params: &PairParams, masks: &[MaskBox]) -> Features {
    let f = params.downscale;
    if !(f > 1.0) {
        return detect_masked(img, &params.sift, masks);
    }
    let small = img.downscale(f);
    // Native x = (x_small + 0.5) * sx - 0.5, with the exact per-axis factors of the resize.
    let sx = img.width() as f32 / small.width() as f32;
    let sy = img.height() as f32 / small.height() as f32;
    let small_masks: Vec<MaskBox> = masks
        .iter()
        .map(|m| MaskBox {
            x0: (m.x0 + 0.5) / sx - 0.5,
            y0: (m.y0 + 0.5) / sy - 0.5,
            x1: (m.x1 + 0.5) / sx - 0.5,
            y1: (m.y1 + 0.5) / sy - 0.5,
        })
        .collect();
    let mut feats = detect_masked(&small, &params.sift, &small_masks);
    for k in &mut feats.keypoints {
        k.x = (k.x + 0.5) * sx - 0.5;
        k.y = (k.y + 0.5) * sy - 0.5;
        k.size *= sx;
    }
    feats.width = img.width();
    feats.height = img.height();
    feats
}

/// Estimates the homography mapping `later`'s pixels into `earlier`'s (`later` = queries); a
/// model that fails one of `params.gates` is returned as a failure
/// ([`PairFailure::Rejected`]) with the identity, the model kept in [`PairResult::rejected`].
pub fn estimate_pair(earlier: &Features, later: &Features, params: &PairParams) -> PairResult {
    if earlier.len() < 4 || later.len() < 4 {
        return PairResult::failed(PairFailure::TooFewKeypoints, 0);
    }
    let matches = match_features(later, earlier, params.ratio, params.mutual);
    let m = matches.len();
    if m < params.min_matches.max(4) {
        return PairResult::failed(PairFailure::TooFewMatches, m);
    }
    let at = |f: &Features, i: usize| [f.keypoints[i].x as f64, f.keypoints[i].y as f64];
    let src: Vec<[f64; 2]> = matches.iter().map(|mm| at(later, mm.query)).collect();
    let dst: Vec<[f64; 2]> = matches.iter().map(|mm| at(earlier, mm.train)).collect();
    // Localisation uncertainty grows with keypoint scale (measured on graf1/graf3: mean error
    // per octave 0.9, 1.1, 1.6, 2.2 px), in each image with its own keypoint's size.
    let sigma = |f: &Features, i: usize| (f.keypoints[i].size as f64).max(1e-3).powf(params.sigma_exponent);
    let sigma_src: Vec<f64> = matches.iter().map(|mm| sigma(later, mm.query)).collect();
    let sigma_dst: Vec<f64> = matches.iter().map(|mm| sigma(earlier, mm.train)).collect();
    match find_homography_two_sided(&src, &dst, &sigma_src, &sigma_dst, &params.ransac) {
        Ok(fit) => {
            if fit.h.iter().flatten().any(|v| !v.is_finite()) || homography::invert(&fit.h).is_none() {
                return PairResult::failed(PairFailure::Singular, m);
            }
            let spread = spread(&src, &fit.inliers, later.width, later.height);
            let support = Support { inliers: fit.n_inliers, matches: m, spread };
            if let Some(gate) = params.gates.check(&fit.h, &support, later.width, later.height) {
                return PairResult {
                    h: IDENTITY,
                    inliers: fit.n_inliers,
                    matches: m,
                    ok: false,
                    failure: Some(PairFailure::Rejected(gate)),
                    rejected: Some(fit.h),
                    inlier_spread: spread,
                };
            }
            PairResult {
                h: fit.h,
                inliers: fit.n_inliers,
                matches: m,
                ok: true,
                failure: None,
                rejected: None,
                inlier_spread: spread,
            }
        }
        Err(FitFailure::TooFewPoints) => PairResult::failed(PairFailure::TooFewMatches, m),
        Err(FitFailure::NoModel) => PairResult::failed(PairFailure::NoModel, m),
    }
}

/// Area of the bounding box of the flagged points as a fraction of a `w × h` frame (0 without
/// a frame size or points).
fn spread(pts: &[[f64; 2]], flags: &[bool], w: usize, h: usize) -> f64 {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for (p, _) in pts.iter().zip(flags).filter(|(_, &f)| f) {
        for i in 0..2 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    if w == 0 || h == 0 || !(hi[0] >= lo[0]) {
        return 0.0;
    }
    ((hi[0] - lo[0]) * (hi[1] - lo[1]) / (w as f64 * h as f64)).clamp(0.0, 1.0)
}

/// Convenience: features of both images, then [`estimate_pair`] (`h` maps `b` into `a`).
/// The two detections run in parallel.
pub fn estimate_images(a: &GreyImage, b: &GreyImage, params: &PairParams) -> PairResult {
    let (fa, fb) = rayon::join(|| frame_features(a, params, &[]), || frame_features(b, params, &[]));
    estimate_pair(&fa, &fb, params)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_features_drop_keypoints_inside_masks() {
        let img = crate::sift::tests::blobs(240, 180, 3);
        let boxes = [
            MaskBox { x0: 20.0, y0: 30.0, x1: 110.0, y1: 120.0 },
            MaskBox { x0: 150.0, y0: 0.0, x1: 240.0, y1: 60.0 },
        ];
        for downscale in [1.0, 2.0] {
            let p = PairParams { downscale, ..PairParams::default() };
            let all = frame_features(&img, &p, &[]);
            let kept = frame_features(&img, &p, &boxes);
            let inside = |k: &crate::sift::Keypoint| boxes.iter().any(|m| m.contains(k.x, k.y));
            let outside: Vec<_> = all.keypoints.iter().filter(|k| !inside(k)).collect();
            assert!(all.keypoints.iter().any(inside), "downscale {downscale}: no keypoint in the boxes");
            // The masked detection drops exactly the keypoints inside the boxes (native pixels,
            // also when detecting on a shrunk frame) and keeps their descriptors aligned.
            assert!(!kept.keypoints.iter().any(inside), "downscale {downscale}");
            assert_eq!(kept.keypoints.len(), outside.len(), "downscale {downscale}");
            assert_eq!(kept.descriptors.len(), kept.keypoints.len() * crate::sift::DESCRIPTOR_LEN);
        }
    }

    #[test]
    fn blank_and_tiny_frames_give_flagged_identity() {
        let p = PairParams::default();
        let blank = GreyImage::filled(120, 90, 128.0);
        let r = estimate_images(&blank, &blank, &p);
        assert_eq!((r.h, r.ok, r.failure), (IDENTITY, false, Some(PairFailure::TooFewKeypoints)));
        let tiny = GreyImage::filled(10, 12, 3.0);
        assert!(!estimate_images(&tiny, &blank, &p).ok);
    }
}
