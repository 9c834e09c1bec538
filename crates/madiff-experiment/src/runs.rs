//! The operations on a run folder behind `madiff eval | predict | report`, as library functions
//! (the CLI only parses arguments and prints): finding its checkpoint, scoring it on a split,
//! predicting with it, and one table over several runs.

use crate::bad_clips::{prepare_checked, BadClip};
use crate::config::SamplerKind;
use crate::dataset::load_split;
use crate::error::{Result, TrainError};
use crate::experiment::Experiment;
use crate::predictions::{
    clip_prediction, predict_clips, predict_cvh, predict_prepared, score, ClipPrediction,
};
use candle_core::Device;
use madiff_data::{Clip, Format, Split};
use madiff_eval::{EvalOptions, EvalReport};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The checkpoint file a run folder (or file path) designates: `best.safetensors` when it
/// exists, else `last.safetensors`.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    for name in ["best.safetensors", "last.safetensors"] {
        let p = path.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(TrainError::input(path, "checkpoint", "no best.safetensors or last.safetensors here"))
}

/// What `madiff eval` prints and writes to `RUN/eval-<split>.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalOutput {
    /// The split evaluated.
    pub split: String,
    /// The checkpoint scored.
    pub checkpoint: String,
    /// Reports by method (`madiff` or the run's method, and the baselines).
    pub methods: BTreeMap<String, EvalReport>,
    /// Clips of the split that were not scored (`--skip-bad-clips`), with the reason.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub left_out: Vec<BadClip>,
}

/// Options of [`eval_run`].
#[derive(Debug, Clone)]
pub struct EvalRunOptions {
    /// Samples per clip.
    pub samples: usize,
    /// Sampling seed.
    pub seed: u64,
    /// Metric options (reduction, compat flags, jitter).
    pub metrics: EvalOptions,
    /// Also score CVH on the same clips.
    pub cvh: bool,
    /// Progress bar.
    pub progress: bool,
    /// Override the run's sampler.
    pub sampler: Option<SamplerKind>,
    /// Override the run's sampling gap.
    pub gap: Option<usize>,
    /// Override the run's sampling temperature.
    pub temperature: Option<f64>,
}

/// `madiff eval`: scores a checkpoint (and CVH) on one split, on `device`. Every clip that
/// cannot be used is reported in one error ([`eval_run_checked`] can leave them out instead).
pub fn eval_run(
    checkpoint: &Path,
    format: Format,
    root: &Path,
    split: Split,
    split_name: &str,
    o: &EvalRunOptions,
    device: &Device,
) -> Result<EvalOutput> {
    eval_run_checked(checkpoint, format, root, split, split_name, o, device, false)
}

/// [`eval_run`], where `skip_bad_clips` scores every method on the usable clips only and lists
/// the others in [`EvalOutput::left_out`].
#[allow(clippy::too_many_arguments)]
pub fn eval_run_checked(
    checkpoint: &Path,
    format: Format,
    root: &Path,
    split: Split,
    split_name: &str,
    o: &EvalRunOptions,
    device: &Device,
    skip_bad_clips: bool,
) -> Result<EvalOutput> {
    let file = resolve_checkpoint(checkpoint)?;
    let (mut exp, _) = Experiment::load(&file, device, false)?;
    if o.sampler.is_some() {
        exp.cfg.sampling.kind = o.sampler;
    }
    if o.gap.is_some() {
        exp.cfg.sampling.gap = o.gap;
    }
    if let Some(t) = o.temperature {
        exp.cfg.sampling.temperature = t;
    }
    exp.cfg.validate(&file)?;
    let clips = load_split(format, root, split)?;
    if clips.is_empty() {
        return Err(TrainError::input(root, split_name, "the split has no clips"));
    }
    let checked = prepare_checked(clips, &exp.prepare_options(), root, split_name, skip_bad_clips)?;
    let clips = checked.clips;
    if clips.is_empty() {
        return Err(TrainError::input(root, split_name, "no usable clip to evaluate"));
    }
    let mut methods = BTreeMap::new();
    let preds = predict_prepared(&exp, &clips, &checked.prepared, o.samples, o.seed, o.progress)?;
    methods.insert(exp.cfg.method.as_str().to_string(), score(&clips, &preds, &o.metrics)?);
    if o.cvh {
        methods.insert("cvh".to_string(), score(&clips, &predict_cvh(&clips)?, &o.metrics)?);
    }
    let out = EvalOutput {
        split: split_name.to_string(),
        checkpoint: file.display().to_string(),
        methods,
        left_out: checked.left_out,
    };
    if checkpoint.is_dir() {
        let json = serde_json::to_string_pretty(&out)
            .map_err(|e| TrainError::input_from(checkpoint, "eval", "cannot be written", e))?;
        madiff_data::write_atomic(&checkpoint.join(format!("eval-{split_name}.json")), json.as_bytes())?;
    }
    Ok(out)
}

/// `madiff report`: one markdown table over several runs' `eval-<split>.json`.
pub fn report_table(runs: &[PathBuf], split: &str) -> Result<String> {
    let mut rows = Vec::new();
    for run in runs {
        let path = run.join(format!("eval-{split}.json"));
        let text = std::fs::read_to_string(&path).map_err(|e| TrainError::io(&path, e))?;
        let out: EvalOutput = serde_json::from_str(&text)
            .map_err(|e| TrainError::input_from(&path, "json", "not an evaluation", e))?;
        let name = run.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        for (method, rep) in &out.methods {
            rows.push((format!("{name}/{method}"), rep.overall));
        }
    }
    Ok(crate::report::markdown_table(&rows))
}

/// `madiff predict`: predictions of a checkpoint for `clips` on `device`, with a PNG per clip in
/// `out`.
pub fn predict_run(
    checkpoint: &Path,
    clips: &[Clip],
    samples: usize,
    seed: u64,
    out: &Path,
    device: &Device,
) -> Result<Vec<ClipPrediction>> {
    let file = resolve_checkpoint(checkpoint)?;
    let (exp, _) = Experiment::load(&file, device, false)?;
    // A user's clip is all past: give it future slots to predict.
    let clips: Vec<Clip> =
        clips.iter().map(|c| crate::prepare::with_future_slots(c, exp.cfg.run.max_len)).collect();
    let clips = &clips[..];
    let preds = predict_clips(&exp, clips, samples, seed, false)?;
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let mut all = Vec::with_capacity(clips.len());
    for (clip, pred) in clips.iter().zip(&preds) {
        let cp = clip_prediction(clip, pred);
        crate::figures::prediction_png(&out.join(format!("{}.png", safe_name(&clip.id))), clip, &cp)?;
        all.push(cp);
    }
    let json = serde_json::to_string_pretty(&all)
        .map_err(|e| TrainError::input_from(out, "json", "cannot be written", e))?;
    madiff_data::write_atomic(&out.join("predictions.json"), json.as_bytes())?;
    Ok(all)
}

/// A clip id as a file name (anything but `[A-Za-z0-9._-]` becomes `_`).
pub fn safe_name(id: &str) -> String {
    id.chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' })
        .collect()
}
