//! `madiff demo`, the embedded default: synthesise an egocentric dataset, estimate its
//! homographies with our SIFT + RANSAC, train MADiff and every baseline and ablation for a few
//! minutes, evaluate them on held-out clips of another seed, and write `report.md`,
//! `report.json`, the loss curves and prediction images.

use crate::config::{Method, TrainConfig};
use crate::error::{Result, TrainError};
use crate::evaluate::{predict_cvh, predict_prepared, score};
use crate::experiment::Experiment;
use crate::prepare::prepare;
use crate::trainer::{train, TrainOptions, TrainSummary};
use candle_core::Device;
use madiff_data::{Clip, Format, Split};
use madiff_eval::{EvalOptions, MetricSet, Prediction};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The demo's base experiment (`configs/demo/base.toml`).
pub const BASE_CONFIG: &str = include_str!("../../../configs/demo/base.toml");

/// The methods the demo trains: name and the TOML overlay on [`BASE_CONFIG`].
pub const METHODS: &[(&str, &str)] = &[
    ("madiff", ""),
    ("v1_no_egomotion", "[model]\nmotion_fusion = \"none\"\n"),
    ("v2_early_fusion", "[model]\nmotion_fusion = \"early\"\n"),
    ("v3_sum_fusion", "[model]\nmotion_fusion = \"sum\"\n"),
    ("v4_bidirectional", "[model]\nscan = \"bidirectional\"\n"),
    ("mlp_denoiser", "[model]\ndenoiser = \"mlp\"\n"),
    ("transformer_denoiser", "[model]\ndenoiser = \"transformer\"\n"),
    (
        "trajectory_only",
        "[model]\nuse_visual = false\n[features]\nsource = \"none\"\n[features.goal]\nenabled = false\n",
    ),
    ("seq2seq", "method = \"seq2seq\"\n"),
];

/// Knobs of the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Seed of the training world, initialisation and sampling; the test world uses seed + 1.
    pub seed: u64,
    /// Clips of the training world (train and val splits).
    pub train_clips: usize,
    /// Clips of the held-out world (seen and unseen test scenes).
    pub test_clips: usize,
    /// Frame size.
    pub size: (u32, u32),
    /// Frames per clip.
    pub frames: usize,
    /// Epochs per method (`None`: the base config's).
    pub epochs: Option<usize>,
    /// Methods to run (names of [`METHODS`]; empty = all). CVH always runs.
    pub methods: Vec<String>,
    /// Samples per clip at evaluation.
    pub samples: usize,
    /// Use the true homographies instead of estimating them (faster; for tests).
    pub true_homographies: bool,
    /// Detect keypoints on frames shrunk by this factor (speed against accuracy; the report
    /// gives the corner error it costs).
    pub homography_downscale: f64,
    /// Progress bars.
    pub progress: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            out: PathBuf::from("madiff-demo"),
            seed: 1,
            train_clips: 400,
            test_clips: 320,
            size: (320, 180),
            frames: 24,
            epochs: None,
            methods: Vec::new(),
            samples: 10,
            true_homographies: false,
            homography_downscale: 2.0,
            progress: true,
        }
    }
}

/// One method's row of the report.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// Seen-scene test metrics (`ADE`, `FDE`, `WDE`, `SIM`, `AUC_J`, `NSS`).
    #[serde(flatten)]
    pub seen: MetricSet,
    /// Unseen-scene test metrics.
    pub unseen: MetricSet,
    /// Seen-scene test metrics per verb.
    pub per_verb: BTreeMap<String, MetricSet>,
    /// Training throughput (clips per second), when trained.
    pub train_clips_per_second: Option<f64>,
    /// Training time in seconds, when trained.
    pub train_seconds: Option<f64>,
    /// Parameters, when learned.
    pub params: Option<usize>,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    /// Every method's metrics (MADiff as `madiff`, CVH as `cvh`).
    pub methods: BTreeMap<String, MethodResult>,
    /// Clip counts.
    pub clips: BTreeMap<String, usize>,
    /// Homography estimation on the training world: median corner error (px) vs the truth,
    /// failed pairs, seconds.
    pub homography: serde_json::Value,
    /// Wall-clock seconds per stage.
    pub seconds: BTreeMap<String, f64>,
    /// Seed.
    pub seed: u64,
}

