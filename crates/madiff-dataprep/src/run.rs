//! The run loop: this shard's jobs in parallel, finished outputs skipped, one clip's failure
//! (an error or a panic) recorded and never stopping the others, a progress bar with clips/s and
//! an ETA, and the JSON failure report.

use super::jobs::{split_jobs, Job, JobInput};
use super::work::{hand_masks, homographies, track_hands};
use super::{DatasetPrepOptions, DatasetPrepSummary, PairTotals};
use madiff_experiment::error::{Result, TrainError};
use madiff_geometry::PairCounts;
use madiff_vision::hands::{load_tracker, HandTracker};
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// One clip that could not be prepared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Failure {
    /// The job's [`Job::clip`].
    pub clip: String,
    /// Why, with the file at fault.
    pub reason: String,
}

/// What happened to one job.
enum Outcome {
    /// Every requested output already existed.
    Skipped,
    /// At least one output was written (with the pair counts of a homography stack written).
    Written(Option<PairCounts>),
}

/// A clip whose homography stack has failed or rejected pairs (written as their stand-ins).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BadPairs {
    /// The job's [`Job::clip`].
    pub clip: String,
    /// Its pair counts.
    #[serde(flatten)]
    pub counts: PairCounts,
}

/// The report file: this shard's counts and failures (no timings, so reruns compare equal).
#[derive(Serialize)]
struct Report<'a> {
    format: &'a str,
    split: &'a str,
    shard: String,
    jobs: usize,
    written: usize,
    skipped: usize,
    failed: &'a [Failure],
    pairs: &'a PairTotals,
}

fn ensure_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => std::fs::create_dir_all(d).map_err(|e| TrainError::io(d, e)),
        _ => Ok(()),
    }
}

/// A worker's models, loaded on first use.
#[derive(Default)]
struct Slot {
    tracker: Option<HandTracker>,
    net: Option<super::work::FrameNet>,
}

fn run_job(input: &JobInput, opts: &DatasetPrepOptions, slot: &mut Slot) -> Result<Outcome> {
    let mut wrote = false;
    let mut counts = None;
    if opts.hands && !input.hands.is_file() {
        if slot.tracker.is_none() {
            let t = &opts.tracker;
            slot.tracker = Some(load_tracker(t.models.as_deref(), t.provider, 1, t.config.clone())?);
        }
        ensure_parent(&input.hands)?;
        track_hands(input, &opts.root, slot.tracker.as_mut().expect("loaded above"))?;
        wrote = true;
    }
    if let Some(f) = &opts.features {
        let out = input.features.as_ref().ok_or_else(|| {
            TrainError::input(
                &opts.root,
                "--features",
                format!("the {} loaders read no per-frame features", opts.format_name),
            )
        })?;
        if !out.is_file() {
            if slot.net.is_none() {
                slot.net = Some(super::work::FrameNet::load(f)?);
            }
            ensure_parent(out)?;
            super::work::feature_maps(input, out, slot.net.as_mut().expect("loaded above"))?;
            wrote = true;
        }
    }
    if opts.homographies && !input.homographies.is_file() {
        let masks = if input.hands.is_file() { hand_masks(&input.hands)? } else { Default::default() };
        ensure_parent(&input.homographies)?;
        counts = Some(homographies(input, &opts.pair, &masks)?);
        wrote = true;
    }
    Ok(if wrote { Outcome::Written(counts) } else { Outcome::Skipped })
}

impl PairTotals {
    /// Adds one written stack's counts.
    fn add(&mut self, clip: &str, c: PairCounts) {
        self.pairs += c.pairs;
        self.failed += c.failed;
        self.rejected += c.rejected;
        self.interpolated += c.interpolated;
        if c.failed + c.rejected > 0 {
            self.clips.push(BadPairs { clip: clip.to_string(), counts: c });
        }
    }
}

/// Runs one job, turning an error or a panic into a failure.
fn guarded(job: &Job, opts: &DatasetPrepOptions, slot: &mut Slot) -> std::result::Result<Outcome, Failure> {
    let fail = |reason: String| Failure { clip: job.clip.clone(), reason };
    let input = job.input.as_ref().map_err(|r| fail(r.clone()))?;
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_job(input, opts, slot))) {
        Ok(Ok(o)) => Ok(o),
        Ok(Err(e)) => Err(fail(format!("{e}"))),
        Err(panic) => {
            // The tracker may be mid-track; the next job starts from a fresh one.
            slot.tracker = None;
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            Err(fail(format!("internal error: {what}")))
        }
    }
}

/// Prepares this shard's part of the split (see [`DatasetPrepOptions`]).
pub fn prepare_dataset(opts: &DatasetPrepOptions) -> Result<DatasetPrepSummary> {
    let started = Instant::now();
    let all = split_jobs(opts.format, &opts.root, opts.split, &opts.load)?;
    let mine: Vec<&Job> =
        all.iter().enumerate().filter(|(k, _)| opts.shard.owns(*k)).map(|(_, j)| j).collect();
    tracing::info!(
        split = opts.split.name(),
        shard = %opts.shard,
        jobs = mine.len(),
        of = all.len(),
        "preparing"
    );
    let bar = madiff_experiment::progress::bar(
        mine.len() as u64,
        opts.progress,
        "prepare {bar:30} {pos}/{len} clips {per_sec} ETA {eta} {msg}",
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.workers)
        .build()
        .map_err(|e| TrainError::input("--jobs", "threads", e.to_string()))?;
    let outcomes: Vec<std::result::Result<Outcome, Failure>> = pool.install(|| {
        mine.par_iter()
            .map_init(Slot::default, |slot, job| {
                let r = guarded(job, opts, slot);
                if let Err(f) = &r {
                    tracing::warn!(clip = %f.clip, "{}", f.reason);
                    bar.set_message("(failures are listed in the report)");
                }
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let (mut written, mut skipped, mut failed) = (0, 0, Vec::new());
    let mut pairs = PairTotals::default();
    for (o, job) in outcomes.into_iter().zip(&mine) {
        match o {
            Ok(Outcome::Written(counts)) => {
                written += 1;
                if let Some(c) = counts {
                    pairs.add(&job.clip, c);
                }
            }
            Ok(Outcome::Skipped) => skipped += 1,
            Err(f) => failed.push(f),
        }
    }
    let report_path = opts
        .report
        .clone()
        .unwrap_or_else(|| opts.root.join(format!("prepare-report{}.json", opts.shard.suffix())));
    let report = Report {
        format: &opts.format_name,
        split: opts.split.name(),
        shard: opts.shard.to_string(),
        jobs: mine.len(),
        written,
        skipped,
        failed: &failed,
        pairs: &pairs,
    };
    let json = serde_json::to_vec_pretty(&report)
        .map_err(|e| TrainError::input_from(&report_path, "(json)", "cannot serialise the report", e))?;
    ensure_parent(&report_path)?;
    madiff_files::write_atomic(&report_path, &json)?;
    Ok(DatasetPrepSummary {
        split_jobs: all.len(),
        jobs: mine.len(),
        written,
        skipped,
        failed,
        pairs,
        seconds: started.elapsed().as_secs_f64(),
        report: report_path,
    })
}
