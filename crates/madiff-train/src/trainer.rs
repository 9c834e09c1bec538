//! The training loop: seeded epochs of shuffled batches, fused AdamW with the official
//! per-group decay, the loss-aware timestep sampler, per-epoch metrics and loss curve,
//! validation with the best checkpoint kept, atomic checkpoints and exact resumption.
//!
//! Run folder: `last.safetensors` (parameters + config), `state.safetensors` (optimiser
//! moments, sampler history, epoch, and the parameters' moving average when `optim.ema_decay`
//! is set), `best.safetensors` (the averaged weights with EMA), `metrics.jsonl`, `loss.png`.
//! Everything random is a function of (seed, epoch, step), and the sampler's history is saved,
//! so a resumed run computes exactly what the uninterrupted run computes.

use crate::augment;
use crate::ema::Ema;
use crate::error::{Result, TrainError};
use crate::experiment::Experiment;
use crate::lr::learning_rate;
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::diffusion::{LossAwareSampler, TimestepDraw};
use madiff_model::optim::{AdamW, AdamWConfig, AdamWState};
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// Epoch, 1-based.
    pub epoch: usize,
    /// Global steps done at the end of the epoch.
    pub step: usize,
    /// Mean training loss of the epoch.
    pub loss: f64,
    /// Learning rate of the epoch's last step.
    pub lr: f64,
    /// Training clips per second (wall clock, this epoch).
    pub clips_per_second: f64,
    /// Validation ADE (normalised), when validated this epoch.
    pub val_ade: Option<f64>,
    /// Validation FDE (normalised), when validated this epoch.
    pub val_fde: Option<f64>,
}

/// What a finished run reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Every epoch's metrics (including those before a resume).
    pub epochs: Vec<EpochMetrics>,
    /// Best validation ADE and its epoch.
    pub best: Option<(f64, usize)>,
    /// Mean training throughput over the epochs this process ran.
    pub clips_per_second: f64,
    /// The final parameters' checkpoint.
    pub last: PathBuf,
}

/// Options of [`train`] that are not part of the experiment.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Continue from `out/last.safetensors` + `out/state.safetensors`.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Stop after this epoch (for tests of resumption); `None` = the configured epochs.
    pub stop_after: Option<usize>,
    /// Validation clips' frame size (for CDC rounding); the training clips' otherwise.
    pub frame_size: (u32, u32),
}

/// Paths inside a run folder.
pub struct RunFiles {
    /// The folder.
    pub dir: PathBuf,
}

impl RunFiles {
    /// `dir/last.safetensors`.
    pub fn last(&self) -> PathBuf {
        self.dir.join("last.safetensors")
    }
    /// `dir/state.safetensors`.
    pub fn state(&self) -> PathBuf {
        self.dir.join("state.safetensors")
    }
    /// `dir/best.safetensors`.
    pub fn best(&self) -> PathBuf {
        self.dir.join("best.safetensors")
    }
    /// `dir/metrics.jsonl`.
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.jsonl")
    }
    /// `dir/loss.png`.
    pub fn loss_png(&self) -> PathBuf {
        self.dir.join("loss.png")
    }
}

/// Noise seed of global step `step`.
fn step_seed(seed: u64, step: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (step as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9) ^ 0x5EED
}

