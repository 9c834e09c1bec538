//! The goal detector: a small fully convolutional network, trained from scratch before the
//! model, that finds in the last observed frame where the hand is going.
//!
//! Every cell of its half-resolution map scores "the hand ends here"; a softmax over the cells
//! is trained by cross-entropy against a Gaussian around the clip's last future waypoint
//! (mapped into that frame). Each frame is one labelled example, but the detector's weights are
//! shared over every cell, so what it learns is a local pattern (the target's look), not a
//! position: that is what lets it generalise from a few hundred training frames, where a
//! regression of the goal's coordinates from pooled features memorises them.
//!
//! Its outputs (the softmax's expected position and its peak) reach the model as extra
//! channels of the backbone map; the detector itself is frozen while the model trains.

use crate::error::{Result, TrainError};
use crate::prepare::Prepared;
use candle_core::{DType, Device, Tensor, Var};
use madiff_model::linear::Linear;
use madiff_model::ops::im2col3;
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::params::Scope;
use madiff_model::ParamStore;
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use serde::{Deserialize, Serialize};

/// Parameter-name prefix of the detector inside an experiment's store.
pub const GOAL_SCOPE: &str = "backbone.goal";

/// How the detector is built and trained (`[features.goal]` of the experiment config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalConfig {
    /// Train and use the detector.
    pub enabled: bool,
    /// Take the detector's weights from this `goal.safetensors` (written by an earlier run with
    /// the same detector settings) instead of training it.
    pub weights: Option<String>,
    /// Channels of its convolutions.
    pub width: usize,
    /// 3×3 convolutions after the stride-2 stem.
    pub depth: usize,
    /// Training epochs over the training clips (each clip also seen mirrored).
    pub epochs: usize,
    /// AdamW learning rate (cosine decay to 0).
    pub lr: f64,
    /// Clips per step.
    pub batch_size: usize,
    /// σ of the Gaussian target, in cells of the half-resolution map.
    pub sigma: f64,
    /// Initialisations tried: each trains for `probe_epochs`, the one nearest the validation
    /// clips' goals then trains on (1: the run's own initialisation only).
    pub candidates: usize,
    /// Epochs each candidate trains before the choice (the first epochs of the full schedule).
    pub probe_epochs: usize,
}

impl Default for GoalConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            weights: None,
            width: 16,
            depth: 3,
            epochs: 30,
            lr: 3e-3,
            batch_size: 16,
            sigma: 1.0,
            candidates: 1,
            probe_epochs: 3,
        }
    }
}

impl GoalConfig {
    /// Checks the numbers (`field` names the offending key).
    pub fn validate(&self) -> std::result::Result<(), (&'static str, String)> {
        if self.width == 0 || self.width > 256 {
            return Err(("features.goal.width", format!("{}: must be in 1..=256", self.width)));
        }
        if self.depth > 8 {
            return Err(("features.goal.depth", format!("{}: must be in 0..=8", self.depth)));
        }
        if self.batch_size == 0 {
            return Err(("features.goal.batch_size", "must be at least 1".into()));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(("features.goal.lr", format!("{}: must be a positive number", self.lr)));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(("features.goal.sigma", format!("{}: must be a positive number", self.sigma)));
        }
        if self.candidates == 0 || self.candidates > 16 {
            return Err(("features.goal.candidates", format!("{}: must be in 1..=16", self.candidates)));
        }
        if self.candidates > 1 && (self.probe_epochs == 0 || self.probe_epochs > self.epochs) {
            return Err((
                "features.goal.probe_epochs",
                format!(
                    "{}: must be in 1..=epochs ({}) with several candidates",
                    self.probe_epochs, self.epochs
                ),
            ));
        }
        Ok(())
    }
}

/// Channels the detector adds to the backbone map: expected (x, y), the same relative to the
/// hand's last observed position in that frame, and the softmax's peak.
pub const GOAL_CHANNELS: usize = 5;

