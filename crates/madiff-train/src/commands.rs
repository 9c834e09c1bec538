//! The experiment-level operations behind `madiff train | eval | predict | report`, as library
//! functions (the CLI only parses arguments and prints).

use crate::bad_clips::{prepare_checked, BadClip};
use crate::config::{SamplerKind, TrainConfig};
use crate::dataset::load_split;
use crate::error::{Result, TrainError};
use crate::evaluate::{clip_prediction, predict_clips, predict_cvh, predict_prepared, score, ClipPrediction};
use crate::experiment::Experiment;
use crate::trainer::{train, TrainOptions, TrainSummary};
use candle_core::Device;
use madiff_data::{Clip, Format, Split};
use madiff_eval::{EvalOptions, EvalReport};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `madiff train`: trains the experiment of `config` on `root`'s train split, validating on its
/// val split, into the run folder `out`, on `device`. Every clip that cannot be used is
/// reported in one error ([`train_run_checked`] can leave them out instead).
pub fn train_run(
    config: &Path,
    format: Format,
    root: &Path,
    out: &Path,
    resume: bool,
    progress: bool,
    device: &Device,
) -> Result<TrainSummary> {
    train_run_checked(config, format, root, out, resume, progress, device, false, None).map(|(s, _)| s)
}

/// [`train_run`], where `skip_bad_clips` trains and validates on the usable clips only; returns
/// the clips left out (train split first, then val) with the summary. Without it, the clips
/// that cannot be used (homographies not invertible, non-finite waypoints, missing frames …)
/// are all named in one error before anything is written. `init` starts the run from a
/// checkpoint's weights ([`Experiment::init_from`]) instead of the seeded initialisation; it
/// cannot be combined with `resume`.
#[allow(clippy::too_many_arguments)]
pub fn train_run_checked(
    config: &Path,
    format: Format,
    root: &Path,
    out: &Path,
    resume: bool,
    progress: bool,
    device: &Device,
    skip_bad_clips: bool,
    init: Option<&Path>,
) -> Result<(TrainSummary, Vec<BadClip>)> {
    let cfg = TrainConfig::load(config)?;
    let mut exp = Experiment::new(&cfg, device, true)?;
    if let Some(init) = init {
        if resume {
            return Err(TrainError::input(init, "init", "a resumed run continues from its own weights"));
        }
        exp.init_from(&resolve_checkpoint(init)?)?;
    }
    let train_clips = load_split(format, root, Split::Train)?;
    let val_clips = load_split(format, root, Split::Val).unwrap_or_default();
    let opts = exp.prepare_options();
    // Both splits are checked before either error is raised, so one run names every bad clip.
    let train_c = prepare_checked(train_clips, &opts, root, "train", skip_bad_clips);
    let val_c = prepare_checked(val_clips, &opts, root, "val", skip_bad_clips);
    let (train_c, val_c) = match (train_c, val_c) {
        (Ok(t), Ok(v)) => (t, v),
        (Err(TrainError::Input { path, msg: a, .. }), Err(TrainError::Input { msg: b, .. })) => {
            return Err(TrainError::input(path, "train and val", format!("train: {a}\nval: {b}")));
        }
        (Err(e), _) | (_, Err(e)) => return Err(e),
    };
    if train_c.clips.is_empty() {
        return Err(TrainError::input(root, "train", "no usable clip to train on"));
    }
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let text = std::fs::read(config).map_err(|e| TrainError::io(config, e))?;
    madiff_data::write_atomic(&out.join("config.toml"), &text)?;
    let frame_size = train_c.clips.first().map_or((960, 540), |c| c.frame_size);
    let summary = train(
        &mut exp,
        &train_c.prepared,
        &val_c.prepared,
        out,
        &TrainOptions { resume, progress, stop_after: None, frame_size },
    )?;
    let mut left_out = train_c.left_out;
    left_out.extend(val_c.left_out);
    Ok((summary, left_out))
}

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