/// Runs the demo end to end.
pub fn run(o: &DemoOptions) -> Result<DemoReport> {
    let t_all = Instant::now();
    let mut seconds = BTreeMap::new();
    std::fs::create_dir_all(&o.out).map_err(|e| TrainError::io(&o.out, e))?;
    let photos = crate::assets::photo_dir();

    // 1. Two synthetic worlds: one to learn on, one (another seed) to test on.
    let t = Instant::now();
    let train_root = o.out.join("data-train");
    let test_root = o.out.join("data-test");
    let world = |clips: usize, seed: u64, mix: madiff_synth::SplitMix| madiff_synth::SynthConfig {
        clips,
        seed,
        width: o.size.0,
        height: o.size.1,
        frames: o.frames,
        split_mix: mix,
        photo_dir: photos.clone(),
        ..Default::default()
    };
    let train_mix = madiff_synth::SplitMix { train: 0.85, val: 0.15, test: 0.0, test_unseen: 0.0 };
    let test_mix = madiff_synth::SplitMix { train: 0.0, val: 0.0, test: 0.7, test_unseen: 0.3 };
    synthesise(&train_root, &world(o.train_clips, o.seed, train_mix), o.progress, "training world")?;
    synthesise(&test_root, &world(o.test_clips, o.seed + 1, test_mix), o.progress, "test world")?;
    seconds.insert("synthesise".into(), t.elapsed().as_secs_f64());

    let load = |root: &Path, split: Split| -> Result<Vec<Clip>> {
        Ok(madiff_data::load(Format::Synth, root, split, &madiff_data::LoadOptions::default())?)
    };
    let mut train_clips = load(&train_root, Split::Train)?;
    let mut val_clips = load(&train_root, Split::Val)?;
    let mut seen = load(&test_root, Split::Test)?;
    let mut unseen = load(&test_root, Split::TestUnseen)?;

    // 2. Egomotion from the frames (SIFT + RANSAC), replacing the true homographies.
    let t = Instant::now();
    let homography = if o.true_homographies {
        serde_json::json!({"estimated": false})
    } else {
        let mut all: Vec<&mut Clip> = train_clips
            .iter_mut()
            .chain(val_clips.iter_mut())
            .chain(seen.iter_mut())
            .chain(unseen.iter_mut())
            .collect();
        crate::egomotion::estimate_in_place(&mut all, o.homography_downscale, o.progress)?
    };
    seconds.insert("homographies".into(), t.elapsed().as_secs_f64());

    // 3. Train every method, 4. evaluate it on both test splits.
    let wanted = |name: &str| o.methods.is_empty() || o.methods.iter().any(|m| m == name);
    let eval_opts = EvalOptions::default();
    let mut methods = BTreeMap::new();
    let mut curves: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut madiff_preds: Option<(Vec<Prediction>, Vec<Prediction>)> = None;
    let t_train = Instant::now();
    let chosen: Vec<(&str, &str)> = METHODS.iter().copied().filter(|(n, _)| wanted(n)).collect();
    let mut configs: Vec<(String, TrainConfig)> = chosen
        .iter()
        .map(|(name, overlay)| {
            let mut cfg =
                TrainConfig::from_toml_layers(&[BASE_CONFIG, overlay], Path::new("configs/demo/base.toml"))?;
            cfg.seed = o.seed;
            cfg.run.max_len = o.frames.min(cfg.model.max_positions);
            if let Some(e) = o.epochs {
                cfg.optim.epochs = e;
            }
            Ok((name.to_string(), cfg))
        })
        .collect::<Result<_>>()?;
    // The goal detector is trained once, with the first method's settings and seed, and every
    // method that looks at the frame loads it: all of them see the same located goals.
    let needs_goal = |c: &TrainConfig| c.features.goal.enabled && c.features.goal.weights.is_none();
    if let Some((_, first)) = configs.iter().find(|(_, c)| needs_goal(c)) {
        let t = Instant::now();
        let dir = o.out.join("goal");
        std::fs::create_dir_all(&dir).map_err(|e| TrainError::io(&dir, e))?;
        let exp = Experiment::new(first, &Device::Cpu, true)?;
        let opts = exp.prepare_options();
        let (tp, vp) = (prepare(&train_clips, &opts)?, prepare(&val_clips, &opts)?);
        if let Some(det) = exp.goal() {
            let r = crate::goal::fit(det, exp.seeds(), &tp, &vp, &dir, o.progress)?;
            tracing::info!(
                val_error = r.val_error,
                mean_goal = r.val_mean_goal_error,
                "goal detector trained"
            );
        }
        let weights = dir.join("goal.safetensors").display().to_string();
        for (_, c) in configs.iter_mut().filter(|(_, c)| needs_goal(c)) {
            c.features.goal.weights = Some(weights.clone());
        }
        seconds.insert("goal_detector".into(), t.elapsed().as_secs_f64());
    }
    // The demo's models are small enough that one core runs each at full speed (threading
    // overhead exceeds the work), so methods train side by side, one single-threaded rayon
    // pool each: results are the same as a sequential run with one thread.
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 4);
    let bar = if o.progress {
        indicatif::ProgressBar::new(configs.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} methods trained {elapsed} {msg}")
    {
        bar.set_style(style);
    }
    // Longest first, so that neither worker is left with a long run while the other idles.
    let mut order: Vec<usize> = (0..configs.len()).collect();
    order.sort_by(|&a, &b| relative_cost(&configs[b].1).total_cmp(&relative_cost(&configs[a].1)));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: std::sync::Mutex<Vec<(usize, Result<Trained>)>> = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..workers.min(configs.len()) {
            scope.spawn(|| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some(&i) = order.get(k) else { break };
                    let (name, cfg) = &configs[i];
                    tracing::info!(method = %name, "training");
                    let run = || train_and_predict(cfg, name, o, &train_clips, &val_clips, &seen, &unseen);
                    let r = match &pool {
                        Ok(p) => p.install(run),
                        Err(_) => run(),
                    };
                    bar.set_message(name.clone());
                    bar.inc(1);
                    results.lock().unwrap_or_else(|e| e.into_inner()).push((i, r));
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.sort_by_key(|(i, _)| *i);
    for (i, r) in results {
        let (name, cfg) = &configs[i];
        let (summary, preds_seen, preds_unseen, params) = r?;
        curves.push((name.clone(), summary.epochs.iter().map(|m| (m.epoch as f64, m.loss)).collect()));
        let seen_report = score(&seen, &preds_seen, &eval_opts)?;
        let row = MethodResult {
            seen: seen_report.overall,
            per_verb: seen_report.per_verb,
            unseen: score_or_default(&unseen, &preds_unseen, &eval_opts)?,
            train_clips_per_second: Some(summary.clips_per_second),
            train_seconds: Some(
                train_clips.len() as f64 * cfg.optim.epochs as f64 / summary.clips_per_second.max(1e-9),
            ),
            params: Some(params),
        };
        if name == "madiff" {
            madiff_preds = Some((preds_seen, preds_unseen));
        }
        methods.insert(name.clone(), row);
    }
    seconds.insert("train_and_evaluate".into(), t_train.elapsed().as_secs_f64());
    let cvh_seen = score(&seen, &predict_cvh(&seen)?, &eval_opts)?;
    methods.insert(
        "cvh".into(),
        MethodResult {
            seen: cvh_seen.overall,
            per_verb: cvh_seen.per_verb,
            unseen: score_or_default(&unseen, &predict_cvh(&unseen)?, &eval_opts)?,
            train_clips_per_second: None,
            train_seconds: None,
            params: None,
        },
    );

    // 5. Figures and the report.
    let series: Vec<(&str, &[(f64, f64)])> = curves.iter().map(|(n, c)| (n.as_str(), c.as_slice())).collect();
    crate::plots::loss_curves(&o.out.join("loss_curves.png"), "training loss per epoch", &series)?;
    let mut images = Vec::new();
    if let Some((ps, _)) = &madiff_preds {
        for (k, (clip, pred)) in seen.iter().zip(ps).take(4).enumerate() {
            let cp = crate::evaluate::clip_prediction(clip, pred);
            let name = format!("prediction_{k}.png");
            crate::figures::prediction_png(&o.out.join(&name), clip, &cp)?;
            images.push(name);
        }
    }
    let clips = BTreeMap::from([
        ("train".to_string(), train_clips.len()),
        ("val".to_string(), val_clips.len()),
        ("test_seen".to_string(), seen.len()),
        ("test_unseen".to_string(), unseen.len()),
    ]);
    seconds.insert("total".into(), t_all.elapsed().as_secs_f64());
    let report = DemoReport { methods, clips, homography, seconds, seed: o.seed };
    let json = serde_json::to_string_pretty(&report)
        .map_err(|e| TrainError::input(&o.out, "report.json", e.to_string()))?;
    madiff_data::write_atomic(&o.out.join("report.json"), json.as_bytes())?;
    madiff_data::write_atomic(&o.out.join("report.md"), markdown(&report, &images).as_bytes())?;
    Ok(report)
}

type Trained = (TrainSummary, Vec<Prediction>, Vec<Prediction>, usize);

/// A rough training cost, only to schedule the methods (measured on the demo: the
/// bidirectional scan takes 1.4× full MADiff, Seq2Seq 0.6×, the other variants 0.7-0.9×).
fn relative_cost(cfg: &TrainConfig) -> f64 {
    use madiff_model::config::{DenoiserKind, MotionFusion, ScanDirection};
    let m = &cfg.model;
    match cfg.method {
        Method::Seq2seq => 0.6,
        Method::Madiff if m.scan == ScanDirection::Bidirectional => 1.4,
        Method::Madiff
            if m.denoiser == DenoiserKind::Mamba
                && m.use_visual
                && m.motion_fusion == MotionFusion::Concat =>
        {
            1.0
        }
        Method::Madiff => 0.8,
    }
}

fn train_and_predict(
    cfg: &TrainConfig,
    name: &str,
    o: &DemoOptions,
    train_clips: &[Clip],
    val_clips: &[Clip],
    seen: &[Clip],
    unseen: &[Clip],
) -> Result<Trained> {
    let mut exp = Experiment::new(cfg, &Device::Cpu, true)?;
    let opts = exp.prepare_options();
    let (tp, vp) = (prepare(train_clips, &opts)?, prepare(val_clips, &opts)?);
    let run = o.out.join("runs").join(name);
    let frame_size = (o.size.0, o.size.1);
    let summary = train(
        &mut exp,
        &tp,
        &vp,
        &run,
        &TrainOptions { resume: false, progress: false, stop_after: None, frame_size },
    )?;
    // Score the best validated parameters, as a user of `madiff eval RUN` would.
    let best = run.join("best.safetensors");
    let exp = if best.exists() { Experiment::load(&best, &Device::Cpu, false)?.0 } else { exp };
    let k = if cfg.method == Method::Seq2seq { 1 } else { o.samples };
    let sp = prepare(seen, &opts)?;
    let up = prepare(unseen, &opts)?;
    let ps = predict_prepared(&exp, seen, &sp, k, o.seed ^ 0x7e57, false)?;
    let pu = predict_prepared(&exp, unseen, &up, k, o.seed ^ 0x7e58, false)?;
    Ok((summary, ps, pu, exp.store.num_params()))
}

fn score_or_default(clips: &[Clip], preds: &[Prediction], opts: &EvalOptions) -> Result<MetricSet> {
    if clips.is_empty() {
        return Ok(MetricSet::default());
    }
    Ok(score(clips, preds, opts)?.overall)
}

/// Writes the synthetic world `cfg` to `root`, unless `root` already holds exactly that world
/// (its `.complete` marker records the same configuration: the generator is deterministic,
/// so the files would be the same) — a rerun of the demo then skips this stage.
fn synthesise(root: &Path, cfg: &madiff_synth::SynthConfig, progress: bool, what: &str) -> Result<()> {
    let marker = root.join(".complete");
    if std::fs::read_to_string(&marker).ok().as_deref() == Some(format!("{cfg:?}").as_str()) {
        tracing::info!("{what}: reusing {}", root.display());
        return Ok(());
    }
    let bar = if progress {
        indicatif::ProgressBar::new(cfg.clips as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_message(what.to_string());
    madiff_synth::write_dataset_with_progress(root, cfg, &|| bar.inc(1))
        .map_err(|e| TrainError::input(root, "synth", e.to_string()))?;
    madiff_data::write_atomic(&marker, format!("{cfg:?}").as_bytes())?;
    bar.finish_and_clear();
    Ok(())
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.4}"))
}

/// The report as markdown: the metric tables, the figures, the timings.
fn markdown(r: &DemoReport, images: &[String]) -> String {
    let mut s = String::from("# madiff demo\n\nSynthetic egocentric reaching clips (`madiff synth`), homographies estimated with madiff's SIFT + RANSAC, every method trained on the same clips and evaluated on held-out clips of another seed (USST/MADiff protocol: per-clip ADE/FDE in normalised [0,1] coordinates, mean over 10 samples; hotspots: SIM/AUC-J/NSS on 32×32 maps, interaction point = the predicted waypoint closest to the contact points' centre).\n\n");
    let mut order: Vec<(&String, &MethodResult)> = r.methods.iter().collect();
    order.sort_by(|a, b| a.1.seen.ade.unwrap_or(f64::MAX).total_cmp(&b.1.seen.ade.unwrap_or(f64::MAX)));
    for (title, pick) in [("Seen scenes (test)", 0), ("Unseen scenes (test_unseen)", 1)] {
        s.push_str(&format!("## {title}\n\n| method | ADE | FDE | SIM | AUC-J | NSS | train clips/s |\n|---|---|---|---|---|---|---|\n"));
        for (name, m) in &order {
            let ms = if pick == 0 { &m.seen } else { &m.unseen };
            s.push_str(&format!(
                "| {name} | {} | {} | {} | {} | {} | {} |\n",
                fmt(ms.ade),
                fmt(ms.fde),
                fmt(ms.sim),
                fmt(ms.auc_j),
                fmt(ms.nss),
                m.train_clips_per_second.map_or("–".into(), |v| format!("{v:.0}"))
            ));
        }
        s.push('\n');
    }
    s.push_str("## Per verb (seen scenes, ADE / FDE)\n\n| method |");
    let verbs: Vec<&String> =
        r.methods.get("madiff").map(|m| m.per_verb.keys().collect()).unwrap_or_default();
    for v in &verbs {
        s.push_str(&format!(" {v} |"));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(verbs.len())));
    for (name, m) in &order {
        s.push_str(&format!("| {name} |"));
        for v in &verbs {
            let ms = m.per_verb.get(*v).copied().unwrap_or_default();
            s.push_str(&format!(" {} / {} |", fmt(ms.ade), fmt(ms.fde)));
        }
        s.push('\n');
    }
    s.push('\n');
    s.push_str(&format!("Clips: {:?}\n\nHomographies: {}\n\nSeconds: {:?}\n\n## Loss curves\n\n![loss curves](loss_curves.png)\n\n## Predictions (MADiff; red past, white samples and their mean, blue truth)\n\n", r.clips, r.homography, r.seconds));
    for img in images {
        s.push_str(&format!("![{img}]({img})\n"));
    }
    s
}
