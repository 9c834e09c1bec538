//! Predicting with a trained experiment (and the baselines) and scoring the predictions on a
//! split with `madiff-eval`'s metrics.

use crate::error::{Result, TrainError};
use crate::experiment::Experiment;
use crate::prepare::{prepare_clips, Prepared};
use crate::seeds::Seeds;
use madiff_data::{Canvas, Clip};
use madiff_eval::{EvalOptions, EvalReport, Prediction, Protocol};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Predictions of one clip, as `madiff predict` writes them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClipPrediction {
    /// The clip's id.
    pub id: String,
    /// Observed waypoints (normalised).
    pub past: Vec<[f32; 2]>,
    /// Every sample's future waypoints (normalised).
    pub samples: Vec<Vec<[f32; 2]>>,
    /// Their waypoint-wise mean.
    pub mean: Vec<[f32; 2]>,
    /// The true future, when known.
    pub truth: Option<Vec<[f32; 2]>>,
}

/// Packs a clip's prediction for output.
pub fn clip_prediction(clip: &Clip, pred: &Prediction) -> ClipPrediction {
    let known = clip.future_valid().iter().any(|&v| v);
    ClipPrediction {
        id: clip.id.clone(),
        past: clip.past().to_vec(),
        samples: pred.samples.clone(),
        mean: pred.mean(),
        truth: known.then(|| clip.future().to_vec()),
    }
}

/// Predictions of `exp` for every clip: `k` samples each (1 for deterministic methods).
pub fn predict_clips(
    exp: &Experiment,
    clips: &[Clip],
    k: usize,
    seed: u64,
    progress: bool,
) -> Result<Vec<Prediction>> {
    let prepared = prepare_clips(clips, &exp.prepare_options())?;
    predict_prepared(exp, clips, &prepared, k, seed, progress)
}

/// [`predict_clips`] on clips already prepared for `exp` (annotated by its goal detector here,
/// when it has one). Batch `i` samples with seed `i` of the `sample` stream of `seed`.
pub fn predict_prepared(
    exp: &Experiment,
    clips: &[Clip],
    prepared: &[Prepared],
    k: usize,
    seed: u64,
    progress: bool,
) -> Result<Vec<Prediction>> {
    let prepared = exp.annotated(prepared)?;
    let bar = crate::progress::bar(prepared.len() as u64, progress, "{bar:30} {pos}/{len} clips {per_sec}");
    let seeds = Seeds::new(seed);
    let mut out = Vec::with_capacity(prepared.len());
    // Batches of a fixed size with a seed per batch: results do not depend on thread timing.
    for (bi, chunk) in prepared.chunks(64).enumerate() {
        let items: Vec<&Prepared> = chunk.iter().collect();
        let size = clips.get(chunk[0].index).map_or((960, 540), |c| c.frame_size);
        let preds = exp.predict(&items, k, seeds.indexed("sample", bi as u64), size)?;
        out.extend(preds.into_iter().map(|samples| Prediction { samples }));
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    Ok(out)
}

/// Constant-velocity predictions (madiff-eval's CVH) for every clip.
pub fn predict_cvh(clips: &[Clip]) -> Result<Vec<Prediction>> {
    clips
        .iter()
        .map(|c| {
            madiff_eval::cvh(c)
                .map(Prediction::single)
                .map_err(|e| TrainError::input(Path::new(&c.id), "cvh", e.to_string()))
        })
        .collect()
}

/// Scores predictions with the protocol the clips imply (EK for a last-frame canvas, USST
/// otherwise).
pub fn score(clips: &[Clip], preds: &[Prediction], opts: &EvalOptions) -> Result<EvalReport> {
    let protocol = clips.first().map_or(Protocol::Usst, Protocol::for_clip);
    let clips = hotspot_frames(clips);
    madiff_eval::evaluate(&clips, preds, protocol, opts)
        .map_err(|e| TrainError::input(Path::new("<predictions>"), "evaluate", e.to_string()))
}

/// Clips whose waypoints are per-frame local pixels (EgoPAT3D-DT layout) but whose contact
/// points are given in the first frame (the synthetic world's manifest): the contact points are
/// moved into the clip's last frame with the inverse of that frame's homography, so that they
/// sit in the frame where the hand touches the object, like the predicted final waypoints.
pub fn hotspot_frames(clips: &[Clip]) -> Vec<Clip> {
    clips
        .iter()
        .map(|c| {
            let mut c = c.clone();
            if c.canvas == Canvas::Local && !c.affordance.is_empty() {
                if let Some(h) = c
                    .homographies
                    .as_ref()
                    .and_then(|hs| hs.get(c.n_valid() - 1))
                    .and_then(madiff_linalg::homography::invert)
                {
                    let (w, hh) = (c.frame_size.0 as f64, c.frame_size.1 as f64);
                    c.affordance = c
                        .affordance
                        .iter()
                        .map(|p| {
                            match madiff_linalg::homography::apply(&h, [p[0] as f64 * w, p[1] as f64 * hh]) {
                                Some(q) => [(q[0] / w) as f32, (q[1] / hh) as f32],
                                // A contact point mapped to infinity lies in no frame: NaN is
                                // scored as a point outside every map.
                                None => [f32::NAN, f32::NAN],
                            }
                        })
                        .collect();
                }
            }
            c
        })
        .collect()
}
