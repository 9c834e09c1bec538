//! Whole clips: per-frame features computed once (each frame serves both of its pairs), pair
//! homographies k → k−1, and the chained frame → canvas stack; plus an online estimator that
//! takes one new frame at a time.

use crate::chain::{chain_to_canvas, CanvasChoice};
use crate::error::{GeometryError, Result};
use crate::gates::{fill_pairs, guard_chain, Gate};
use crate::homography::{Homography, IDENTITY};
use crate::image::GreyImage;
use crate::masks::FrameMasks;
use crate::pair::{estimate_pair, frame_features, PairFailure, PairParams, PairResult};
use crate::sift::{Features, MaskBox};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What happened on the pair (frame − 1, frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    /// Index of the later frame of the pair (1..F).
    pub frame: usize,
    /// Keypoints of the later frame.
    pub keypoints: usize,
    /// Ratio-test matches.
    pub matches: usize,
    /// RANSAC inliers.
    pub inliers: usize,
    /// False if the pair got the identity.
    pub ok: bool,
    /// Why it failed (a gate's rejection included).
    pub failure: Option<PairFailure>,
    /// True if the failed pair's stand-in in the chain is the interpolation of its accepted
    /// neighbours ([`crate::Fill::Interpolate`]); false for the identity (and for accepted pairs).
    #[serde(default)]
    pub interpolated: bool,
}

impl PairReport {
    /// The report of the pair ending at `frame` whose later frame had `keypoints`.
    pub fn new(frame: usize, keypoints: usize, r: &PairResult) -> Self {
        PairReport {
            frame,
            keypoints,
            matches: r.matches,
            inliers: r.inliers,
            ok: r.ok,
            failure: r.failure,
            interpolated: false,
        }
    }

    /// True if a gate rejected the pair's estimate.
    pub fn rejected(&self) -> bool {
        self.failure.is_some_and(|f| f.is_rejection())
    }
}

/// Counts of a clip's pair reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PairCounts {
    /// Pairs estimated.
    pub pairs: usize,
    /// Pairs without an estimate (too few keypoints or matches, no model, singular).
    pub failed: usize,
    /// Pairs whose estimate a gate rejected.
    pub rejected: usize,
    /// Failed or rejected pairs filled by interpolation (the others got the identity).
    pub interpolated: usize,
}

impl PairCounts {
    /// The counts of `reports`.
    pub fn of(reports: &[PairReport]) -> Self {
        PairCounts {
            pairs: reports.len(),
            failed: reports.iter().filter(|r| !r.ok && !r.rejected()).count(),
            rejected: reports.iter().filter(|r| r.rejected()).count(),
            interpolated: reports.iter().filter(|r| r.interpolated).count(),
        }
    }
}

/// Chains pair results into the frame → canvas stack, failed and rejected pairs filled as
/// `params.fill` says (their reports marked), for frames of `size`; with the gates on, a pair
/// through which the chain would become degenerate is replaced by the identity and reported
/// as rejected ([`Gate::Chain`]).
fn chain(
    results: &[PairResult],
    reports: &mut [PairReport],
    canvas: CanvasChoice,
    params: &PairParams,
    size: (usize, usize),
) -> Vec<Homography> {
    let pairs: Vec<Homography> = results.iter().map(|r| r.h).collect();
    let ok: Vec<bool> = results.iter().map(|r| r.ok).collect();
    let (mut filled, interpolated) = fill_pairs(&pairs, &ok, params.fill, &params.gates, size);
    for (r, i) in reports.iter_mut().zip(interpolated) {
        r.interpolated = i;
    }
    if params.gates.enabled {
        for k in guard_chain(&mut filled, size) {
            let r = &mut reports[k];
            r.ok = false;
            r.interpolated = false;
            r.failure = Some(PairFailure::Rejected(Gate::Chain));
        }
    }
    chain_to_canvas(&filled, canvas)
}

/// Frames detected per parallel batch when streaming (bounds memory for long videos).
const BATCH: usize = 8;

