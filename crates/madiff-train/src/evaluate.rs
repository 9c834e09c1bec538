//! Predicting with a trained experiment (and the baselines) and scoring the predictions on a
//! split with `madiff-eval`'s metrics.

use crate::error::{Result, TrainError};
use crate::experiment::Experiment;
use crate::prepare::{prepare, Prepared};
use crate::seeds::Seeds;
use madiff_data::{Canvas, Clip, Homography};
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
    let prepared = prepare(clips, &exp.prepare_options())?;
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
    let prepared = crate::goal::annotated(exp.goal(), prepared)?;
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
                if let Some(h) =
                    c.homographies.as_ref().and_then(|hs| hs.get(c.n_valid() - 1)).and_then(invert)
                {
                    let (w, hh) = (c.frame_size.0 as f64, c.frame_size.1 as f64);
                    c.affordance = c
                        .affordance
                        .iter()
                        .map(|p| {
                            let q = apply(&h, [p[0] as f64 * w, p[1] as f64 * hh]);
                            [(q[0] / w) as f32, (q[1] / hh) as f32]
                        })
                        .collect();
                }
            }
            c
        })
        .collect()
}

/// Maps a pixel through a homography.
pub fn apply(h: &Homography, p: [f64; 2]) -> [f64; 2] {
    let z = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [(h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / z, (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / z]
}

/// The inverse of a 3×3 matrix, `None` when singular.
pub fn invert(m: &Homography) -> Option<Homography> {
    let c = |i: usize, j: usize| {
        let (a, b) = ((i + 1) % 3, (i + 2) % 3);
        let (x, y) = ((j + 1) % 3, (j + 2) % 3);
        m[a][x] * m[b][y] - m[a][y] * m[b][x]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if det.abs() < 1e-12 || !det.is_finite() {
        return None;
    }
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_round_trips() {
        let h = [[1.1, 0.05, 12.0], [-0.02, 0.95, -7.0], [1e-4, -2e-4, 1.0]];
        let hi = invert(&h).unwrap();
        let p = apply(&hi, apply(&h, [40.0, 25.0]));
        assert!((p[0] - 40.0).abs() < 1e-9 && (p[1] - 25.0).abs() < 1e-9);
        assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
    }
}
