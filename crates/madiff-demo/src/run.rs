//! The demo end to end: worlds → egomotion → goal detector → every method → scores → report.

use crate::egomotion::{estimate_in_place, Estimates};
use crate::methods::{configs, jobs, seeds, train_all};
use crate::options::DemoOptions;
use crate::report::{markdown, over_seeds, DemoReport, MethodResult, Timings};
use madiff_data::Clip;
use madiff_eval::{EvalOptions, MetricSet, Prediction};
use madiff_experiment::config::TrainConfig;
use madiff_experiment::predictions::{predict_cvh, score};
use madiff_experiment::prepare::prepare_clips;
use madiff_experiment::{Experiment, Result, TrainError};
use std::collections::BTreeMap;
use std::time::Instant;

/// Runs the demo end to end and writes `report.json`, `timings.json`, `report.md`, the loss
/// curves and prediction images into `o.out`.
pub fn run(o: &DemoOptions) -> Result<(DemoReport, Timings)> {
    let t_all = Instant::now();
    let mut timings = Timings::default();
    // Every method's and variant's experiment first: a bad name or overlay fails before any work.
    let mut configs = configs(o)?;
    std::fs::create_dir_all(&o.out).map_err(|e| TrainError::io(&o.out, e))?;

    // 1. Two synthetic worlds: one to learn on, one (another seed) to test on.
    let t = Instant::now();
    let mut worlds = crate::world::make(o)?;
    timings.seconds.insert("synthesise".into(), t.elapsed().as_secs_f64());

    // 2. Egomotion of the training world from its frames (SIFT + RANSAC), replacing the true
    // homographies: the goal detector's labels are placed in the last observed frame with it.
    let t = Instant::now();
    let crate::world::Worlds { train, val, seen, unseen } = &mut worlds;
    let estimate = |mut clips: Vec<&mut Clip>, progress: bool| -> Result<Option<Estimates>> {
        if o.true_homographies {
            return Ok(None);
        }
        estimate_in_place(&mut clips, o.homography_downscale, progress).map(Some)
    };
    let estimated_train = estimate(train.iter_mut().chain(val.iter_mut()).collect(), o.progress)?;
    timings.seconds.insert("homographies_train".into(), t.elapsed().as_secs_f64());

    // 3. The goal detector (when a method uses it), while the held-out world's egomotion runs
    // beside it on one thread of its own (the detector's small convolutions keep about one of
    // two cores busy); without it the estimation has every core.
    let t = Instant::now();
    let with_goal = configs.iter().any(|(_, c)| needs_goal(c));
    let (goal, test_estimates) = std::thread::scope(|s| {
        let test = s.spawn(|| {
            let t = Instant::now();
            let clips: Vec<&mut Clip> = seen.iter_mut().chain(unseen.iter_mut()).collect();
            let r = match (with_goal, rayon::ThreadPoolBuilder::new().num_threads(1).build()) {
                (true, Ok(one)) => one.install(|| estimate(clips, false)),
                _ => estimate(clips, false),
            };
            (r, t.elapsed().as_secs_f64())
        });
        let goal = goal_stage(o, &configs, train, val);
        (goal, test.join())
    });
    let (estimated_test, test_seconds) = test_estimates
        .map_err(|_| TrainError::input(&o.out, "homographies", "the held-out world's estimation stopped"))?;
    timings.seconds.insert("homographies_test".into(), test_seconds);
    let estimated_test = estimated_test?;
    let goal_detector = match goal? {
        Some((summary, weights)) => {
            for (_, c) in configs.iter_mut().filter(|(_, c)| needs_goal(c)) {
                c.features.goal.weights = Some(weights.clone());
            }
            timings.seconds.insert("goal_detector".into(), t.elapsed().as_secs_f64());
            Some(summary)
        }
        None => None,
    };
    let homography = match (estimated_train, estimated_test) {
        (Some(a), Some(b)) => a.merge(b).summary(o.homography_downscale),
        _ => serde_json::json!({"estimated": false}),
    };

    // 4. Train every method with every seed, 5. score each run on both test splits.
    let t_train = Instant::now();
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 4);
    timings.workers = workers;
    timings.cpu = crate::report::cpu_kind();
    let jobs = jobs(o, &configs);
    let seeds = seeds(o);
    let bar = madiff_experiment::progress::bar(
        jobs.len() as u64,
        o.progress,
        "{bar:30} {pos}/{len} runs trained {elapsed} {msg}",
    );
    let trained = train_all(&jobs, o, &worlds, workers, &|name| {
        bar.set_message(name.to_string());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let eval_opts = EvalOptions::default();
    let mut per_seed: BTreeMap<u64, BTreeMap<String, MethodResult>> = BTreeMap::new();
    let mut curves: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut madiff_seen: Option<Vec<Prediction>> = None;
    let mut throughput: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (job, run) in jobs.iter().zip(trained) {
        let name = &job.method;
        let first = job.seed == o.seed;
        if first {
            curves
                .push((name.clone(), run.summary.epochs.iter().map(|m| (m.epoch as f64, m.loss)).collect()));
        }
        let seen = score(&worlds.seen, &run.seen, &eval_opts)?;
        per_seed.entry(job.seed).or_default().insert(
            name.clone(),
            MethodResult {
                seen: seen.overall,
                per_verb: seen.per_verb,
                unseen: score_or_default(&worlds.unseen, &run.unseen, &eval_opts)?,
                params: Some(run.params),
            },
        );
        throughput.entry(name.clone()).or_default().push(run.summary.clips_per_second);
        if name == "madiff" && first {
            madiff_seen = Some(run.seen);
        }
    }
    for (name, v) in throughput {
        timings.train_clips_per_second.insert(name, v.iter().sum::<f64>() / v.len().max(1) as f64);
    }
    timings.seconds.insert("train_and_evaluate".into(), t_train.elapsed().as_secs_f64());
    // CVH has no seed: the same scores in every seed's column (std 0).
    let cvh_seen = score(&worlds.seen, &predict_cvh(&worlds.seen)?, &eval_opts)?;
    let cvh = MethodResult {
        seen: cvh_seen.overall,
        per_verb: cvh_seen.per_verb,
        unseen: score_or_default(&worlds.unseen, &predict_cvh(&worlds.unseen)?, &eval_opts)?,
        params: None,
    };
    for &seed in &seeds {
        per_seed.entry(seed).or_default().insert("cvh".into(), cvh.clone());
    }
    let (methods, spread) = over_seeds(&per_seed);

    // 6. Figures and the report.
    let series: Vec<(&str, &[(f64, f64)])> = curves.iter().map(|(n, c)| (n.as_str(), c.as_slice())).collect();
    madiff_train::plots::loss_curves(&o.out.join("loss_curves.png"), "training loss per epoch", &series)?;
    let mut images = Vec::new();
    if let Some(ps) = &madiff_seen {
        for (k, (clip, pred)) in worlds.seen.iter().zip(ps).take(4).enumerate() {
            let cp = madiff_experiment::predictions::clip_prediction(clip, pred);
            let name = format!("prediction_{k}.png");
            madiff_experiment::figures::prediction_png(&o.out.join(&name), clip, &cp)?;
            images.push(name);
        }
    }
    let clips = BTreeMap::from([
        ("train".to_string(), worlds.train.len()),
        ("val".to_string(), worlds.val.len()),
        ("test_seen".to_string(), worlds.seen.len()),
        ("test_unseen".to_string(), worlds.unseen.len()),
    ]);
    timings.seconds.insert("total".into(), t_all.elapsed().as_secs_f64());
    crate::figures::error_bars(&o.out.join("error_bars.png"), &spread, seeds.len())?;
    let report = DemoReport {
        methods,
        spread,
        per_seed,
        seeds,
        world: o.world.label().to_string(),
        clips,
        homography,
        goal_detector,
        seed: o.seed,
    };
    write_json(&o.out.join("report.json"), &report)?;
    write_json(&o.out.join("timings.json"), &timings)?;
    madiff_files::write_atomic(&o.out.join("report.md"), markdown(&report, &timings, &images).as_bytes())?;
    Ok((report, timings))
}

/// Whether a method needs the demo's goal detector trained for it.
fn needs_goal(c: &TrainConfig) -> bool {
    c.features.goal.enabled && c.features.goal.weights.is_none()
}

/// Trains the goal detector once, with the first method's settings and seed, when a method
/// needs one: every method that looks at the frame then loads it, so all of them see the same
/// located goals. Returns its validation summary and the weights file.
fn goal_stage(
    o: &DemoOptions,
    configs: &[(String, TrainConfig)],
    train: &[Clip],
    val: &[Clip],
) -> Result<Option<(serde_json::Value, String)>> {
    let Some((_, first)) = configs.iter().find(|(_, c)| needs_goal(c)) else { return Ok(None) };
    let dir = o.out.join("goal");
    std::fs::create_dir_all(&dir).map_err(|e| TrainError::io(&dir, e))?;
    let exp = Experiment::new(first, &o.device, true)?;
    let Some(det) = exp.goal() else { return Ok(None) };
    let opts = exp.prepare_options();
    let (tp, vp) = (prepare_clips(train, &opts)?, prepare_clips(val, &opts)?);
    let r = madiff_train::goal::fit(det, exp.seeds(), &tp, &vp, &dir, o.progress)?;
    tracing::info!(val_error = r.val_error, mean_goal = r.val_mean_goal_error, "goal detector trained");
    let summary = serde_json::json!({
        "val_error": r.val_error,
        "val_mean_goal_error": r.val_mean_goal_error,
        "train_error": r.train_error,
        "chosen_candidate": r.chosen_candidate,
    });
    Ok(Some((summary, dir.join("goal.safetensors").display().to_string())))
}

/// Writes `v` as pretty JSON with a final newline, atomically.
fn write_json<T: serde::Serialize>(path: &std::path::Path, v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|e| TrainError::input(path, "json", e.to_string()))?;
    Ok(madiff_files::write_atomic(path, format!("{text}\n").as_bytes())?)
}

fn score_or_default(clips: &[Clip], preds: &[Prediction], opts: &EvalOptions) -> Result<MetricSet> {
    if clips.is_empty() {
        return Ok(MetricSet::default());
    }
    Ok(score(clips, preds, opts)?.overall)
}