/// stem (2×2, stride 2: 12 → width) → `depth` × [3×3 convolution → ReLU] → 1×1 → one score per
/// cell of the (h/2, w/2) map. Tensors are channels-last.
pub struct GoalDetector {
    stem: Linear,
    convs: Vec<Linear>,
    head: Linear,
    input: [usize; 2],
    device: Device,
}

impl GoalDetector {
    /// Builds the parameters under `scope`; frames are `input` = `[w, h]` (both even).
    pub fn new(scope: &Scope, input: [usize; 2], cfg: &GoalConfig) -> madiff_model::Result<Self> {
        if input[0] % 2 != 0 || input[1] % 2 != 0 {
            return Err(madiff_model::Error::Config(format!(
                "the goal detector needs an even frame size, got {}×{}",
                input[0], input[1]
            )));
        }
        let w = cfg.width;
        let stem = Linear::new(&scope.pp("stem"), 12, w, true)?;
        let convs = (0..cfg.depth)
            .map(|i| Linear::new(&scope.pp(format!("convs.{i}")), 9 * w, w, true))
            .collect::<madiff_model::Result<Vec<_>>>()?;
        let head = Linear::new(&scope.pp("head"), w, 1, true)?;
        Ok(Self { stem, convs, head, input, device: scope.store().device().clone() })
    }

    /// The score map's (rows, columns).
    pub fn grid(&self) -> (usize, usize) {
        (self.input[1] / 2, self.input[0] / 2)
    }

    /// (B, h/2, w/2, 12) space-to-depth stack of the clips' (3, h, w) frames, each mirrored
    /// left-right where `mirror[i]`.
    pub fn stack(&self, items: &[&Prepared], mirror: &[bool]) -> Result<Tensor> {
        let [w, h] = self.input;
        let (gh, gw) = self.grid();
        let mut v = Vec::with_capacity(items.len() * gh * gw * 12);
        for (i, p) in items.iter().enumerate() {
            let img = match &p.image {
                Some(img) if img.len() == 3 * h * w => img,
                _ => {
                    return Err(TrainError::input(
                        format!("clip {}", p.index),
                        "image",
                        format!("no {w}×{h} frame for the goal detector"),
                    ))
                }
            };
            let flip = mirror.get(i).copied().unwrap_or(false);
            for r in 0..gh {
                for c in 0..gw {
                    for ch in 0..3 {
                        for dy in 0..2 {
                            for dx in 0..2 {
                                let x = 2 * c + dx;
                                let x = if flip { w - 1 - x } else { x };
                                v.push(img[(ch * h + 2 * r + dy) * w + x]);
                            }
                        }
                    }
                }
            }
        }
        Ok(Tensor::from_vec(v, (items.len(), gh, gw, 12), &self.device)?)
    }

    /// Scores (B, h/2 · w/2) of a stack from [`Self::stack`].
    pub fn logits(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let mut y = self.stem.forward(x)?.relu()?;
        for conv in &self.convs {
            y = conv.forward(&im2col3(&y)?)?.relu()?;
        }
        let (gh, gw) = self.grid();
        self.head.forward(&y)?.reshape((b, gh * gw))
    }

    /// (B, 3) from scores: the centre of the best cell in centred frame coordinates
    /// `[−0.5, 0.5]`, refined by the softmax's expectation over its 5×5 neighbourhood, and the
    /// neighbourhood's share of the probability (a confidence). No gradient.
    pub fn locate(&self, logits: &Tensor) -> candle_core::Result<Tensor> {
        let (gh, gw) = self.grid();
        let p = candle_nn::ops::softmax(logits, 1)?.to_vec2::<f32>()?;
        let mut out = Vec::with_capacity(p.len() * 3);
        for row in &p {
            let best = row.iter().enumerate().fold(0, |b, (i, v)| if *v > row[b] { i } else { b });
            let (r0, c0) = ((best / gw) as i64, (best % gw) as i64);
            let (mut sx, mut sy, mut mass) = (0f32, 0f32, 0f32);
            for r in (r0 - 2).max(0)..=(r0 + 2).min(gh as i64 - 1) {
                for c in (c0 - 2).max(0)..=(c0 + 2).min(gw as i64 - 1) {
                    let v = row[r as usize * gw + c as usize];
                    sx += v * ((c as f32 + 0.5) / gw as f32 - 0.5);
                    sy += v * ((r as f32 + 0.5) / gh as f32 - 0.5);
                    mass += v;
                }
            }
            out.extend([sx / mass, sy / mass, mass]);
        }
        Tensor::from_vec(out, (p.len(), 3), &self.device)
    }