/// Trains `exp` on `train`, validating on `val` (prepared clips and their ground truth), writing
/// the run folder `out`.
pub fn train(
    exp: &mut Experiment,
    train: &[Prepared],
    val: &[Prepared],
    out: &Path,
    opts: &TrainOptions,
) -> Result<TrainSummary> {
    if train.is_empty() {
        return Err(TrainError::input(out, "train", "no training clips"));
    }
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let files = RunFiles { dir: out.to_path_buf() };
    let cfg = exp.cfg.clone();
    let o = &cfg.optim;
    let bs = o.batch_size.min(train.len());
    let steps_per_epoch = train.len().div_ceil(bs);
    let total_steps = steps_per_epoch * o.epochs;
    // The goal detector trains first, on its own; the model's optimiser leaves it frozen. A
    // resumed run takes it from the checkpoint.
    if !opts.resume {
        crate::goal::fit(exp, train, val, out, opts.progress)?;
    }
    let mut opt = AdamW::new(
        exp.store
            .vars()
            .into_iter()
            .filter(|(n, _)| !n.starts_with(crate::goal::GOAL_SCOPE))
            .map(|(n, v)| {
                let wd = if n.starts_with("model_denoise.") { 0.0 } else { o.weight_decay };
                (n, v, wd)
            })
            .collect(),
        AdamWConfig { lr: o.lr, ..Default::default() },
    );
    let mut sampler = if cfg.sampling.train_on_grid {
        let grid = exp.schedule.skipped_timesteps(cfg.sampling_gap());
        LossAwareSampler::on_support(grid, cfg.seed ^ 0x7157)
    } else {
        LossAwareSampler::new(exp.schedule.betas.len(), cfg.seed ^ 0x7157)
    };
    let mut history: Vec<EpochMetrics> = Vec::new();
    let mut best: Option<(f64, usize)> = None;
    let mut start_epoch = 0;
    let mut ema = if o.ema_decay > 0.0 { Some(Ema::new(o.ema_decay, &exp.store)?) } else { None };
    if opts.resume {
        let (epoch, st, smp, b, saved_ema) = load_state(&files.state())?;
        let (loaded, meta) = Experiment::load(&files.last(), &Device::Cpu, false)?;
        if meta.get("epoch").map(String::as_str) != Some(epoch.to_string().as_str()) {
            return Err(TrainError::input(
                files.last(),
                "epoch",
                "does not match state.safetensors (interrupted write?)",
            ));
        }
        if loaded.cfg != cfg {
            return Err(TrainError::input(
                files.last(),
                "config",
                "the run was started with another configuration",
            ));
        }
        let map: HashMap<String, Tensor> = loaded.store.tensors().into_iter().collect();
        exp.store.load(&map, &files.last())?;
        opt.load_state(st)?;
        if let Some(e) = ema.as_mut() {
            let (updates, shadow) = saved_ema.ok_or_else(|| {
                TrainError::input(
                    files.state(),
                    "ema",
                    "the config sets optim.ema_decay, the state has no average",
                )
            })?;
            let expected: Vec<(String, Vec<usize>)> = exp.store.expected();
            if shadow.len() != expected.len()
                || shadow
                    .iter()
                    .zip(&expected)
                    .any(|((n, v), (en, es))| n != en || v.len() != es.iter().product::<usize>())
            {
                return Err(TrainError::input(files.state(), "ema", "does not list the model's parameters"));
            }
            *e = Ema::from_parts(o.ema_decay, updates, shadow);
        }
        sampler = smp;
        best = b;
        start_epoch = epoch;
        history = read_metrics(&files.metrics())?.into_iter().filter(|m| m.epoch <= epoch).collect();
        write_metrics(&files.metrics(), &history)?;
        tracing::info!(epoch, "resumed from {}", files.last().display());
    }
    let last_epoch = opts.stop_after.unwrap_or(o.epochs).min(o.epochs);
    let bar =
        progress_bar(opts.progress, ((last_epoch.saturating_sub(start_epoch)) * steps_per_epoch) as u64);
    let (mut clips_done, mut secs) = (0usize, 0f64);
    let augmenting = cfg.augment.flip || cfg.augment.shift > 0.0;
    let prep = exp.prepare_options();
    for epoch in start_epoch..last_epoch {
        let t0 = Instant::now();
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(
            cfg.seed ^ (epoch as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
        ));
        let mut sum = 0.0;
        let mut lr = o.lr;
        for (k, chunk) in order.chunks(bs).enumerate() {
            let step = epoch * steps_per_epoch + k;
            lr = learning_rate(o, step, total_steps);
            opt.set_lr(lr);
            let moved: Vec<Prepared>;
            let items: Vec<&Prepared> = if augmenting {
                let ds =
                    augment::draws(&cfg.augment, step_seed(cfg.seed, step), chunk.len(), prep.image_size);
                moved = chunk.iter().zip(&ds).map(|(&i, d)| augment::apply(&train[i], d, &prep)).collect();
                moved.iter().collect()
            } else {
                chunk.iter().map(|&i| &train[i]).collect()
            };
            let draw: TimestepDraw = sampler.sample(items.len());
            let l = exp.loss(&items, &draw, step_seed(cfg.seed, step))?;
            let v = l.loss.to_scalar::<f32>()? as f64;
            // The first epoch's mean loss (kept across a resume) sets the divergence limit.
            let limit = history.first().map(|m| m.loss * cfg.run.divergence_factor);
            if !v.is_finite() || limit.is_some_and(|lim| v > lim) {
                return Err(TrainError::Diverged {
                    epoch: epoch + 1,
                    step,
                    msg: format!("loss {v}"),
                    last_good: if files.last().exists() {
                        files.last().display().to_string()
                    } else {
                        "(none yet)".into()
                    },
                });
            }
            opt.step(&l.loss.backward()?)?;
            if let Some(e) = ema.as_mut() {
                e.update(&exp.store)?;
            }
            if !l.totals.is_empty() {
                sampler.update(&draw.t, &l.totals);
            }
            sum += v;
            bar.set_message(format!("epoch {} loss {v:.4}", epoch + 1));
            bar.inc(1);
        }
        let dt = t0.elapsed().as_secs_f64();
        clips_done += train.len();
        secs += dt;
        let epoch1 = epoch + 1;
        let mut m = EpochMetrics {
            epoch: epoch1,
            step: (epoch + 1) * steps_per_epoch,
            loss: sum / steps_per_epoch as f64,
            lr,
            clips_per_second: train.len() as f64 / dt,
            val_ade: None,
            val_fde: None,
        };
        let validate = cfg.run.validate_every > 0
            && !val.is_empty()
            && (epoch1 % cfg.run.validate_every == 0 || epoch1 == o.epochs);
        if validate {
            let mut check = || -> Result<()> {
                let (ade, fde) = validate_ade(exp, val, opts.frame_size)?;
                m.val_ade = Some(ade);
                m.val_fde = Some(fde);
                if best.is_none_or(|(b, _)| ade < b) {
                    best = Some((ade, epoch1));
                    exp.save(&files.best(), &meta(epoch1))?;
                }
                Ok(())
            };
            match &ema {
                Some(e) => e.with_averaged(&exp.store, check)?,
                None => check()?,
            }
        }
        tracing::info!(epoch = epoch1, loss = m.loss, val_ade = ?m.val_ade, "epoch done");
        history.push(m);
        write_metrics(&files.metrics(), &history)?;
        plot_losses(&files.loss_png(), &history)?;
        if epoch1 % cfg.run.checkpoint_every.max(1) == 0 || epoch1 == last_epoch {
            save_state(&files.state(), epoch1, &opt.state(), &sampler, best, ema.as_ref())?;
            exp.save(&files.last(), &meta(epoch1))?;
        }
    }
    bar.finish_and_clear();
    Ok(TrainSummary {
        epochs: history,
        best,
        clips_per_second: if secs > 0.0 { clips_done as f64 / secs } else { 0.0 },
        last: files.last(),
    })
}

