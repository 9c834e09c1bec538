//! The methods the demo compares, their experiment files, and training them side by side.

use crate::options::DemoOptions;
use crate::world::Worlds;
use madiff_eval::Prediction;
use madiff_experiment::config::{Method, TrainConfig};
use madiff_experiment::predictions::predict_prepared;
use madiff_experiment::prepare::prepare_clips;
use madiff_experiment::{Experiment, Result};
use madiff_train::trainer::{train, TrainOptions, TrainSummary};
use std::path::{Path, PathBuf};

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
    // 30 epochs: on the egocentric world's validation clips Seq2Seq is best at epochs 20-40
    // and then overfits (seeds 1-3 at 75 epochs: best validation ADE at epochs 40, 25, 20).
    ("seq2seq", "method = \"seq2seq\"\n[optim]\nepochs = 30\n"),
];

/// The methods a plain `madiff demo` trains: MADiff, what it is without egomotion (v1) and the
/// strongest baseline (Seq2Seq); CVH always runs. Trajectory-only, the other ablations and the
/// other denoisers run with `--all-methods` (each would take the default run further past 15
/// minutes on 2 cores with three seeds).
pub const DEFAULT_METHODS: &[&str] = &["madiff", "v1_no_egomotion", "seq2seq"];

/// The names [`DemoOptions::methods`] takes: those of [`METHODS`], and `cvh` (the baseline,
/// which always runs).
pub fn known_methods() -> Vec<&'static str> {
    METHODS.iter().map(|(n, _)| *n).chain(["cvh"]).collect()
}

/// A MADiff variant of the user's own: [`BASE_CONFIG`] with the TOML `overlay` on top (as
/// each of [`METHODS`] is), trained and reported beside the methods under `name`.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// The name the report gives it (letters, digits, `_` and `-`; not a method's name).
    pub name: String,
    /// The TOML layered on the base experiment.
    pub overlay: String,
    /// The file the overlay came from (named in errors).
    pub path: PathBuf,
}

impl Variant {
    /// Reads `NAME=FILE`: the name, and the overlay in FILE.
    pub fn parse(arg: &str) -> Result<Self> {
        let bad = |msg: String| madiff_experiment::TrainError::input("madiff demo", "variant", msg);
        let Some((name, file)) = arg.split_once('=') else {
            return Err(bad(format!(
                "{arg:?} is not NAME=FILE (a name, then a TOML overlay of configs/demo/base.toml)"
            )));
        };
        let path = PathBuf::from(file);
        let overlay = std::fs::read_to_string(&path).map_err(|e| {
            madiff_experiment::TrainError::input_from(
                &path,
                "variant",
                format!("variant {name:?}: cannot read the overlay"),
                e,
            )
        })?;
        Ok(Self { name: name.to_string(), overlay, path })
    }
}

/// Refuses a method name that is not one of [`known_methods`], and a variant name that is
/// empty, repeated, a method's, or not made of letters, digits, `_` and `-`, naming it.
pub fn check_methods(o: &DemoOptions) -> Result<()> {
    let known = known_methods();
    let bad = |field: &str, msg: String| Err(madiff_experiment::TrainError::input("madiff demo", field, msg));
    if let Some(m) = o.methods.iter().find(|m| !known.contains(&m.as_str())) {
        return bad("methods", format!("unknown method {m:?}: the demo's methods are {}", known.join(", ")));
    }
    for (i, v) in o.variants.iter().enumerate() {
        let n = &v.name;
        if n.is_empty() || !n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return bad(
                "variant",
                format!("variant name {n:?} (from {}): use letters, digits, `_` and `-`", v.path.display()),
            );
        }
        if known.contains(&n.as_str()) {
            return bad("variant", format!("variant name {n:?} is one of the demo's methods; pick another"));
        }
        if o.variants[..i].iter().any(|w| &w.name == n) {
            return bad("variant", format!("variant name {n:?} is given twice"));
        }
    }
    Ok(())
}

