//! The detector stage of a run: fit (or load) → measure → write `goal.json` and
//! `goal.safetensors` (annotating the prepared clips is `madiff_experiment::goal::annotate`).

use super::training::{goal_error, train_chosen};
use candle_core::Tensor;
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::goal::GoalDetector;
use madiff_experiment::prepare::Prepared;
use madiff_experiment::seeds::Seeds;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// What the detector stage of a run reports (`RUN/goal.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GoalReport {
    /// Where the weights came from: `trained` or the `features.goal.weights` file.
    pub source: String,
    /// Mean loss of each training epoch of the chosen candidate (empty when loaded).
    pub losses: Vec<f64>,
    /// With several candidates: each one's validation error after its probe epochs.
    #[serde(default)]
    pub candidate_errors: Vec<f64>,
    /// The candidate that trained on (0: the run's own initialisation).
    #[serde(default)]
    pub chosen_candidate: usize,
    /// Mean distance of located to true goals on the training clips (centred frame units).
    pub train_error: f64,
    /// The same on the validation clips.
    pub val_error: f64,
    /// The validation distance of always answering the mean validation goal.
    pub val_mean_goal_error: f64,
    /// Seconds spent.
    pub seconds: f64,
}

/// Metadata key of the detector settings inside `goal.safetensors`.
pub const GOAL_CONFIG_KEY: &str = "madiff_goal_detector";

/// Fits `det`: loads its weights from `features.goal.weights` when set, else trains it on
/// `train` (candidates judged on `val`, random streams from `seeds`); then measures it on
/// `train` and `val` and writes `dir/goal.json` and `dir/goal.safetensors` (the weights alone,
/// for `features.goal.weights` of other runs).
pub fn fit(
    det: &GoalDetector,
    seeds: Seeds,
    train: &[Prepared],
    val: &[Prepared],
    dir: &Path,
    progress: bool,
) -> Result<GoalReport> {
    let cfg = det.config();
    let t0 = std::time::Instant::now();
    let train_refs: Vec<&Prepared> = train.iter().collect();
    let val_refs: Vec<&Prepared> = val.iter().collect();
    let (mut candidate_errors, mut chosen_candidate) = (Vec::new(), 0);
    let (source, losses) = match &cfg.weights {
        Some(path) => {
            load_weights(det, Path::new(path))?;
            (path.clone(), Vec::new())
        }
        None => {
            let epochs = cfg.epochs + cfg.candidates.saturating_sub(1) * cfg.probe_epochs;
            let bar = madiff_experiment::progress::bar(
                epochs as u64,
                progress,
                "{bar:30} {pos}/{len} goal detector epochs {msg}",
            );
            let on_epoch = |epoch: usize, loss: f64| {
                tracing::info!(epoch, loss, "goal detector epoch done");
                bar.set_message(format!("loss {loss:.3}"));
                bar.inc(1);
            };
            let (losses, probes, chosen) = train_chosen(det, &train_refs, &val_refs, seeds, on_epoch)?;
            bar.finish_and_clear();
            candidate_errors = probes;
            chosen_candidate = chosen;
            ("trained".to_string(), losses)
        }
    };
    let (train_error, _) = goal_error(det, &train_refs)?;
    let (val_error, val_mean_goal_error) = goal_error(det, &val_refs)?;
    let report = GoalReport {
        source,
        losses,
        candidate_errors,
        chosen_candidate,
        train_error,
        val_error,
        val_mean_goal_error,
        seconds: t0.elapsed().as_secs_f64(),
    };
    tracing::info!(train_error, val_error, val_mean_goal_error, "goal detector ready");
    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    save_weights(det, &dir.join("goal.safetensors"))?;
    let json = serde_json::to_vec_pretty(&report)
        .map_err(|e| TrainError::input_from(dir, "goal.json", "cannot be written", e))?;
    madiff_files::write_atomic(&dir.join("goal.json"), &json)?;
    Ok(report)
}

/// Writes the detector's weights and settings to `path` (`goal.safetensors`).
pub fn save_weights(det: &GoalDetector, path: &Path) -> Result<()> {
    let settings = serde_json::to_string(det.config())
        .map_err(|e| TrainError::input_from(path, GOAL_CONFIG_KEY, "cannot be written", e))?;
    madiff_experiment::state_file::write_tensors(path, &det.store().tensors(), &[(GOAL_CONFIG_KEY, settings)])
}

/// Loads weights written by [`save_weights`] into `det`.
pub fn load_weights(det: &GoalDetector, path: &Path) -> Result<()> {
    let (tensors, meta) = madiff_experiment::state_file::read_tensors(path, det.store().device())?;
    if !meta.contains_key(GOAL_CONFIG_KEY) {
        return Err(TrainError::input(
            path,
            GOAL_CONFIG_KEY,
            "missing: not a goal.safetensors written by `madiff train`",
        ));
    }
    let map: HashMap<String, Tensor> = tensors.into_iter().collect();
    det.load(&map, path)
}