/// Homographies of a clip held in memory: returns one matrix per frame (frame → canvas) and one
/// report per pair. Failed and rejected pairs enter the chain as `params.fill` says. An empty slice gives empty results; one frame gives `[I]` and no pairs.
pub fn clip_homographies(
    frames: &[GreyImage],
    canvas: CanvasChoice,
    params: &PairParams,
) -> (Vec<Homography>, Vec<PairReport>) {
    let feats: Vec<Features> = frames.par_iter().map(|f| frame_features(f, params, &[])).collect();
    let results: Vec<PairResult> =
        (1..feats.len()).into_par_iter().map(|k| estimate_pair(&feats[k - 1], &feats[k], params)).collect();
    let mut reports: Vec<PairReport> =
        results.iter().enumerate().map(|(i, r)| PairReport::new(i + 1, feats[i + 1].len(), r)).collect();
    if frames.is_empty() {
        return (Vec::new(), reports);
    }
    let size = (frames[0].width(), frames[0].height());
    (chain(&results, &mut reports, canvas, params, size), reports)
}

/// As [`clip_homographies`] over a stream of frames (a [`crate::frames::FrameReader`]), keeping
/// only a small batch of frames in memory. Errors of the stream are returned as they are; a
/// stream without frames is an error. Frames of different sizes are an error naming the frame.
pub fn clip_homographies_stream<I>(
    frames: I,
    canvas: CanvasChoice,
    params: &PairParams,
) -> Result<(Vec<Homography>, Vec<PairReport>)>
where
    I: Iterator<Item = Result<GreyImage>>,
{
    clip_homographies_stream_masked(frames, canvas, params, &FrameMasks::new())
}

/// As [`clip_homographies_stream`], dropping each frame's keypoints inside its boxes in
/// `masks` (frame index → boxes in native pixels; frames without an entry are not masked).
pub fn clip_homographies_stream_masked<I>(
    frames: I,
    canvas: CanvasChoice,
    params: &PairParams,
    masks: &FrameMasks,
) -> Result<(Vec<Homography>, Vec<PairReport>)>
where
    I: Iterator<Item = Result<GreyImage>>,
{
    let mut frames = frames.peekable();
    let mut online = OnlineEstimator::new(params.clone());
    let mut results = Vec::new();
    let mut reports = Vec::new();
    let mut size: Option<(usize, usize)> = None;
    let mut index = 0usize;
    loop {
        let mut batch = Vec::with_capacity(BATCH);
        while batch.len() < BATCH {
            match frames.next() {
                Some(f) => {
                    let f = f?;
                    let s = (f.width(), f.height());
                    if *size.get_or_insert(s) != s {
                        return Err(GeometryError::BadImage {
                            what: format!("frame {}", index + batch.len()),
                            message: format!(
                                "size {}x{} differs from the first frame's {}x{}",
                                s.0,
                                s.1,
                                size.unwrap().0,
                                size.unwrap().1
                            ),
                        });
                    }
                    batch.push(f);
                }
                None => break,
            }
        }
        if batch.is_empty() {
            break;
        }
        let first = index;
        let feats: Vec<Features> = batch
            .par_iter()
            .enumerate()
            .map(|(j, f)| frame_features(f, params, masks.get(&(first + j)).map_or(&[], Vec::as_slice)))
            .collect();
        for f in feats {
            if let Some((r, kp)) = online.push_features(f) {
                reports.push(PairReport::new(index, kp, &r));
                results.push(r);
            }
            index += 1;
        }
    }
    if index == 0 {
        return Err(GeometryError::NoFrames {
            path: "input".into(),
            message: "the input produced no frames".into(),
        });
    }
    let size = size.unwrap_or((0, 0));
    Ok((chain(&results, &mut reports, canvas, params, size), reports))
}

/// Online use: push frames one at a time; each push detects the new frame's keypoints once and
/// estimates its pair with the previous frame (whose keypoints are kept).
pub struct OnlineEstimator {
    params: PairParams,
    prev: Option<Features>,
}

impl OnlineEstimator {
    /// A new estimator without a previous frame.
    pub fn new(params: PairParams) -> Self {
        Self { params, prev: None }
    }

    /// Adds a frame; returns the pair result H(new → previous), or `None` for the first frame.
    pub fn push(&mut self, frame: &GreyImage) -> Option<PairResult> {
        let f = frame_features(frame, &self.params, &[]);
        self.push_features(f).map(|(r, _)| r)
    }