fn meta(epoch: usize) -> BTreeMap<String, String> {
    BTreeMap::from([("epoch".to_string(), epoch.to_string())])
}

fn progress_bar(show: bool, len: u64) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {per_sec} {msg}") {
        bar.set_style(style);
    }
    bar
}

/// ADE and FDE (normalised, per clip then averaged; one sample: the USST/MADiff formulas of
/// `madiff-eval`) on prepared validation clips.
fn validate_ade(exp: &Experiment, val: &[Prepared], frame_size: (u32, u32)) -> Result<(f64, f64)> {
    let (mut ade, mut fde) = (0.0, 0.0);
    for chunk in val.chunks(64) {
        let items: Vec<&Prepared> = chunk.iter().collect();
        let preds = exp.predict(&items, 1, exp.cfg.seed ^ 0x0A11, frame_size)?;
        for (p, pr) in items.iter().zip(&preds) {
            let gt: Vec<[f64; 2]> = (p.n_obs..p.n_valid)
                .map(|t| [(p.traj[t * 2] + p.origin[0]) as f64, (p.traj[t * 2 + 1] + p.origin[1]) as f64])
                .collect();
            let pred: Vec<[f64; 2]> = pr[0].iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
            let (a, f) = madiff_eval::displacement::usst_errors(&pred, &gt);
            ade += a;
            fde += f;
        }
    }
    Ok((ade / val.len() as f64, fde / val.len() as f64))
}