/// The experiment configurations of the variants of `o` (first: each is a MADiff-sized run),
/// then of the methods it asks for, in [`METHODS`] order, with the first seed; an error for an
/// unknown or clashing name ([`check_methods`]) or a bad overlay (naming its file).
pub fn configs(o: &DemoOptions) -> Result<Vec<(String, TrainConfig)>> {
    check_methods(o)?;
    let wanted = |name: &str| match (o.methods.is_empty(), o.all_methods) {
        (false, _) => o.methods.iter().any(|m| m == name),
        (true, true) => true,
        (true, false) => DEFAULT_METHODS.contains(&name),
    };
    let base = Path::new("configs/demo/base.toml");
    let variants = o.variants.iter().map(|v| (v.name.as_str(), v.overlay.as_str(), v.path.as_path()));
    let methods = METHODS.iter().filter(|(n, _)| wanted(n)).map(|&(n, overlay)| (n, overlay, base));
    variants
        .chain(methods)
        .map(|(name, overlay, path)| {
            let mut cfg = TrainConfig::from_toml_layers(&[BASE_CONFIG, overlay], path)?;
            cfg.seed = o.seed;
            cfg.run.max_len = o.frames.min(cfg.model.max_positions);
            if let Some(e) = o.epochs {
                cfg.optim.epochs = e;
            }
            Ok((name.to_string(), cfg))
        })
        .collect()
}

/// The training seeds of `o`: `seed`, `seed + 1`, … (`seeds` of them, at least one).
pub fn seeds(o: &DemoOptions) -> Vec<u64> {
    (0..o.seeds.max(1) as u64).map(|k| o.seed + k).collect()
}

/// One training run of the demo: a method with one seed, and its run folder.
pub struct Job {
    /// The method's name.
    pub method: String,
    /// The training seed.
    pub seed: u64,
    /// The method's configuration with that seed.
    pub cfg: TrainConfig,
    /// `runs/<method>` for the first seed (the run the README's commands load),
    /// `runs/seed-<S>/<method>` for the others.
    pub run: std::path::PathBuf,
}

