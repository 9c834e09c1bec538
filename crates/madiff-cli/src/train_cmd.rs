//! `madiff train | eval | predict | report`: argument parsing over `madiff_train::commands` and `madiff_experiment::runs`.

use anyhow::Context;
use clap::Args;
use madiff_experiment::dataset::{parse_format, parse_split};
use madiff_experiment::runs::{self, EvalRunOptions};
use madiff_train::commands;
use std::path::PathBuf;
use std::process::ExitCode;

/// `madiff train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Experiment definition (TOML; see configs/).
    #[arg(long)]
    config: PathBuf,
    /// Dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Dataset format (auto: synth if DIR/synth_manifest.json exists, else egopat3d).
    #[arg(long, default_value = "auto")]
    format: String,
    /// Run folder (checkpoints, metrics.jsonl, loss.png).
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out exactly where it stopped.
    #[arg(long)]
    resume: bool,
    /// Start from the weights of this checkpoint (a madiff .safetensors, a run folder, or an
    /// official checkpoint_N.pth.tar) instead of the seeded initialisation; it must hold the
    /// experiment's architecture.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Where the model runs: cpu, cuda or cuda:N (a build with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Train and validate on the usable clips when some cannot be used (homographies not
    /// invertible, non-finite waypoints, missing frames …), naming those left out; without it,
    /// such clips stop the run before it starts, all named in one error.
    #[arg(long)]
    skip_bad_clips: bool,
}

/// `madiff eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Run folder (best.safetensors, else last.safetensors) or a checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Dataset format.
    #[arg(long, default_value = "auto")]
    format: String,
    /// Split: train, val, test, test_unseen (alias test_novel).
    #[arg(long, default_value = "test")]
    split: String,
    /// Samples per clip.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Best-of-K instead of the mean over samples.
    #[arg(long)]
    best_of_k: bool,
    /// Reproduce a peer's bug: `oct-swap` (OCT's swapped ADE/FDE), `usst-concat` (USST's
    /// pre-fix concatenated ADE and single-point FDE). Repeatable.
    #[arg(long)]
    compat: Vec<String>,
    /// Sampling seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the full report as JSON (otherwise a table).
    #[arg(long)]
    json: bool,
    /// Override the run's sampler: ddpm (official skipped-step ancestral) or ddim (η = 0).
    #[arg(long)]
    sampler: Option<String>,
    /// Override the run's sampling gap (333: t = 999, 666, 333, 0).
    #[arg(long)]
    gap: Option<usize>,
    /// Override the run's sampling temperature (scale of the sampler's noise; 1 = official).
    #[arg(long)]
    temperature: Option<f64>,
    /// Where the model runs: cpu, cuda or cuda:N (a build with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Score the usable clips when some cannot be used, naming those left out (also in
    /// `eval-<split>.json`'s `left_out`); without it, such clips stop the evaluation, all
    /// named in one error.
    #[arg(long)]
    skip_bad_clips: bool,
}