    /// Mean cross-entropy of the score softmax against a Gaussian of σ `sigma` cells around
    /// each goal; clips without a goal inside the frame do not count. `None` when none does.
    pub fn loss(&self, logits: &Tensor, goals: &[Option<[f32; 2]>], sigma: f64) -> Result<Option<Tensor>> {
        let (gh, gw) = self.grid();
        let mut target = vec![0f32; goals.len() * gh * gw];
        let mut used = 0usize;
        for (i, g) in goals.iter().enumerate() {
            let Some(g) = g.filter(|g| g[0].abs() < 0.5 && g[1].abs() < 0.5) else { continue };
            // Goal in cell units (cell centres at integer + 0.5).
            let (gx, gy) = ((g[0] as f64 + 0.5) * gw as f64, (g[1] as f64 + 0.5) * gh as f64);
            let row = &mut target[i * gh * gw..(i + 1) * gh * gw];
            let mut sum = 0.0;
            for r in 0..gh {
                for c in 0..gw {
                    let (dx, dy) = (c as f64 + 0.5 - gx, r as f64 + 0.5 - gy);
                    let v = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
                    row[r * gw + c] = v as f32;
                    sum += v;
                }
            }
            row.iter_mut().for_each(|v| *v /= sum as f32);
            used += 1;
        }
        if used == 0 {
            return Ok(None);
        }
        let t = Tensor::from_vec(target, (goals.len(), gh * gw), &self.device)?;
        let logp = candle_nn::ops::log_softmax(logits, 1)?;
        Ok(Some((t * logp)?.sum_all()?.affine(-1.0 / used as f64, 0.0)?))
    }

    /// (B, 3) located goals of `items` (no gradient).
    pub fn locate_items(&self, items: &[&Prepared]) -> Result<Tensor> {
        let x = self.stack(items, &[])?;
        Ok(self.locate(&self.logits(&x)?.detach())?)
    }
}

/// Trains `det` (its parameters `vars`) on the clips that carry a goal; every epoch sees each
/// clip once as it is and once mirrored, in a seeded order. Returns each epoch's mean loss.
pub fn train_detector(
    det: &GoalDetector,
    vars: Vec<(String, Var)>,
    items: &[&Prepared],
    cfg: &GoalConfig,
    seed: u64,
    on_epoch: impl FnMut(usize, f64),
) -> Result<Vec<f64>> {
    let mut run = DetectorRun::new(vars, cfg);
    run.train(det, items, cfg, seed, cfg.epochs, on_epoch)
}

/// A detector's optimiser part-way through its schedule: [`DetectorRun::train`] continues it.
pub struct DetectorRun {
    opt: AdamW,
    epoch: usize,
}

impl DetectorRun {
    /// AdamW over the detector's parameters `vars`, at epoch 0.
    pub fn new(vars: Vec<(String, Var)>, cfg: &GoalConfig) -> Self {
        let opt = AdamW::new(
            vars.into_iter().map(|(n, v)| (n, v, 0.01)).collect(),
            AdamWConfig { lr: cfg.lr, ..AdamWConfig::default() },
        );
        Self { opt, epoch: 0 }
    }

