//! `madiff.train`, `madiff.evaluate` and `madiff.synth`: the operations behind `madiff train`,
//! `madiff eval` and `madiff synth`, with the CLI's argument rules; results as JSON text (what
//! the CLI prints with `--json`).

use crate::error::{BindError, Result};
use crate::metrics::eval_options;
use madiff_experiment::dataset::{parse_format, parse_split};
use madiff_experiment::runs::{self, EvalRunOptions};
use madiff_train::commands;
use std::path::Path;

/// `madiff train --config --data --format --out [--resume] --device`: the run's summary.
pub fn train(
    config: &Path,
    data: &Path,
    format: &str,
    out: &Path,
    resume: bool,
    progress: bool,
    device: &str,
) -> Result<String> {
    let format = parse_format(format, data)?;
    let device = madiff_model::parse_device(device)?;
    let s = commands::train_run(config, format, data, out, resume, progress, &device)?;
    json(&s)
}

/// The options of `madiff eval`.
#[derive(Debug, Clone)]
pub struct EvalArgs {
    /// `--split`.
    pub split: String,
    /// `--format`.
    pub format: String,
    /// `--samples`.
    pub samples: usize,
    /// `--best-of-k`.
    pub best_of_k: bool,
    /// `--compat` (repeatable).
    pub compat: Vec<String>,
    /// `--seed`.
    pub seed: u64,
    /// `--sampler`.
    pub sampler: Option<String>,
    /// `--gap`.
    pub gap: Option<usize>,
    /// `--temperature`.
    pub temperature: Option<f64>,
    /// `--device`.
    pub device: String,
    /// A progress bar (off with `--json`).
    pub progress: bool,
}

/// `madiff eval --checkpoint --data …`: the report (and `RUN/eval-<split>.json` for a run folder).
pub fn evaluate(checkpoint: &Path, data: &Path, a: &EvalArgs) -> Result<String> {
    let format = parse_format(&a.format, data)?;
    let split = parse_split(&a.split, data)?;
    let metrics = eval_options(if a.best_of_k { "best_of_k" } else { "mean" }, &a.compat)?;
    let sampler = a
        .sampler
        .as_deref()
        .map(str::parse)
        .transpose()
        .map_err(|e: String| BindError::input("sampler", e))?;
    let o = EvalRunOptions {
        samples: a.samples,
        seed: a.seed,
        metrics,
        cvh: true,
        progress: a.progress,
        sampler,
        gap: a.gap,
        temperature: a.temperature,
    };
    let device = madiff_model::parse_device(&a.device)?;
    let out = runs::eval_run(checkpoint, format, data, split, &a.split, &o, &device)?;
    json(&out)
}

/// `madiff synth --out --clips --seed --size --fps --frames --split-mix [--photos]`: the
/// number of clips written.
pub fn synth(out: &Path, cfg: madiff_synth::SynthConfig) -> Result<usize> {
    if let Some(p) = &cfg.photo_dir {
        if !p.is_dir() {
            return Err(BindError::input("photos", format!("{}: not a folder", p.display())));
        }
    }
    cfg.validate()?;
    Ok(madiff_synth::write_dataset(out, &cfg)?.clips.len())
}

fn json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| {
        BindError::new(crate::error::ErrorKind::Internal, format!("result not serialisable: {e}"))
    })
}
