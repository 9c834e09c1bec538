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
use madiff_eval::{EvalOptions, EvalReport, MetricSet};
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
        madiff_files::write_atomic(&checkpoint.join(format!("eval-{split_name}.json")), json.as_bytes())?;
    }
    Ok(out)
}

/// `madiff report`: the scores of several runs on `split`, as mean ± std over the runs of each
/// method (ranked by ADE, ties marked), then every run's own row.
///
/// Each entry of `runs` is a run folder with its `eval-<split>.json` (one score per method
/// the evaluation holds) or a `madiff demo` folder or its `report.json` (every seed's score of
/// every method; `split` is `test` for the seen scenes or `test_unseen`). Runs are pooled by
/// method name; `LABEL=PATH` pools under `LABEL` instead (two experiments of the same method,
/// e.g. two ablations of `madiff`, each over its seeds). The baseline `cvh` is always `cvh`.
pub fn report_table(runs: &[String], split: &str) -> Result<String> {
    let mut rows: Vec<(String, String, MetricSet)> = Vec::new();
    for entry in runs {
        let (label, path) = match entry.split_once('=') {
            Some((l, p)) if !l.is_empty() && !Path::new(entry).exists() => {
                (Some(l.to_string()), PathBuf::from(p))
            }
            _ => (None, PathBuf::from(entry)),
        };
        rows.extend(run_scores(&path, label.as_deref(), split)?);
    }
    let mut groups: Vec<(String, Vec<MetricSet>)> = Vec::new();
    for (group, _, m) in &rows {
        match groups.iter_mut().find(|(g, _)| g == group) {
            Some((_, v)) => v.push(*m),
            None => groups.push((group.clone(), vec![*m])),
        }
    }
    let per_run: Vec<(String, MetricSet)> = rows.into_iter().map(|(_, run, m)| (run, m)).collect();
    Ok(format!(
        "{}\nEvery run:\n\n{}",
        crate::report::spread_table(&groups),
        crate::report::markdown_table(&per_run)
    ))
}

/// The scores one entry of [`report_table`] gives: (group, run label, metrics) per method and
/// run.
fn run_scores(path: &Path, label: Option<&str>, split: &str) -> Result<Vec<(String, String, MetricSet)>> {
    let group = |method: &str| match label {
        Some(l) if method != "cvh" => l.to_string(),
        _ => method.to_string(),
    };
    let eval = path.join(format!("eval-{split}.json"));
    if eval.is_file() {
        let text = std::fs::read_to_string(&eval).map_err(|e| TrainError::io(&eval, e))?;
        let out: EvalOutput = serde_json::from_str(&text)
            .map_err(|e| TrainError::input_from(&eval, "json", "not an evaluation", e))?;
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        return Ok(out
            .methods
            .iter()
            .map(|(m, rep)| (group(m), format!("{name}/{m}"), rep.overall))
            .collect());
    }
    let report = if path.is_dir() { path.join("report.json") } else { path.to_path_buf() };
    if !report.is_file() {
        return Err(TrainError::input(
            path,
            "run",
            format!("neither a run folder with eval-{split}.json nor a demo folder or its report.json"),
        ));
    }
    let text = std::fs::read_to_string(&report).map_err(|e| TrainError::io(&report, e))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| TrainError::input_from(&report, "json", "not a demo report", e))?;
    let Some(per_seed) = v.get("per_seed").and_then(|p| p.as_object()) else {
        return Err(TrainError::input(&report, "per_seed", "missing: not the report.json of `madiff demo`"));
    };
    let mut out = Vec::new();
    for (seed, methods) in per_seed {
        let Some(methods) = methods.as_object() else {
            return Err(TrainError::input(&report, format!("per_seed.{seed}"), "not an object of methods"));
        };
        for (m, r) in methods {
            let set = match split {
                "test" => r,
                "test_unseen" => &r["unseen"],
                other => {
                    return Err(TrainError::input(
                        &report,
                        "split",
                        format!("a demo report has test and test_unseen scores, not {other:?}"),
                    ))
                }
            };
            let set: MetricSet = serde_json::from_value(set.clone()).map_err(|e| {
                TrainError::input_from(&report, format!("per_seed.{seed}.{m}"), "not a set of metrics", e)
            })?;
            out.push((group(m), format!("seed {seed}/{m}"), set));
        }
    }
    Ok(out)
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
    madiff_files::write_atomic(&out.join("predictions.json"), json.as_bytes())?;
    Ok(all)
}