    /// Trains on up to epoch `until` of the `cfg.epochs` schedule; returns those epochs' mean
    /// losses. Training in pieces gives the same weights as training at once.
    pub fn train(
        &mut self,
        det: &GoalDetector,
        items: &[&Prepared],
        cfg: &GoalConfig,
        seed: u64,
        until: usize,
        mut on_epoch: impl FnMut(usize, f64),
    ) -> Result<Vec<f64>> {
        let labelled: Vec<&Prepared> = items.iter().copied().filter(|p| p.goal.is_some()).collect();
        if labelled.is_empty() {
            return Err(TrainError::config(
                "<training clips>",
                "features.goal",
                "no training clip has an annotated last point to train the goal detector on",
            ));
        }
        let examples: Vec<(usize, bool)> =
            (0..labelled.len()).flat_map(|i| [(i, false), (i, true)]).collect();
        let steps_per_epoch = examples.len().div_ceil(cfg.batch_size);
        let total = (steps_per_epoch * cfg.epochs).max(1);
        let opt = &mut self.opt;
        let until = until.min(cfg.epochs);
        let mut losses = Vec::with_capacity(until.saturating_sub(self.epoch));
        let mut step = self.epoch * steps_per_epoch;
        for epoch in self.epoch..until {
            let mut order = examples.clone();
            order.shuffle(&mut StdRng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15 ^ epoch as u64));
            let (mut sum, mut n) = (0.0, 0usize);
            for chunk in order.chunks(cfg.batch_size) {
                let lr = cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / total as f64).cos());
                opt.set_lr(lr);
                step += 1;
                let batch: Vec<&Prepared> = chunk.iter().map(|&(i, _)| labelled[i]).collect();
                let mirror: Vec<bool> = chunk.iter().map(|&(_, m)| m).collect();
                let goals: Vec<Option<[f32; 2]>> = chunk
                    .iter()
                    .map(|&(i, m)| labelled[i].goal.map(|g| if m { [-g[0], g[1]] } else { g }))
                    .collect();
                let x = det.stack(&batch, &mirror)?;
                let Some(loss) = det.loss(&det.logits(&x)?, &goals, cfg.sigma)? else { continue };
                let value = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
                if !value.is_finite() {
                    return Err(TrainError::Diverged {
                        epoch: epoch + 1,
                        step,
                        msg: format!("goal detector loss {value}"),
                        last_good: "none written yet (the detector trains before the model)".into(),
                    });
                }
                let grads = loss.backward()?;
                opt.step(&grads)?;
                sum += value;
                n += 1;
            }
            let mean = sum / n.max(1) as f64;
            on_epoch(epoch + 1, mean);
            losses.push(mean);
            self.epoch = epoch + 1;
        }
        Ok(losses)
    }
}

/// Trains the detector whose parameters are `vars`. With `cfg.candidates` > 1, every
/// candidate initialisation (the first one the run's own) trains for `cfg.probe_epochs`; the
/// one nearest the validation clips' goals (the training clips' without validation goals)
/// trains on, and its weights end in `vars`. Returns its losses, each candidate's probe error
/// and the chosen candidate.
#[allow(clippy::too_many_arguments)]
fn train_chosen(
    det: &GoalDetector,
    vars: &[(String, Var)],
    train: &[&Prepared],
    val: &[&Prepared],
    cfg: &GoalConfig,
    seed: u64,
    device: &Device,
    mut on_epoch: impl FnMut(usize, f64),
) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    if cfg.candidates <= 1 {
        return Ok((train_detector(det, vars.to_vec(), train, cfg, seed, on_epoch)?, Vec::new(), 0));
    }
    let judge = if val.iter().any(|p| goal_in_frame(p)) { val } else { train };
    let mut probes = Vec::with_capacity(cfg.candidates);
    let own: std::collections::HashMap<&str, &Var> = vars.iter().map(|(n, v)| (n.as_str(), v)).collect();
    let mut best: Option<(f64, usize, ParamStore, GoalDetector, DetectorRun, Vec<f64>)> = None;
    for k in 0..cfg.candidates {
        let store = ParamStore::new(device, candidate_seed(seed, k), true);
        let cand = GoalDetector::new(&store.root().pp(GOAL_SCOPE), det.input, cfg)?;
        if k == 0 {
            // Candidate 0 starts where the run's own detector does.
            for (name, var) in store.vars() {
                if let Some(v) = own.get(name.as_str()) {
                    var.set(v.as_tensor())?;
                }
            }
        }
        let mut run = DetectorRun::new(store.vars(), cfg);
        let losses = run.train(&cand, train, cfg, seed, cfg.probe_epochs, &mut on_epoch)?;
        let (err, _) = goal_error(&cand, judge)?;
        tracing::info!(candidate = k, error = err, "goal detector candidate probed");
        probes.push(err);
        if best.as_ref().is_none_or(|b| err < b.0) {
            best = Some((err, k, store, cand, run, losses));
        }
    }
    let Some((_, chosen, store, cand, mut run, mut losses)) = best else {
        return Err(TrainError::config("<goal detector>", "features.goal.candidates", "no candidate"));
    };
    losses.extend(run.train(&cand, train, cfg, seed, cfg.epochs, &mut on_epoch)?);
    let trained: std::collections::HashMap<String, Tensor> = store.tensors().into_iter().collect();
    for (name, var) in vars {
        let t = trained.get(name).ok_or_else(|| {
            TrainError::config("<goal detector>", "features.goal", format!("candidate lacks {name}"))
        })?;
        var.set(t)?;
    }
    Ok((losses, probes, chosen))
}

