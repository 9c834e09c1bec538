//! The training loop: seeded epochs of shuffled batches, fused AdamW with the official
//! per-group decay, the loss-aware timestep sampler, per-epoch metrics and loss curve,
//! validation with the best checkpoint kept, atomic checkpoints and exact resumption.
//!
//! Stages of [`train`], in order: the goal detector (when the config has one: fitted by
//! [`crate::goal::fit`], or taken from the checkpoint on resume) annotates the clips, then the
//! model trains with the detector frozen.
//!
//! Run folder: `last.safetensors` (parameters + config), `state.safetensors` ([`TrainState`]),
//! `best.safetensors` (the averaged weights with EMA), `metrics.jsonl`, `loss.png`, and with a
//! goal detector `goal.json` and `goal.safetensors`. Everything random comes from the run's
//! named seed streams ([`madiff_experiment::seeds`]) indexed by epoch or step, and the sampler's history is
//! saved, so a resumed run computes exactly what the uninterrupted run computes.

pub mod state;

pub use state::{EmaState, TrainState};

use crate::augment;
use crate::ema::Ema;
use crate::lr::learning_rate;
use candle_core::Tensor;
use madiff_experiment::config::FeatureKind;
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::experiment::Experiment;
use madiff_experiment::features::pretrained::FINETUNED;
use madiff_experiment::prepare::Prepared;
use madiff_model::diffusion::{LossAwareSampler, TimestepDraw};
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::ParamStore;
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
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
    /// Mean over the epoch's steps of each unweighted loss term's batch mean (MADiff: `latent`,
    /// `prior`, `decoded`, `reg`, `angle`, `length`). A step's loss is the batch mean of each
    /// clip's loss-weighted sum of its terms times its importance weight, so while the sampler
    /// is uniform (every weight 1) `loss` is the loss-weighted sum of these means.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub terms: BTreeMap<String, f64>,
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
    let seeds = exp.seeds();
    let o = &cfg.optim;
    let bs = o.batch_size.min(train.len());
    let steps_per_epoch = train.len().div_ceil(bs);
    let total_steps = steps_per_epoch * o.epochs;
    // Stage 1: the goal detector trains first, on its own. A resumed run takes it from the
    // checkpoint below.
    if let (Some(det), false) = (exp.goal(), opts.resume) {
        crate::goal::fit(det, seeds, train, val, out, opts.progress)?;
    }
    // The model's optimiser: the detector's parameters live in their own store, frozen here.
    // No weight decay for the denoiser (as official) nor for fine-tuned pretrained weights
    // (decay would pull them towards zero, not towards their pretrained values).
    let mut opt = AdamW::new(
        exp.store
            .vars()
            .into_iter()
            .map(|(n, v)| {
                let exempt = n.starts_with("model_denoise.") || n.starts_with(FINETUNED);
                let wd = if exempt { 0.0 } else { o.weight_decay };
                (n, v, wd)
            })
            .collect(),
        AdamWConfig { lr: o.lr, ..Default::default() },
    );
    let mut sampler = if cfg.sampling.train_on_grid {
        let grid = exp.schedule.skipped_timesteps(cfg.sampling_gap());
        LossAwareSampler::on_support(grid, seeds.stream("timesteps"))
    } else {
        LossAwareSampler::new(exp.schedule.betas.len(), seeds.stream("timesteps"))
    };
    let mut history: Vec<EpochMetrics> = Vec::new();
    let mut best: Option<(f64, usize)> = None;
    let mut start_epoch = 0;
    let mut ema = if o.ema_decay > 0.0 { Some(Ema::new(o.ema_decay, &exp.store)?) } else { None };
    if opts.resume {
        let state = TrainState::load(&files.state())?;
        let ck = Experiment::read_checkpoint(&files.last())?;
        if ck.meta.get("epoch").map(String::as_str) != Some(state.epoch.to_string().as_str()) {
            return Err(TrainError::input(
                files.last(),
                "epoch",
                "does not match state.safetensors (interrupted write?)",
            ));
        }
        if ck.cfg.features.source != cfg.features.source {
            let name = |k: FeatureKind| serde_json::to_string(&k).unwrap_or_else(|_| format!("{k:?}"));
            return Err(TrainError::input(
                files.last(),
                "features.source",
                format!(
                    "the run was trained with {}; the configuration asks for {}",
                    name(ck.cfg.features.source),
                    name(cfg.features.source)
                ),
            ));
        }
        if ck.cfg != cfg {
            return Err(TrainError::input(
                files.last(),
                "config",
                "the run was started with another configuration",
            ));
        }
        exp.load_weights(&ck, &files.last())?;
        opt.load_state(state.optimizer)?;
        if let Some(e) = ema.as_mut() {
            let saved = state.ema.ok_or_else(|| {
                TrainError::input(
                    files.state(),
                    "ema",
                    "the config sets optim.ema_decay, the state has no average",
                )
            })?;
            let expected: Vec<(String, Vec<usize>)> = exp.store.expected();
            if saved.shadow.len() != expected.len()
                || saved
                    .shadow
                    .iter()
                    .zip(&expected)
                    .any(|((n, v), (en, es))| n != en || v.len() != es.iter().product::<usize>())
            {
                return Err(TrainError::input(files.state(), "ema", "does not list the model's parameters"));
            }
            *e = Ema::from_parts(o.ema_decay, saved.updates, saved.shadow);
        }
        sampler = state.sampler;
        best = state.best;
        start_epoch = state.epoch;
        history = read_metrics(&files.metrics())?.into_iter().filter(|m| m.epoch <= state.epoch).collect();
        write_metrics(&files.metrics(), &history)?;
        tracing::info!(epoch = state.epoch, "resumed from {}", files.last().display());
    }
    // Stage 2: the detector's answer, once per clip.
    let train = exp.annotated(train)?;
    let val = exp.annotated(val)?;
    let (train, val) = (&train[..], &val[..]);
    // Stage 3: the model.
    let last_epoch = opts.stop_after.unwrap_or(o.epochs).min(o.epochs);
    let bar = madiff_experiment::progress::bar(
        (last_epoch.saturating_sub(start_epoch) * steps_per_epoch) as u64,
        opts.progress,
        "{bar:30} {pos}/{len} steps {per_sec} {msg}",
    );
    let (mut clips_done, mut secs) = (0usize, 0f64);
    let prep = exp.prepare_options();
    let last_good = || {
        if files.last().exists() {
            files.last().display().to_string()
        } else {
            "(none yet)".into()
        }
    };
    for epoch in start_epoch..last_epoch {
        let t0 = Instant::now();
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut StdRng::seed_from_u64(seeds.indexed("shuffle", epoch as u64)));
        let mut sum = 0.0;
        let mut term_sums: BTreeMap<String, f64> = BTreeMap::new();
        let mut lr = o.lr;
        for (k, chunk) in order.chunks(bs).enumerate() {
            let step = epoch * steps_per_epoch + k;
            lr = learning_rate(o, step, total_steps);
            opt.set_lr(lr);
            let moved: Vec<Prepared>;
            let items: Vec<&Prepared> = if cfg.augment.enabled() {
                let seed = seeds.indexed("augment", step as u64);
                let ds = augment::draws(&cfg.augment, seed, chunk.len(), prep.image_size);
                moved = chunk.iter().zip(&ds).map(|(&i, d)| augment::apply(&train[i], d, &prep)).collect();
                moved.iter().collect()
            } else {
                chunk.iter().map(|&i| &train[i]).collect()
            };
            let draw: TimestepDraw = sampler.sample(items.len());
            let l = exp.loss(&items, &draw, seeds.indexed("noise", step as u64))?;
            let v = l.loss.to_scalar::<f32>()? as f64;
            // The first epoch's mean loss (kept across a resume) sets the divergence limit.
            let limit = history.first().map(|m| m.loss * cfg.run.divergence_factor);
            if !v.is_finite() || limit.is_some_and(|lim| v > lim) {
                return Err(TrainError::Diverged {
                    epoch: epoch + 1,
                    step,
                    msg: format!("loss {v}"),
                    last_good: last_good(),
                });
            }
            opt.step(&madiff_model::autograd::backward(&l.loss)?)?;
            if !parameters_finite(&exp.store)? {
                return Err(TrainError::Diverged {
                    epoch: epoch + 1,
                    step,
                    msg: format!("non-finite parameters after the optimiser step (learning rate {lr:e})"),
                    last_good: last_good(),
                });
            }
            if let Some(e) = ema.as_mut() {
                e.update(&exp.store)?;
            }
            if !l.totals.is_empty() {
                sampler.update(&draw.t, &l.totals);
            }
            sum += v;
            for (name, t) in &l.terms {
                *term_sums.entry((*name).to_string()).or_insert(0.0) += t;
            }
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
            terms: term_sums.into_iter().map(|(k, t)| (k, t / steps_per_epoch as f64)).collect(),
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
            let state = TrainState {
                epoch: epoch1,
                optimizer: opt.state(),
                sampler: sampler.clone(),
                best,
                ema: ema.as_ref().map(|e| {
                    let (updates, shadow) = e.parts();
                    EmaState { updates, shadow: shadow.to_vec() }
                }),
            };
            state.save(&files.state())?;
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

/// The checkpoint metadata of the parameters after `epoch`.
fn meta(epoch: usize) -> BTreeMap<String, String> {
    BTreeMap::from([("epoch".to_string(), epoch.to_string())])
}

/// Whether every parameter is finite: `x − x` is 0 for a finite `x` and NaN otherwise, so the
/// sum over every parameter is 0 exactly when all are finite (one scalar leaves the device).
fn parameters_finite(store: &ParamStore) -> Result<bool> {
    let mut total: Option<Tensor> = None;
    for (_, t) in store.tensors() {
        let z = t.sub(&t)?.sum_all()?;
        total = Some(match total {
            None => z,
            Some(acc) => (acc + z)?,
        });
    }
    Ok(total.map_or(Ok(0.0), |t| t.to_scalar::<f32>())? == 0.0)
}

/// ADE and FDE (normalised, per clip then averaged; one sample: the USST/MADiff formulas of
/// `madiff-eval`) on prepared validation clips.
fn validate_ade(exp: &Experiment, val: &[Prepared], frame_size: (u32, u32)) -> Result<(f64, f64)> {
    let (mut ade, mut fde) = (0.0, 0.0);
    let seed = exp.seeds().stream("validate");
    for chunk in val.chunks(64) {
        let items: Vec<&Prepared> = chunk.iter().collect();
        let preds = exp.predict(&items, 1, seed, frame_size)?;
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
                .map_err(|e| TrainError::input_from(path, format!("line {}", i + 1), "not a metrics row", e))
        })
        .collect()
}

fn write_metrics(path: &Path, rows: &[EpochMetrics]) -> Result<()> {
    let mut text = String::new();
    for r in rows {
        text.push_str(
            &serde_json::to_string(r)
                .map_err(|e| TrainError::input_from(path, "metrics", "cannot be written", e))?,
        );
        text.push('\n');
    }
    Ok(madiff_files::write_atomic(path, text.as_bytes())?)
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