/// A clip id as a file name (anything but `[A-Za-z0-9._-]` becomes `_`).
pub fn safe_name(id: &str) -> String {
    id.chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval_json(dir: &Path, method: &str, ade: f64) {
        std::fs::create_dir_all(dir).unwrap();
        let rep = |ade: f64| EvalReport {
            protocol: madiff_eval::Protocol::Usst,
            reduction: Default::default(),
            batch_mean: None,
            compat: Default::default(),
            n_clips: 1,
            n_samples: 1,
            n_hotspot_clips: 0,
            overall: MetricSet { ade: Some(ade), fde: Some(2.0 * ade), ..Default::default() },
            sample_std: MetricSet::default(),
            per_verb: BTreeMap::new(),
            per_clip: Vec::new(),
        };
        let out = EvalOutput {
            split: "test".into(),
            checkpoint: "x".into(),
            methods: BTreeMap::from([(method.to_string(), rep(ade)), ("cvh".to_string(), rep(0.5))]),
            left_out: Vec::new(),
        };
        std::fs::write(dir.join("eval-test.json"), serde_json::to_string(&out).unwrap()).unwrap();
    }

    #[test]
    fn runs_pool_by_method_or_label_and_show_mean_and_std() {
        let t = tempfile::tempdir().unwrap();
        let p = |n: &str| t.path().join(n).display().to_string();
        eval_json(&t.path().join("a1"), "madiff", 0.1);
        eval_json(&t.path().join("a2"), "madiff", 0.3);
        eval_json(&t.path().join("b1"), "madiff", 0.2);
        let table = report_table(&[p("a1"), p("a2")], "test").unwrap();
        assert!(table.contains("| 1 | madiff | 2 | 0.2000 ± 0.1414 | 0.4000 ± 0.2828 |"), "{table}");
        assert!(table.contains("| 2 | cvh | 2 | 0.5000 ± 0.0000 |"), "{table}");
        assert!(table.contains("| a2/madiff | 0.3000 |"), "{table}");
        // Labels keep two experiments of the same method apart; they tie within the spread.
        let table = report_table(
            &[format!("mdss={}", p("a1")), format!("mdss={}", p("a2")), format!("v1={}", p("b1"))],
            "test",
        )
        .unwrap();
        assert!(table.contains("| 1 | mdss | 2 | 0.2000 ± 0.1414 |"), "{table}");
        assert!(table.contains("| 1 | v1 | 1 | 0.2000 ± 0.0000 |"), "{table}");
        assert!(table.contains("| 3 | cvh | 3 |"), "{table}");
    }

    #[test]
    fn a_folder_without_scores_or_a_report_without_seeds_is_refused_by_name() {
        let t = tempfile::tempdir().unwrap();
        let e = report_table(&[t.path().display().to_string()], "test").unwrap_err().to_string();
        assert!(e.contains("eval-test.json") && e.contains(&t.path().display().to_string()), "{e}");
        let f = t.path().join("report.json");
        std::fs::write(&f, r#"{"methods": {}}"#).unwrap();
        let e = report_table(&[f.display().to_string()], "test").unwrap_err().to_string();
        assert!(e.contains("per_seed") && e.contains("report.json"), "{e}");
        std::fs::write(&f, r#"{"per_seed": {"1": {"madiff": {"ADE": 0.1, "unseen": {"ADE": 0.2}}}}}"#)
            .unwrap();
        let table = report_table(&[f.display().to_string()], "test_unseen").unwrap();
        assert!(table.contains("| 1 | madiff | 1 | 0.2000 ± 0.0000 |"), "{table}");
        let e = report_table(&[f.display().to_string()], "val").unwrap_err().to_string();
        assert!(e.contains("\"val\""), "{e}");
    }
}