/// The initialisation seed of candidate `k` in a run seeded with `seed` (candidate 0 then
/// takes the run's own initialisation instead).
fn candidate_seed(seed: u64, k: usize) -> u64 {
    (seed ^ 0x6F61_6C5F_6465_7465).wrapping_add(k as u64 * 0x9E37_79B9_7F4A_7C15)
}

/// True when the clip's goal lies inside its last observed frame (centred coordinates).
fn goal_in_frame(p: &Prepared) -> bool {
    p.goal.is_some_and(|g| g[0].abs() < 0.5 && g[1].abs() < 0.5)
}

/// Mean distance (centred frame units) between located and true goals of the clips that have
/// one inside the frame, and the same for always answering the mean true goal.
pub fn goal_error(det: &GoalDetector, items: &[&Prepared]) -> Result<(f64, f64)> {
    let labelled: Vec<&Prepared> = items.iter().copied().filter(|p| goal_in_frame(p)).collect();
    if labelled.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let mut found = Vec::with_capacity(labelled.len());
    for chunk in labelled.chunks(32) {
        found.extend(det.locate_items(chunk)?.to_vec2::<f32>()?);
    }
    let goals: Vec<[f32; 2]> = labelled.iter().filter_map(|p| p.goal).collect();
    let n = goals.len() as f64;
    let mean = goals.iter().fold([0.0f64; 2], |a, g| [a[0] + g[0] as f64 / n, a[1] + g[1] as f64 / n]);
    let dist =
        |a: [f64; 2], b: [f32; 2]| ((a[0] - b[0] as f64).powi(2) + (a[1] - b[1] as f64).powi(2)).sqrt();
    let err = found.iter().zip(&goals).map(|(f, g)| dist([f[0] as f64, f[1] as f64], *g)).sum::<f64>() / n;
    let base = goals.iter().map(|g| dist(mean, *g)).sum::<f64>() / n;
    Ok((err, base))
}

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

