//! The training loop end to end on tiny in-memory clips: exact resumption, divergence handling,
//! checkpoints that evaluate, and learning that beats constant velocity.

use candle_core::Device;
use madiff_data::{Canvas, Clip};
use madiff_experiment::predictions::{predict_clips, predict_cvh, score};
use madiff_experiment::{Experiment, TrainConfig, TrainError};
use madiff_train::trainer::{read_metrics, train, TrainOptions, TrainState};
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::path::Path;

const TINY: &str = r#"
preset = "small"
seed = 3
[model]
hidden = 16
n_layers = 1
visual_channels = 4
loc_mid = 8
post_h1 = 16
post_h2 = 8
[features]
source = "none"
[optim]
lr = 3e-3
batch_size = 8
epochs = 4
warmup_steps = 2
[run]
max_len = 12
checkpoint_every = 1
validate_every = 2
"#;

/// Curved, decelerating reaches toward a target: the future is not a straight continuation.
fn clips(n: usize, seed: u64) -> Vec<Clip> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let len = rng.random_range(9..=12);
            let start = [rng.random_range(0.2..0.8f32), 0.9];
            let target = [rng.random_range(0.2..0.8f32), rng.random_range(0.2..0.5f32)];
            let points: Vec<[f32; 2]> = (0..len)
                .map(|k| {
                    let s = k as f32 / (len - 1) as f32;
                    let m = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
                    [start[0] + m * (target[0] - start[0]), start[1] + m * (target[1] - start[1])]
                })
                .collect();
            Clip {
                id: format!("s/r/c{i}"),
                hand: None,
                frame_size: (320, 180),
                point_valid: vec![true; len],
                n_obs: (len as f64 * 0.6).floor() as usize,
                frame_ids: (0..len as u32).collect(),
                canvas: Canvas::Local,
                homographies: None,
                features: None,
                frames: None,
                affordance: vec![target],
                verb: Some(if i % 2 == 0 { "reach" } else { "put" }.into()),
                points,
            }
        })
        .collect()
}

fn setup(
    dir: &Path,
    resume: bool,
    stop_after: Option<usize>,
    cfg: &TrainConfig,
) -> Result<madiff_train::TrainSummary, TrainError> {
    setup_on(dir, resume, stop_after, cfg, &clips(24, 1), &clips(8, 2))
}

/// [`setup`] on given training and validation clips.
fn setup_on(
    dir: &Path,
    resume: bool,
    stop_after: Option<usize>,
    cfg: &TrainConfig,
    train_clips: &[Clip],
    val_clips: &[Clip],
) -> Result<madiff_train::TrainSummary, TrainError> {
    let mut exp = Experiment::new(cfg, &Device::Cpu, true)?;
    let opts = exp.prepare_options();
    let tr = madiff_experiment::prepare::prepare_clips(train_clips, &opts)?;
    let va = madiff_experiment::prepare::prepare_clips(val_clips, &opts)?;
    train(
        &mut exp,
        &tr,
        &va,
        dir,
        &TrainOptions { resume, progress: false, stop_after, frame_size: (320, 180) },
    )
}