/// `madiff predict`.
#[derive(Args)]
pub struct PredictArgs {
    /// Run folder or checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// A clip: a folder in the user layout (frames + waypoints.csv), or a dataset root with --id.
    #[arg(long, required_unless_present = "video", conflicts_with = "video")]
    clip: Option<PathBuf>,
    /// A video of your own: hands tracked, egomotion estimated, a forecast at every keyframe;
    /// writes predictions.json and an overlay video (overlay.mp4, or overlay.gif with --gif).
    #[arg(long)]
    video: Option<PathBuf>,
    /// With --video: a keyframe every N frames.
    #[arg(long, default_value_t = 4, conflicts_with = "clip")]
    every: usize,
    /// With --video: frames between two observed waypoints.
    #[arg(long, default_value_t = 1, conflicts_with = "clip")]
    stride: usize,
    /// With --video: the overlay as an animated GIF instead of MP4.
    #[arg(long, conflicts_with = "clip")]
    gif: bool,
    /// With --video: folder of the hand models (default: as installed, see `madiff hands --help`).
    #[arg(long, conflicts_with = "clip")]
    models: Option<PathBuf>,
    /// Clip id inside a dataset root (with --format and --split).
    #[arg(long, conflicts_with = "video")]
    id: Option<String>,
    /// Dataset format of --clip (user for a single clip folder).
    #[arg(long, default_value = "user", conflicts_with = "video")]
    format: String,
    /// Split holding --id.
    #[arg(long, default_value = "test", conflicts_with = "video")]
    split: String,
    /// Samples.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Sampling seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (predictions.json and one PNG per clip).
    #[arg(long)]
    out: PathBuf,
    /// Where the model runs: cpu, cuda or cuda:N (a build with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// `madiff report`.
#[derive(Args)]
pub struct ReportArgs {
    /// Run folders with an `eval-<split>.json` each, or `madiff demo` folders (their
    /// `report.json`); `LABEL=PATH` pools a run under LABEL instead of its method's name.
    runs: Vec<String>,
    /// Which evaluation to tabulate (for a demo report: test or test_unseen).
    #[arg(long, default_value = "test")]
    split: String,
}

/// Runs `madiff train`.
pub fn train(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let format = parse_format(&a.format, &a.data)?;
    let (s, left_out) = commands::train_run_checked(
        &a.config,
        format,
        &a.data,
        &a.out,
        a.resume,
        true,
        &madiff_model::parse_device(&a.device)?,
        a.skip_bad_clips,
        a.init.as_deref(),
    )?;
    report_left_out("train", &left_out);
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(ExitCode::SUCCESS)
}

/// Names the clips `--skip-bad-clips` left out, and how many, on stderr.
fn report_left_out(command: &str, left_out: &[madiff_experiment::bad_clips::BadClip]) {
    for b in left_out {
        eprintln!("madiff {command}: left out {}: {}", b.id, b.reason);
    }
    if !left_out.is_empty() {
        eprintln!("madiff {command}: --skip-bad-clips left out {} clips", left_out.len());
    }
}

/// Runs `madiff eval`.
pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let format = parse_format(&a.format, &a.data)?;
    let split = parse_split(&a.split, &a.data)?;
    let mut metrics = madiff_eval::EvalOptions::default();
    if a.best_of_k {
        metrics.reduction = madiff_eval::SampleReduction::BestOfK;
    }
    for c in &a.compat {
        match c.as_str() {
            "oct-swap" => metrics.compat.oct_swapped_ade_fde = true,
            "usst-concat" => metrics.compat.usst_concatenated = true,
            other => anyhow::bail!("--compat {other}: expected oct-swap or usst-concat"),
        }
    }
    let o = EvalRunOptions {
        samples: a.samples,
        seed: a.seed,
        metrics,
        cvh: true,
        progress: !a.json,
        sampler: a.sampler.as_deref().map(str::parse).transpose().map_err(anyhow::Error::msg)?,
        gap: a.gap,
        temperature: a.temperature,
    };
    let out = runs::eval_run_checked(
        &a.checkpoint,
        format,
        &a.data,
        split,
        &a.split,
        &o,
        &madiff_model::parse_device(&a.device)?,
        a.skip_bad_clips,
    )?;
    report_left_out("eval", &out.left_out);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let rows: Vec<_> = out.methods.iter().map(|(k, r)| (k.clone(), r.overall)).collect();
        print!("{}", madiff_experiment::report::markdown_table(&rows));
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `madiff predict`.
pub fn predict(a: PredictArgs) -> anyhow::Result<ExitCode> {
    let device = madiff_model::parse_device(&a.device)?;
    if let Some(video) = &a.video {
        return predict_video(&a, video, &device);
    }
    let clip = a.clip.as_ref().context("give --clip or --video")?;
    let format = parse_format(&a.format, clip)?;
    let split = parse_split(&a.split, clip)?;
    let mut clips = madiff_experiment::dataset::load_split(format, clip, split)?;
    if let Some(id) = &a.id {
        clips.retain(|c| &c.id == id);
        anyhow::ensure!(!clips.is_empty(), "{}: no clip with id {id} in split {}", clip.display(), a.split);
    }
    let preds = runs::predict_run(&a.checkpoint, &clips, a.samples, a.seed, &a.out, &device)
        .with_context(|| format!("predicting {}", clip.display()))?;
    println!("{}", serde_json::to_string_pretty(&preds)?);
    Ok(ExitCode::SUCCESS)
}

/// `madiff predict --video`: the own-video pipeline; prints a summary.
fn predict_video(
    a: &PredictArgs,
    video: &std::path::Path,
    device: &candle_core::Device,
) -> anyhow::Result<ExitCode> {
    let provider = if device.is_cpu() {
        madiff_vision::Provider::Cpu
    } else {
        madiff_vision::Provider::parse(&a.device)?
    };
    let opts = madiff_video::VideoOptions {
        forecast: madiff_video::forecast::ForecastOptions {
            every: a.every,
            stride: a.stride,
            samples: a.samples,
            seed: a.seed,
            min_coverage: 0.5,
        },
        overlay: if a.gif { "overlay.gif".into() } else { "overlay.mp4".into() },
        pair: madiff_geometry::PairParams::default(),
        models: a.models.clone(),
        provider,
        progress: true,
    };
    let p = madiff_video::predict_video(&a.checkpoint, video, &opts, &a.out, device)
        .with_context(|| format!("predicting {}", video.display()))?;
    let summary = serde_json::json!({
        "frames": p.frames,
        "tracked_frames": p.tracked_frames,
        "estimated_homographies": p.estimated_homographies,
        "keyframes": p.keyframes.len(),
        "skipped_keyframes": p.skipped.len(),
        "window": p.window,
        "median_latency_ms": p.median_latency,
        "predictions": a.out.join("predictions.json"),
        "overlay": a.out.join(&opts.overlay),
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}

/// Runs `madiff report`.
pub fn report(a: ReportArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(!a.runs.is_empty(), "give at least one run folder");
    print!("{}", runs::report_table(&a.runs, &a.split)?);
    Ok(ExitCode::SUCCESS)
}