/// The detector stage of a fresh run, when the experiment has a detector (`None` otherwise):
/// loads its weights from `features.goal.weights` or trains it on `train` (seeded by the run's
/// seed), then measures it on `train` and `val` and writes `dir/goal.json` and
/// `dir/goal.safetensors` (the weights alone, for `features.goal.weights` of other runs).
pub fn fit(
    exp: &crate::experiment::Experiment,
    train: &[Prepared],
    val: &[Prepared],
    dir: &std::path::Path,
    progress: bool,
) -> Result<Option<GoalReport>> {
    let Some(det) = exp.features.goal_detector() else { return Ok(None) };
    let (store, cfg, seed) = (&exp.store, &exp.cfg.features.goal, exp.cfg.seed);
    let t0 = std::time::Instant::now();
    let vars: Vec<(String, Var)> =
        store.vars().into_iter().filter(|(n, _)| n.starts_with(GOAL_SCOPE)).collect();
    let train_refs: Vec<&Prepared> = train.iter().collect();
    let (mut candidate_errors, mut chosen_candidate) = (Vec::new(), 0);
    let (source, losses) = match &cfg.weights {
        Some(path) => {
            let path = std::path::Path::new(path);
            let (_, tensors, meta) = madiff_model::checkpoint::load(path)?;
            if !meta.contains_key(GOAL_CONFIG_KEY) {
                return Err(TrainError::input(
                    path,
                    GOAL_CONFIG_KEY,
                    "missing: not a goal.safetensors written by `madiff train`",
                ));
            }
            let map: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
            store.load_prefix(&map, GOAL_SCOPE, path)?;
            (path.display().to_string(), Vec::new())
        }
        None => {
            let bar = if progress {
                indicatif::ProgressBar::new(cfg.epochs as u64).with_message("goal detector")
            } else {
                indicatif::ProgressBar::hidden()
            };
            let val_refs: Vec<&Prepared> = val.iter().collect();
            let on_epoch = |epoch: usize, loss: f64| {
                tracing::info!(epoch, loss, "goal detector epoch done");
                bar.set_message(format!("goal detector loss {loss:.3}"));
                bar.inc(1);
            };
            let (losses, probes, chosen) =
                train_chosen(det, &vars, &train_refs, &val_refs, cfg, seed, store.device(), on_epoch)?;
            bar.finish_and_clear();
            candidate_errors = probes;
            chosen_candidate = chosen;
            ("trained".to_string(), losses)
        }
    };
    let (train_error, _) = goal_error(det, &train_refs)?;
    let (val_error, val_mean_goal_error) = goal_error(det, &val.iter().collect::<Vec<_>>())?;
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
    let tensors: Vec<(String, Tensor)> =
        vars.iter().map(|(n, v)| (n.clone(), v.as_tensor().detach())).collect();
    let weights = dir.join("goal.safetensors");
    let settings = serde_json::to_string(cfg)
        .map_err(|e| TrainError::input(&weights, GOAL_CONFIG_KEY, e.to_string()))?;
    let meta = std::collections::BTreeMap::from([(GOAL_CONFIG_KEY.to_string(), settings)]);
    madiff_model::checkpoint::save(&weights, &tensors, &exp.cfg.model, &meta)?;
    let json =
        serde_json::to_vec_pretty(&report).map_err(|e| TrainError::input(dir, "goal.json", e.to_string()))?;
    crate::atomic::write(&dir.join("goal.json"), &json)?;
    Ok(Some(report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    const SIZE: [usize; 2] = [24, 14];

    /// A grey (3, 14, 24) frame with a white 2×2 square at pixel (x, y), its goal label there.
    fn item(index: usize, x: usize, y: usize) -> Prepared {
        let [w, h] = SIZE;
        let mut img = vec![-0.2f32; 3 * w * h];
        for c in 0..3 {
            for dy in 0..2 {
                for dx in 0..2 {
                    img[(c * h + y + dy) * w + x + dx] = 0.5;
                }
            }
        }
        let goal = [(x as f32 + 1.0) / w as f32 - 0.5, (y as f32 + 1.0) / h as f32 - 0.5];
        Prepared {
            index,
            n_valid: 2,
            n_obs: 1,
            traj: vec![0.0; 4],
            motion: vec![0.0; 18],
            image: Some(img),
            glip: None,
            frame_size: (240, 140),
            origin: [0.5, 0.5],
            goal: Some(goal),
            canvas: madiff_data::Canvas::Local,
        }
    }

    fn items(n: usize, seed: u64) -> Vec<Prepared> {
        let mut rng = StdRng::seed_from_u64(seed);
        (0..n).map(|i| item(i, rng.random_range(1..21), rng.random_range(1..11))).collect()
    }

    fn detector(cfg: &GoalConfig) -> (ParamStore, GoalDetector) {
        let store = ParamStore::new(&Device::Cpu, 5, true);
        let det = GoalDetector::new(&store.root().pp(GOAL_SCOPE), SIZE, cfg).unwrap();
        (store, det)
    }

    #[test]
    fn locate_answers_the_peak_cell_and_its_share() {
        let (_, det) = detector(&GoalConfig::default());
        let (gh, gw) = det.grid();
        assert_eq!((gh, gw), (7, 12));
        let mut v = vec![0f32; gh * gw];
        v[3 * gw + 9] = 20.0;
        let found = det.locate(&Tensor::from_vec(v, (1, gh * gw), &Device::Cpu).unwrap()).unwrap();
        let f = found.to_vec2::<f32>().unwrap()[0].clone();
        assert!((f[0] - (9.5 / 12.0 - 0.5)).abs() < 1e-4 && (f[1] - (3.5 / 7.0 - 0.5)).abs() < 1e-4, "{f:?}");
        assert!(f[2] > 0.999, "confidence {}", f[2]);
    }

    #[test]
    fn the_loss_reaches_every_parameter_and_prefers_scores_at_the_goal() {
        let (store, det) = detector(&GoalConfig { depth: 2, ..GoalConfig::default() });
        let train = items(4, 1);
        let refs: Vec<&Prepared> = train.iter().collect();
        let x = det.stack(&refs, &[]).unwrap();
        let goals: Vec<_> = refs.iter().map(|p| p.goal).collect();
        let loss = det.loss(&det.logits(&x).unwrap(), &goals, 1.0).unwrap().unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in store.vars() {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
        // Scores that are the target's own log-density cost less than flat ones.
        let (gh, gw) = det.grid();
        let g = goals[0].unwrap();
        let (gx, gy) = ((g[0] + 0.5) * gw as f32, (g[1] + 0.5) * gh as f32);
        let peaked: Vec<f32> = (0..gh * gw)
            .map(|i| {
                let (dx, dy) = ((i % gw) as f32 + 0.5 - gx, (i / gw) as f32 + 0.5 - gy);
                -(dx * dx + dy * dy) / 2.0
            })
            .collect();
        let ce = |v: Vec<f32>| {
            let t = Tensor::from_vec(v, (1, gh * gw), &Device::Cpu).unwrap();
            det.loss(&t, &goals[..1], 1.0).unwrap().unwrap().to_scalar::<f32>().unwrap()
        };
        assert!(ce(peaked) < ce(vec![0.0; gh * gw]) - 1.0);
        // No goal inside the frame: no loss.
        let flat = Tensor::zeros((1, gh * gw), DType::F32, &Device::Cpu).unwrap();
        assert!(det.loss(&flat, &[Some([0.7, 0.0])], 1.0).unwrap().is_none());
    }

    #[test]
    fn it_learns_to_find_a_pattern_at_places_it_never_saw() {
        let cfg =
            GoalConfig { width: 8, depth: 2, epochs: 25, lr: 1e-2, batch_size: 8, ..GoalConfig::default() };
        let (store, det) = detector(&cfg);
        let (train, test) = (items(48, 1), items(24, 2));
        let tr: Vec<&Prepared> = train.iter().collect();
        let te: Vec<&Prepared> = test.iter().collect();
        let (before, _) = goal_error(&det, &te).unwrap();
        let losses = train_detector(&det, store.vars(), &tr, &cfg, 7, |_, _| {}).unwrap();
        assert_eq!(losses.len(), cfg.epochs);
        assert!(losses[cfg.epochs - 1] < losses[0], "{losses:?}");
        let (after, mean_goal) = goal_error(&det, &te).unwrap();
        assert!(
            after < 0.25 * mean_goal && after < before,
            "error {after} (before {before}, mean goal {mean_goal})"
        );
    }

    #[test]
    fn training_is_seeded() {
        let cfg = GoalConfig { width: 4, depth: 1, epochs: 2, ..GoalConfig::default() };
        let run = || {
            let (store, det) = detector(&cfg);
            let train = items(12, 3);
            train_detector(&det, store.vars(), &train.iter().collect::<Vec<_>>(), &cfg, 9, |_, _| {})
                .unwrap();
            values(&store)
        };
        assert_eq!(run(), run());
    }

    fn values(store: &ParamStore) -> Vec<(String, Vec<f32>)> {
        store
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect()
    }

    #[test]
    fn training_in_pieces_equals_training_at_once() {
        let cfg = GoalConfig { width: 4, depth: 1, epochs: 4, ..GoalConfig::default() };
        let train = items(12, 3);
        let tr: Vec<&Prepared> = train.iter().collect();
        let (a, det_a) = detector(&cfg);
        let whole = train_detector(&det_a, a.vars(), &tr, &cfg, 9, |_, _| {}).unwrap();
        let (b, det_b) = detector(&cfg);
        let mut run = DetectorRun::new(b.vars(), &cfg);
        let mut pieces = run.train(&det_b, &tr, &cfg, 9, 1, |_, _| {}).unwrap();
        pieces.extend(run.train(&det_b, &tr, &cfg, 9, 4, |_, _| {}).unwrap());
        assert_eq!(whole, pieces);
        assert_eq!(values(&a), values(&b));
    }

    #[test]
    fn the_best_probed_candidate_trains_on_and_ends_in_the_model() {
        let cfg = GoalConfig {
            width: 4,
            depth: 1,
            epochs: 3,
            lr: 1e-2,
            batch_size: 8,
            candidates: 3,
            probe_epochs: 1,
            ..GoalConfig::default()
        };
        let (train, val) = (items(24, 1), items(12, 2));
        let (tr, va): (Vec<&Prepared>, Vec<&Prepared>) = (train.iter().collect(), val.iter().collect());
        let (store, det) = detector(&cfg);
        let mut epochs = 0;
        let (losses, probes, chosen) =
            train_chosen(&det, &store.vars(), &tr, &va, &cfg, 4, &Device::Cpu, |_, _| epochs += 1).unwrap();
        assert_eq!((losses.len(), probes.len(), epochs), (3, 3, 5));
        assert!(probes.iter().all(|&p| probes[chosen] <= p), "{probes:?} chose {chosen}");
        // The model's detector is the chosen candidate trained for the whole schedule.
        let (again, cand) = if chosen == 0 {
            detector(&cfg)
        } else {
            let again = ParamStore::new(&Device::Cpu, candidate_seed(4, chosen), true);
            let cand = GoalDetector::new(&again.root().pp(GOAL_SCOPE), SIZE, &cfg).unwrap();
            (again, cand)
        };
        train_detector(&cand, again.vars(), &tr, &cfg, 4, |_, _| {}).unwrap();
        assert_eq!(values(&store), values(&again));
        // One candidate: the run's own initialisation, no probes.
        let one = GoalConfig { candidates: 1, ..cfg };
        let (_, probes, chosen) =
            train_chosen(&det, &store.vars(), &tr, &va, &one, 4, &Device::Cpu, |_, _| {}).unwrap();
        assert!(probes.is_empty() && chosen == 0);
    }

    #[test]
    fn bad_settings_name_their_key() {
        for (cfg, key) in [
            (GoalConfig { width: 0, ..GoalConfig::default() }, "features.goal.width"),
            (GoalConfig { depth: 9, ..GoalConfig::default() }, "features.goal.depth"),
            (GoalConfig { batch_size: 0, ..GoalConfig::default() }, "features.goal.batch_size"),
            (GoalConfig { lr: f64::NAN, ..GoalConfig::default() }, "features.goal.lr"),
            (GoalConfig { sigma: 0.0, ..GoalConfig::default() }, "features.goal.sigma"),
            (GoalConfig { candidates: 0, ..GoalConfig::default() }, "features.goal.candidates"),
            (
                GoalConfig { candidates: 2, probe_epochs: 31, ..GoalConfig::default() },
                "features.goal.probe_epochs",
            ),
            (
                GoalConfig { candidates: 2, probe_epochs: 0, ..GoalConfig::default() },
                "features.goal.probe_epochs",
            ),
        ] {
            assert_eq!(cfg.validate().unwrap_err().0, key);
        }
        assert!(GoalConfig::default().validate().is_ok());
        let store = ParamStore::new(&Device::Cpu, 1, true);
        assert!(GoalDetector::new(&store.root(), [25, 14], &GoalConfig::default()).is_err());
    }
}