    /// Adds a frame whose keypoints inside `masks` are dropped, and returns its homography into
    /// the previous frame and whether it was estimated: the identity and `false` for the first
    /// frame and where the pair estimate fails (the step of online egomotion).
    pub fn step_masked(&mut self, frame: &GreyImage, masks: &[MaskBox]) -> (Homography, bool) {
        let f = frame_features(frame, &self.params, masks);
        match self.push_features(f) {
            Some((r, _)) if r.ok => (r.h, true),
            _ => (IDENTITY, false),
        }
    }

    /// Adds precomputed features; returns the pair result and the new frame's keypoint count.
    pub fn push_features(&mut self, f: Features) -> Option<(PairResult, usize)> {
        let out = self.prev.as_ref().map(|p| (estimate_pair(p, &f, &self.params), f.len()));
        self.prev = Some(f);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 160×120 frame with enough texture for SIFT.
    fn blobs() -> GreyImage {
        let scene = crate::synthetic::BlobScene {
            blobs: 120,
            r_min: 1.5,
            r_span: 6.0,
            amplitude: 80.0,
            base: 110.0,
            ramp: 0.0,
            seed: 11,
        };
        scene.render(160, 120)
    }

    #[test]
    fn degenerate_clips() {
        let p = PairParams::default();
        let (h, r) = clip_homographies(&[], CanvasChoice::First, &p);
        assert!(h.is_empty() && r.is_empty());
        let one = GreyImage::filled(64, 48, 10.0);
        let (h, r) = clip_homographies(std::slice::from_ref(&one), CanvasChoice::Last, &p);
        assert_eq!((h, r.len()), (vec![IDENTITY], 0));
        let (h, r) = clip_homographies(&[one.clone(), one.clone(), one.clone()], CanvasChoice::First, &p);
        assert_eq!(h, vec![IDENTITY; 3]);
        assert!(r.iter().all(|r| !r.ok && r.failure == Some(PairFailure::TooFewKeypoints)));
        assert!(clip_homographies_stream(std::iter::empty(), CanvasChoice::First, &p).is_err());
        let mixed = vec![Ok(one.clone()), Ok(GreyImage::filled(30, 30, 0.0))];
        let e = clip_homographies_stream(mixed.into_iter(), CanvasChoice::First, &p).unwrap_err().to_string();
        assert!(e.contains("frame 1"), "{e}");
        let (h, r) =
            clip_homographies_stream(vec![Ok(one.clone()), Ok(one)].into_iter(), CanvasChoice::First, &p)
                .unwrap();
        assert_eq!((h.len(), r.len(), r[0].frame), (2, 1, 1));
    }

    #[test]
    fn masks_apply_to_their_frames_only() {
        let p = PairParams::default();
        let img = blobs();
        let frames = || vec![Ok(img.clone()), Ok(img.clone()), Ok(img.clone())].into_iter();
        let (_, plain) = clip_homographies_stream(frames(), CanvasChoice::First, &p).unwrap();
        let mut masks = FrameMasks::new();
        masks.insert(2, vec![crate::sift::MaskBox { x0: 0.0, y0: 0.0, x1: 160.0, y1: 120.0 }]);
        let (h, masked) = clip_homographies_stream_masked(frames(), CanvasChoice::First, &p, &masks).unwrap();
        assert_eq!(masked[0], plain[0]);
        assert!(plain[1].ok && plain[1].keypoints > 20);
        assert_eq!((masked[1].keypoints, masked[1].ok), (0, false));
        assert_eq!(h[2], h[1]); // the failed pair contributes the identity
    }

    #[test]
    fn the_online_step_is_the_identity_until_a_pair_is_estimated() {
        let img = blobs();
        let mut online = OnlineEstimator::new(PairParams::default());
        assert_eq!(online.step_masked(&img, &[]), (IDENTITY, false));
        let (h, estimated) = online.step_masked(&img, &[]);
        assert!(estimated);
        assert!(
            h.iter().flatten().zip(IDENTITY.iter().flatten()).all(|(a, b)| (a - b).abs() < 1e-3),
            "{h:?}"
        );
        // A frame masked whole has no keypoints: the identity stands in, not estimated.
        let all = MaskBox { x0: 0.0, y0: 0.0, x1: 160.0, y1: 120.0 };
        assert_eq!(online.step_masked(&img, &[all]), (IDENTITY, false));
    }
}