fn save_state(
    path: &Path,
    epoch: usize,
    st: &AdamWState,
    sampler: &LossAwareSampler,
    best: Option<(f64, usize)>,
    ema: Option<&Ema>,
) -> Result<()> {
    let mut tensors: Vec<(String, &[f32])> = Vec::with_capacity(st.moments.len() * 3);
    for (name, m, v) in &st.moments {
        tensors.push((format!("m.{name}"), m));
        tensors.push((format!("v.{name}"), v));
    }
    let ema_updates = ema.map(|e| {
        let (updates, shadow) = e.parts();
        for (name, s) in shadow {
            tensors.push((format!("ema.{name}"), s));
        }
        updates
    });
    let info = serde_json::json!({"epoch": epoch, "step": st.step, "sampler": sampler, "best": best,
        "ema_updates": ema_updates});
    crate::state_file::write(path, &tensors, &[("train_state", info.to_string())])
}

/// A saved moving average: (updates, (name, values) sorted by name).
type SavedEma = (u64, Vec<(String, Vec<f32>)>);
type LoadedState = (usize, AdamWState, LossAwareSampler, Option<(f64, usize)>, Option<SavedEma>);

fn load_state(path: &Path) -> Result<LoadedState> {
    let (tensors, meta) = crate::state_file::read(path)?;
    let info =
        meta.get("train_state").ok_or_else(|| TrainError::input(path, "train_state", "missing metadata"))?;
    let info: serde_json::Value =
        serde_json::from_str(info).map_err(|e| TrainError::input(path, "train_state", e.to_string()))?;
    let epoch = info["epoch"]
        .as_u64()
        .ok_or_else(|| TrainError::input(path, "train_state.epoch", "missing"))? as usize;
    let step = info["step"].as_u64().ok_or_else(|| TrainError::input(path, "train_state.step", "missing"))?;
    let sampler: LossAwareSampler = serde_json::from_value(info["sampler"].clone())
        .map_err(|e| TrainError::input(path, "train_state.sampler", e.to_string()))?;
    let best: Option<(f64, usize)> = serde_json::from_value(info["best"].clone()).unwrap_or(None);
    let mut by_name: BTreeMap<String, (Option<Vec<f32>>, Option<Vec<f32>>)> = BTreeMap::new();
    let mut shadow: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    for (name, values) in tensors {
        if let Some(n) = name.strip_prefix("ema.") {
            shadow.insert(n.to_string(), values);
        } else if let Some(n) = name.strip_prefix("m.") {
            by_name.entry(n.to_string()).or_default().0 = Some(values);
        } else if let Some(n) = name.strip_prefix("v.") {
            by_name.entry(n.to_string()).or_default().1 = Some(values);
        }
    }
    let moments = by_name
        .into_iter()
        .map(|(n, (m, v))| match (m, v) {
            (Some(m), Some(v)) => Ok((n, m, v)),
            _ => Err(TrainError::input(path, &n, "first or second moment missing")),
        })
        .collect::<Result<Vec<_>>>()?;
    let ema = info["ema_updates"].as_u64().map(|u| (u, shadow.into_iter().collect()));
    Ok((epoch, AdamWState { step, moments }, sampler, best, ema))
}

/// Reads `metrics.jsonl` (missing file: empty).
pub fn read_metrics(path: &Path) -> Result<Vec<EpochMetrics>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| TrainError::input(path, format!("line {}", i + 1), e.to_string()))
        })
        .collect()
}

fn write_metrics(path: &Path, rows: &[EpochMetrics]) -> Result<()> {
    let mut text = String::new();
    for r in rows {
        text.push_str(
            &serde_json::to_string(r).map_err(|e| TrainError::input(path, "metrics", e.to_string()))?,
        );
        text.push('\n');
    }
    crate::atomic::write(path, text.as_bytes())
}

fn plot_losses(path: &Path, rows: &[EpochMetrics]) -> Result<()> {
    let loss: Vec<(f64, f64)> = rows.iter().map(|m| (m.epoch as f64, m.loss)).collect();
    let val: Vec<(f64, f64)> = rows.iter().filter_map(|m| m.val_ade.map(|a| (m.epoch as f64, a))).collect();
    let mut series: Vec<(&str, &[(f64, f64)])> = vec![("train loss", &loss)];
    if !val.is_empty() {
        series.push(("val ADE", &val));
    }
    crate::plots::loss_curves(path, "training", &series)
}
