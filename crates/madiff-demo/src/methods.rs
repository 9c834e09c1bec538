//! The methods the demo compares, their experiment files, and training them side by side.

use crate::options::DemoOptions;
use crate::world::Worlds;
use madiff_eval::Prediction;
use madiff_experiment::config::{Method, TrainConfig};
use madiff_experiment::predictions::predict_prepared;
use madiff_experiment::prepare::prepare_clips;
use madiff_experiment::{Experiment, Result};
use madiff_train::trainer::{train, TrainOptions, TrainSummary};
use std::path::Path;

/// The demo's base experiment (`configs/demo/base.toml`).
pub const BASE_CONFIG: &str = include_str!("../../../configs/demo/base.toml");

/// The methods the demo trains: name and the TOML overlay on [`BASE_CONFIG`]. Listed from the
/// longest run to the shortest (the bidirectional scan costs about 1.4× full MADiff, Seq2Seq
/// 0.6×): runs start in this order, so no worker is left with a long run while the other idles.
pub const METHODS: &[(&str, &str)] = &[
    ("v4_bidirectional", "[model]\nscan = \"bidirectional\"\n"),
    ("madiff", ""),
    ("v1_no_egomotion", "[model]\nmotion_fusion = \"none\"\n"),
    ("v2_early_fusion", "[model]\nmotion_fusion = \"early\"\n"),
    ("v3_sum_fusion", "[model]\nmotion_fusion = \"sum\"\n"),
    ("mlp_denoiser", "[model]\ndenoiser = \"mlp\"\n"),
    ("transformer_denoiser", "[model]\ndenoiser = \"transformer\"\n"),
    (
        "trajectory_only",
        "[model]\nuse_visual = false\n[features]\nsource = \"none\"\n[features.goal]\nenabled = false\n",
    ),
    ("seq2seq", "method = \"seq2seq\"\n"),
];

/// The names [`DemoOptions::methods`] takes: those of [`METHODS`], and `cvh` (the baseline,
/// which always runs).
pub fn known_methods() -> Vec<&'static str> {
    METHODS.iter().map(|(n, _)| *n).chain(["cvh"]).collect()
}

/// Refuses a method name that is not one of [`known_methods`], naming it and the known ones.
pub fn check_methods(o: &DemoOptions) -> Result<()> {
    let known = known_methods();
    match o.methods.iter().find(|m| !known.contains(&m.as_str())) {
        Some(bad) => Err(madiff_experiment::TrainError::input(
            "madiff demo",
            "methods",
            format!("unknown method {bad:?}: the demo's methods are {}", known.join(", ")),
        )),
        None => Ok(()),
    }
}

/// The experiment configurations of the methods `o` asks for, in [`METHODS`] order; an error
/// for an unknown name ([`check_methods`]).
pub fn configs(o: &DemoOptions) -> Result<Vec<(String, TrainConfig)>> {
    check_methods(o)?;
    let wanted = |name: &str| o.methods.is_empty() || o.methods.iter().any(|m| m == name);
    METHODS
        .iter()
        .filter(|(n, _)| wanted(n))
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
        .collect()
}

/// What one method's run gives the report.
pub struct Trained {
    /// The training run's summary (loss curve, throughput).
    pub summary: TrainSummary,
    /// Predictions on the seen test scenes.
    pub seen: Vec<Prediction>,
    /// Predictions on the unseen test scenes.
    pub unseen: Vec<Prediction>,
    /// Learned parameters.
    pub params: usize,
}

/// Trains every configuration and predicts the test clips with its best validated weights.
///
/// The demo's models are small enough that one core runs each at full speed (threading
/// overhead exceeds the work), so up to `workers` methods train at once, each in a
/// single-threaded pool of its own: every result is the one a sequential, single-threaded run
/// gives. Results come back in `configs` order.
pub fn train_all(
    configs: &[(String, TrainConfig)],
    o: &DemoOptions,
    worlds: &Worlds,
    workers: usize,
    on_done: &(dyn Fn(&str) + Sync),
) -> Result<Vec<Trained>> {
    // Each worker takes the next method in list order (FIFO) and trains it to the end on a
    // single-threaded pool of its own.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<Trained>>>> =
        configs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.clamp(1, configs.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let (Some((name, cfg)), Some(slot)) = (configs.get(i), slots.get(i)) else { break };
                tracing::info!(method = %name, "training");
                let run = || train_and_predict(cfg, name, o, worlds);
                let r = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
                    Ok(single) => single.install(run),
                    Err(_) => run(),
                };
                on_done(name);
                *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
    });
    slots
        .into_iter()
        .zip(configs)
        .map(|(m, (name, _))| {
            m.into_inner().unwrap_or_else(|e| e.into_inner()).unwrap_or_else(|| {
                Err(madiff_experiment::TrainError::input(&o.out, name, "the method's run did not finish"))
            })
        })
        .collect()
}

fn train_and_predict(cfg: &TrainConfig, name: &str, o: &DemoOptions, w: &Worlds) -> Result<Trained> {
    let mut exp = Experiment::new(cfg, &o.device, true)?;
    let opts = exp.prepare_options();
    let (tp, vp) = (prepare_clips(&w.train, &opts)?, prepare_clips(&w.val, &opts)?);
    let run = o.out.join("runs").join(name);
    let summary = train(
        &mut exp,
        &tp,
        &vp,
        &run,
        &TrainOptions { resume: false, progress: false, stop_after: None, frame_size: o.size },
    )?;
    // Score the best validated parameters, as a user of `madiff eval RUN` would.
    let best = run.join("best.safetensors");
    let exp = if best.exists() { Experiment::load(&best, &o.device, false)?.0 } else { exp };
    let k = if cfg.method == Method::Seq2seq { 1 } else { o.samples };
    let sp = prepare_clips(&w.seen, &opts)?;
    let up = prepare_clips(&w.unseen, &opts)?;
    let seeds = exp.seeds();
    let seen = predict_prepared(&exp, &w.seen, &sp, k, seeds.stream("demo.test_seen"), false)?;
    let unseen = predict_prepared(&exp, &w.unseen, &up, k, seeds.stream("demo.test_unseen"), false)?;
    Ok(Trained { summary, seen, unseen, params: exp.store.num_params() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_method_is_refused_naming_the_known_ones() {
        let o = DemoOptions { methods: vec!["madiff".into(), "madif".into()], ..DemoOptions::default() };
        let e = configs(&o).err().expect("an unknown method is an error").to_string();
        assert!(e.contains("\"madif\""), "{e}");
        for (name, _) in METHODS {
            assert!(e.contains(name), "{e} does not name {name}");
        }
        assert!(e.contains("cvh"), "{e}");
    }

    #[test]
    fn known_methods_select_their_configs_in_list_order() {
        let o = DemoOptions {
            methods: vec!["seq2seq".into(), "cvh".into(), "madiff".into()],
            ..DemoOptions::default()
        };
        let names: Vec<String> = configs(&o).unwrap().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["madiff", "seq2seq"]);
        assert_eq!(configs(&DemoOptions::default()).unwrap().len(), METHODS.len());
    }
}