fn params(path: &Path) -> Vec<(String, Vec<f32>)> {
    let (exp, _) = Experiment::load(path, &Device::Cpu, false).unwrap();
    exp.store
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

/// One uninterrupted run, and one stopped after `stop` epochs then resumed: (whole, resumed,
/// the resumed run's summary).
fn whole_and_resumed(
    cfg: &TrainConfig,
    stop: usize,
) -> (tempfile::TempDir, tempfile::TempDir, madiff_train::TrainSummary) {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    setup(a.path(), false, None, cfg).unwrap();
    setup(b.path(), false, Some(stop), cfg).unwrap();
    let resumed = setup(b.path(), true, None, cfg).unwrap();
    (a, b, resumed)
}

#[test]
fn resumed_training_is_bit_identical_to_uninterrupted_training() {
    let cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    let (a, b, resumed) = whole_and_resumed(&cfg, 2);
    assert_eq!(resumed.epochs.len(), 4);
    assert_eq!(params(&a.path().join("last.safetensors")), params(&b.path().join("last.safetensors")));
    let strip = |p: &Path| {
        read_metrics(&p.join("metrics.jsonl"))
            .unwrap()
            .into_iter()
            .map(|mut m| {
                m.clips_per_second = 0.0;
                m
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(a.path()), strip(b.path()));
    assert!(a.path().join("loss.png").exists() && a.path().join("best.safetensors").exists());
}

#[test]
fn with_ema_the_best_checkpoint_is_the_average_and_resumption_stays_exact() {
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    cfg.optim.ema_decay = 0.9;
    cfg.run.validate_every = 4;
    let (a, b, _) = whole_and_resumed(&cfg, 3);
    for f in ["last.safetensors", "best.safetensors"] {
        assert_eq!(params(&a.path().join(f)), params(&b.path().join(f)), "{f}");
    }
    // Validated only at the last epoch: best holds the average, last the raw weights, and the
    // state the same average.
    let best = params(&a.path().join("best.safetensors"));
    assert_ne!(params(&a.path().join("last.safetensors")), best);
    let state = TrainState::load(&a.path().join("state.safetensors")).unwrap();
    assert_eq!(state.ema.expect("the state holds the average").shadow, best);
    // A run without the average cannot be resumed with one: the configurations differ.
    let c = tempfile::tempdir().unwrap();
    let mut plain = cfg.clone();
    plain.optim.ema_decay = 0.0;
    setup(c.path(), false, Some(1), &plain).unwrap();
    match setup(c.path(), true, None, &cfg).unwrap_err() {
        TrainError::Input { field, msg, .. } => {
            assert_eq!(field, "config", "{msg}");
            assert!(msg.contains("another configuration"), "{msg}");
        }
        other => panic!("expected the configuration check, got {other}"),
    }
    // The same configuration with a state that lost its average: the average check.
    let d = tempfile::tempdir().unwrap();
    setup(d.path(), false, Some(1), &cfg).unwrap();
    let path = d.path().join("state.safetensors");
    let state = TrainState::load(&path).unwrap();
    TrainState { ema: None, ..state }.save(&path).unwrap();
    match setup(d.path(), true, None, &cfg).unwrap_err() {
        TrainError::Input { field, msg, .. } => {
            assert_eq!(field, "ema", "{msg}");
            assert!(msg.contains("no average"), "{msg}");
        }
        other => panic!("expected the average check, got {other}"),
    }
}

/// Three epochs with `change` applied, whole and resumed after one, and three without it:
/// asserts the pair is bit-identical and differs from the unchanged run; returns the whole run.
fn resumes_exactly_and_differs(change: impl Fn(&mut TrainConfig)) -> tempfile::TempDir {
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    cfg.optim.epochs = 3;
    let plain = tempfile::tempdir().unwrap();
    setup(plain.path(), false, None, &cfg).unwrap();
    change(&mut cfg);
    let (a, b, _) = whole_and_resumed(&cfg, 1);
    let last = |d: &Path| params(&d.join("last.safetensors"));
    assert_eq!(last(a.path()), last(b.path()));
    assert_ne!(last(a.path()), last(plain.path()));
    a
}

#[test]
fn with_augmentation_resumption_stays_exact_and_the_weights_differ() {
    resumes_exactly_and_differs(|cfg| {
        cfg.augment.flip = true;
        cfg.augment.shift = 0.05;
    });
}

#[test]
fn training_on_the_sampling_grid_resumes_exactly_and_changes_the_weights() {
    let a = resumes_exactly_and_differs(|cfg| cfg.sampling.train_on_grid = true);
    // The saved sampler draws from the grid's timesteps only.
    let state = TrainState::load(&a.path().join("state.safetensors")).unwrap();
    let sampler = serde_json::to_value(&state.sampler).unwrap();
    let support = sampler["support"].as_array().expect("the sampler's support is saved");
    assert!(!support.is_empty() && support.len() < 1000 && support.iter().any(|t| t == 999), "{support:?}");
}

#[test]
fn resume_refuses_another_configuration() {
    let cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    let d = tempfile::tempdir().unwrap();
    setup(d.path(), false, Some(1), &cfg).unwrap();
    let mut other = cfg.clone();
    other.optim.lr = 1e-2;
    let e = setup(d.path(), true, None, &other).unwrap_err().to_string();
    assert!(e.contains("configuration"), "{e}");
}

#[test]
fn divergence_stops_with_the_last_good_checkpoint_intact() {
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    // Any loss above a vanishing multiple of epoch 1's mean counts as divergence in epoch 2.
    cfg.run.divergence_factor = 1e-9;
    let d = tempfile::tempdir().unwrap();
    let e = setup(d.path(), false, None, &cfg).unwrap_err();
    match &e {
        TrainError::Diverged { epoch, last_good, .. } => {
            assert_eq!(*epoch, 2);
            assert!(last_good.ends_with("last.safetensors"), "{e}");
        }
        other => panic!("expected divergence, got {other}"),
    }
    let (_, meta) = Experiment::load(&d.path().join("last.safetensors"), &Device::Cpu, false).unwrap();
    assert_eq!(meta.get("epoch").map(String::as_str), Some("1"));
}

#[test]
fn an_exploding_learning_rate_stops_the_run_before_non_finite_weights_are_saved() {
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    cfg.optim.lr = 1e30;
    cfg.optim.epochs = 1;
    let d = tempfile::tempdir().unwrap();
    match setup(d.path(), false, None, &cfg).unwrap_err() {
        TrainError::Diverged { epoch, last_good, .. } => {
            assert_eq!(epoch, 1);
            assert_eq!(last_good, "(none yet)");
        }
        other => panic!("expected divergence, got {other}"),
    }
    // Nothing was saved as `last`; had anything been, it would load (loading refuses NaN and ∞).
    let last = d.path().join("last.safetensors");
    assert!(!last.exists() || Experiment::load(&last, &Device::Cpu, false).is_ok());
    assert!(!d.path().join("state.safetensors").exists());
}

#[test]
fn a_trained_model_beats_constant_velocity_on_decelerating_reaches() {
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    cfg.optim.epochs = 150;
    cfg.model.hidden = 32;
    cfg.optim.lr = 5e-3;
    cfg.run.validate_every = 0;
    let d = tempfile::tempdir().unwrap();
    let mut exp = Experiment::new(&cfg, &Device::Cpu, true).unwrap();
    let opts = exp.prepare_options();
    let train_clips = clips(64, 5);
    let tr = madiff_experiment::prepare::prepare_clips(&train_clips, &opts).unwrap();
    train(&mut exp, &tr, &[], d.path(), &TrainOptions { frame_size: (320, 180), ..Default::default() })
        .unwrap();
    let test = clips(32, 9);
    let ours = score(&test, &predict_clips(&exp, &test, 4, 0, false).unwrap(), &Default::default()).unwrap();
    let cvh = score(&test, &predict_cvh(&test).unwrap(), &Default::default()).unwrap();
    let (a, c) = (ours.overall.ade.unwrap(), cvh.overall.ade.unwrap());
    assert!(a < c, "MADiff ADE {a} vs CVH {c}");
    assert!(ours.per_verb.contains_key("reach") && ours.overall.sim.is_some());
}

/// `clips` with frames on disk under `dir`: one 48×28 picture per clip, grey with a white
/// square where the reach ends.
fn with_frames(mut clips: Vec<Clip>, dir: &Path) -> Vec<Clip> {
    for c in clips.iter_mut() {
        let t = *c.points.last().unwrap();
        let mut img = image::RgbImage::from_pixel(48, 28, image::Rgb([90, 90, 90]));
        let (x, y) = ((t[0] * 48.0) as u32, (t[1] * 28.0) as u32);
        for dy in 0..3 {
            for dx in 0..3 {
                img.put_pixel((x + dx).min(47), (y + dy).min(27), image::Rgb([250, 250, 250]));
            }
        }
        let f = dir.join(format!("{}.png", c.id.replace('/', "_")));
        img.save(&f).unwrap();
        c.frames = Some(madiff_data::FrameSource::Files(vec![f; c.points.len()]));
    }
    clips
}

#[test]
fn the_goal_detector_trains_first_stays_frozen_and_resumption_stays_exact() {
    let mut cfg = TrainConfig::from_toml(
        &format!(
            "{}\n{}",
            TINY.replace("source = \"none\"", "source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1")
                .replace("visual_channels = 4", "visual_channels = 16"),
            "[features.goal]\nenabled = true\nwidth = 4\ndepth = 1\nepochs = 3\nbatch_size = 8\n"
        ),
        Path::new("tiny.toml"),
    )
    .unwrap();
    cfg.optim.epochs = 3;
    let frames = tempfile::tempdir().unwrap();
    let (tr, va) = (with_frames(clips(24, 1), frames.path()), with_frames(clips(8, 2), frames.path()));
    let run = |dir: &Path, resume: bool, stop_after: Option<usize>, cfg: &TrainConfig| {
        setup_on(dir, resume, stop_after, cfg, &tr, &va).unwrap();
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run(a.path(), false, None, &cfg);
    run(b.path(), false, Some(1), &cfg);
    run(b.path(), true, None, &cfg);
    let last = |d: &Path| params(&d.join("last.safetensors"));
    assert_eq!(last(a.path()), last(b.path()));
    assert_eq!(detector(&a.path().join("last.safetensors")), detector(&b.path().join("last.safetensors")));
    // The detector in the checkpoint is the one the detector stage wrote: frozen since.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.path().join("goal.json")).unwrap()).unwrap();
    assert_eq!(report["losses"].as_array().unwrap().len(), 3);
    let (stage, _) =
        madiff_experiment::state_file::read_tensors(&a.path().join("goal.safetensors"), &Device::Cpu)
            .unwrap();
    let stage: Vec<(String, Vec<f32>)> =
        stage.into_iter().map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap())).collect();
    let in_run = detector(&a.path().join("last.safetensors"));
    assert!(!stage.is_empty());
    assert_eq!(stage, in_run);
    // Another run can load those weights instead of training: the same detector, no epochs.
    let c = tempfile::tempdir().unwrap();
    cfg.features.goal.weights = Some(a.path().join("goal.safetensors").display().to_string());
    run(c.path(), false, Some(1), &cfg);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(c.path().join("goal.json")).unwrap()).unwrap();
    assert!(report["losses"].as_array().unwrap().is_empty());
    assert_eq!(detector(&c.path().join("last.safetensors")), in_run);
}

/// The goal detector's parameters in a checkpoint.
fn detector(path: &Path) -> Vec<(String, Vec<f32>)> {
    let (exp, _) = Experiment::load(path, &Device::Cpu, false).unwrap();
    exp.goal()
        .expect("the experiment has a goal detector")
        .store()
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

#[test]
fn every_epoch_logs_its_loss_terms_and_their_weighted_sum_is_the_loss() {
    // 24 clips, 3 steps an epoch: the loss-aware sampler is still in its uniform warm-up (it
    // needs 10 losses at each of the 1000 timesteps), so every importance weight is 1 and each
    // step's loss is exactly the weighted sum of the terms' batch means.
    let mut cfg = TrainConfig::from_toml(TINY, Path::new("tiny.toml")).unwrap();
    cfg.losses.length = 0.5;
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path(), false, None, &cfg).unwrap();
    let rows = read_metrics(&dir.path().join("metrics.jsonl")).unwrap();
    assert_eq!(rows.len(), 4);
    let w = &cfg.losses;
    for m in &rows {
        let names: Vec<&str> = m.terms.keys().map(String::as_str).collect();
        assert_eq!(names, ["angle", "decoded", "latent", "length", "prior", "reg"], "epoch {}", m.epoch);
        let t = |k: &str| m.terms[k];
        assert!(m.terms.values().all(|v| v.is_finite() && *v >= 0.0), "{:?}", m.terms);
        assert!(t("latent") > 0.0 && t("decoded") > 0.0 && t("length") > 0.0, "{:?}", m.terms);
        let sum = w.latent * t("latent")
            + w.prior * t("prior")
            + w.decoded * t("decoded")
            + w.reg * t("reg")
            + w.angle * t("angle")
            + w.length * t("length");
        assert!(
            (sum - m.loss).abs() <= 1e-5 * m.loss.abs().max(1e-3),
            "epoch {}: {sum} vs {}",
            m.epoch,
            m.loss
        );
    }
}