/// Every method of `configs` with every seed of `o`, the longest methods first (the order of
/// [`METHODS`]) and each method's seeds together, so that no worker is left with a long run
/// while the other idles.
pub fn jobs(o: &DemoOptions, configs: &[(String, TrainConfig)]) -> Vec<Job> {
    let seeds = seeds(o);
    let mut out = Vec::new();
    for (name, cfg) in configs {
        for &seed in &seeds {
            let mut cfg = cfg.clone();
            cfg.seed = seed;
            let run = match seed == o.seed {
                true => o.out.join("runs").join(name),
                false => o.out.join("runs").join(format!("seed-{seed}")).join(name),
            };
            out.push(Job { method: name.clone(), seed, cfg, run });
        }
    }
    out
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

/// Trains every job and predicts the test clips with its best validated weights.
///
/// The demo's models are small enough that one core runs each at full speed (threading
/// overhead exceeds the work), so up to `workers` methods train at once, each in a
/// single-threaded pool of its own: every result is the one a sequential, single-threaded run
/// gives. Results come back in `jobs` order.
pub fn train_all(
    jobs: &[Job],
    o: &DemoOptions,
    worlds: &Worlds,
    workers: usize,
    on_done: &(dyn Fn(&str) + Sync),
) -> Result<Vec<Trained>> {
    // Each worker takes the next method in list order (FIFO) and trains it to the end on a
    // single-threaded pool of its own.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<Trained>>>> =
        jobs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..workers.clamp(1, jobs.len().max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let (Some(job), Some(slot)) = (jobs.get(i), slots.get(i)) else { break };
                let name = &job.method;
                tracing::info!(method = %name, seed = job.seed, "training");
                let run = || train_and_predict(job, o, worlds);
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
        .zip(jobs)
        .map(|(m, job)| {
            m.into_inner().unwrap_or_else(|e| e.into_inner()).unwrap_or_else(|| {
                Err(madiff_experiment::TrainError::input(
                    &job.run,
                    &job.method,
                    "the method's run did not finish",
                ))
            })
        })
        .collect()
}

fn train_and_predict(job: &Job, o: &DemoOptions, w: &Worlds) -> Result<Trained> {
    let cfg = &job.cfg;
    let mut exp = Experiment::new(cfg, &o.device, true)?;
    let opts = exp.prepare_options();
    let (tp, vp) = (prepare_clips(&w.train, &opts)?, prepare_clips(&w.val, &opts)?);
    let run = &job.run;
    let summary = train(
        &mut exp,
        &tp,
        &vp,
        run,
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
        let names = |o: &DemoOptions| configs(o).unwrap().into_iter().map(|(n, _)| n).collect::<Vec<_>>();
        let plain = names(&DemoOptions::default());
        assert_eq!(plain.len(), DEFAULT_METHODS.len());
        assert!(DEFAULT_METHODS.iter().all(|m| plain.iter().any(|n| n == m)));
        assert_eq!(names(&DemoOptions { all_methods: true, ..DemoOptions::default() }).len(), METHODS.len());
    }

    #[test]
    fn variants_train_first_on_the_base_with_their_overlay_and_bad_ones_are_named() {
        let dir = std::env::temp_dir().join(format!("madiff-variant-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("guided.toml");
        std::fs::write(&file, "[model]\nvisual_guidance = true\n[optim]\nepochs = 7\n").unwrap();
        let v = Variant::parse(&format!("guided={}", file.display())).unwrap();
        let o = DemoOptions {
            methods: vec!["madiff".into()],
            variants: vec![v.clone()],
            ..DemoOptions::default()
        };
        let cfgs = configs(&o).unwrap();
        let names: Vec<&str> = cfgs.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["guided", "madiff"]);
        let (guided, plain) = (&cfgs[0].1, &cfgs[1].1);
        assert!(guided.model.visual_guidance && !plain.model.visual_guidance);
        assert_eq!((guided.optim.epochs, guided.model.hidden), (7, plain.model.hidden));
        assert_eq!(guided.optim.lr, plain.optim.lr, "the base's other keys stay");
        // Bad variants, each named.
        let with = |v: Variant| DemoOptions { variants: vec![v], ..DemoOptions::default() };
        for (name, why) in
            [("madiff", "one of the demo's methods"), ("a b", "letters, digits"), ("", "letters")]
        {
            let e = configs(&with(Variant { name: name.into(), ..v.clone() })).err().unwrap().to_string();
            assert!(e.contains(why), "{name:?}: {e}");
        }
        let twice = DemoOptions { variants: vec![v.clone(), v.clone()], ..DemoOptions::default() };
        assert!(configs(&twice).err().unwrap().to_string().contains("twice"));
        std::fs::write(&file, "[model]\nvisual_guidanse = true\n").unwrap();
        let typo = Variant::parse(&format!("guided={}", file.display())).unwrap();
        let e = configs(&with(typo)).err().unwrap().to_string();
        assert!(e.contains("visual_guidanse") && e.contains("guided.toml"), "{e}");
        assert!(Variant::parse("no-equals-sign").err().unwrap().to_string().contains("NAME=FILE"));
        let e =
            Variant::parse(&format!("x={}", dir.join("missing.toml").display())).err().unwrap().to_string();
        assert!(e.contains("missing.toml"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_method_runs_once_per_seed_and_the_first_seed_keeps_the_plain_folder() {
        let o = DemoOptions {
            seeds: 3,
            seed: 5,
            methods: vec!["madiff".into(), "seq2seq".into()],
            ..DemoOptions::default()
        };
        let jobs = jobs(&o, &configs(&o).unwrap());
        let got: Vec<(String, u64, u64)> =
            jobs.iter().map(|j| (j.method.clone(), j.seed, j.cfg.seed)).collect();
        let want: Vec<(String, u64, u64)> =
            ["madiff", "seq2seq"].iter().flat_map(|m| (5..8).map(move |s| (m.to_string(), s, s))).collect();
        assert_eq!(got, want);
        assert_eq!(jobs[0].run, o.out.join("runs/madiff"));
        assert_eq!(jobs[1].run, o.out.join("runs/seed-6/madiff"));
        assert_eq!(seeds(&DemoOptions { seeds: 0, ..DemoOptions::default() }), vec![1]);
    }
}
