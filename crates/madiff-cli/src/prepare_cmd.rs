//! `madiff prepare`: the files the official loaders read (motion files, EK's homography cache,
//! hand tracks), computed from a raw dataset split, resumably and in shards
//! (`madiff_dataprep`; usage in `docs/prepare.md`).

use crate::homography_cmd::EstimateOpts;
use anyhow::bail;
use madiff_data::{Format, LoadOptions, Split};
use madiff_dataprep::{prepare_dataset, DatasetPrepOptions, FeatureSettings, Shard, TrackerSettings};
use madiff_experiment::config::{FeatureKind, TrainConfig};
use madiff_vision::Provider;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `madiff prepare`.
#[derive(clap::Args)]
pub struct PrepareArgs {
    /// Dataset layout: egopat3d, h2o, ek100, ek55, egtea or synth.
    #[arg(long)]
    format: String,
    /// Dataset root.
    #[arg(long)]
    root: PathBuf,
    /// Split to prepare (train, val, test, test_unseen).
    #[arg(long)]
    split: String,
    /// Write the homography stacks where the format's official loader reads them.
    #[arg(long)]
    homographies: bool,
    /// Track hands into `<root>/hands/<clip>.json` (and mask them out of the homographies).
    #[arg(long)]
    hands: bool,
    /// Write every frame's feature map of this frozen source into `<root>/glip_feats/` (the
    /// official naming; (F, C, 7, 12) float32): `mobilenet_v2` (torchvision's ImageNet weights),
    /// `handfeat` (the palm detector's 256-channel hand-aware map) or `onnx` (the model of
    /// --config's `[features.onnx]`, C = its `channels`).
    #[arg(long, value_name = "SOURCE")]
    features: Option<String>,
    /// With --features onnx: the experiment file whose `[features]` has `source = "onnx"`; its
    /// `[features.onnx]` and `input_size` are used as training uses them (relative paths from
    /// the current folder).
    #[arg(long, value_name = "EXPERIMENT.toml")]
    config: Option<PathBuf>,
    /// With --features mobilenet_v2: the map, `stride32` (1280 channels, the default) or
    /// `stride16` (96, pooled to 7×12).
    #[arg(long)]
    tap: Option<String>,
    /// With --features mobilenet_v2 or handfeat: the weight file or the palm model; default: the
    /// installed asset from scripts/setup-assets.sh.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// This process's shard `I/N` (0-based I): clip k of the sorted split belongs to shard k mod N.
    /// Default: Slurm's SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT, else Kubernetes'
    /// JOB_COMPLETION_INDEX with --shard-count or $MADIFF_SHARD_COUNT, else 0/1.
    #[arg(long, value_name = "I/N", value_parser = Shard::parse)]
    shard: Option<Shard>,
    /// The shard count that goes with a scheduler's index (Kubernetes does not pass it).
    #[arg(long, value_name = "N")]
    shard_count: Option<usize>,
    /// Clips processed at once (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Failure report (default `<root>/prepare-report[-shard-I-of-N].json`).
    #[arg(long)]
    report: Option<PathBuf>,
    /// With --hands: folder of the hand tracker's ONNX models (default: the assets folder).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Where the networks run: cpu, cuda or cuda:N. The hand tracker and `--features handfeat`
    /// on ONNX Runtime's provider for it, `--features mobilenet_v2` on candle's device (a
    /// `cuda` build); `--features onnx` and the homographies (SIFT + RANSAC) stay on the CPU.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// EK: sample frames at the reference's hard-coded 60 fps.
    #[arg(long)]
    ek_fps_compat: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    opts: EstimateOpts,
}

/// The `onnx` source as the experiment file at `path` sets it up for training: its
/// `[features.onnx]` and `features.input_size`, the files it names checked.
fn onnx_settings(path: &std::path::Path) -> anyhow::Result<FeatureSettings> {
    let cfg = TrainConfig::load(path)?;
    let f = &cfg.features;
    if f.source != FeatureKind::Onnx {
        bail!(
            "{}: features.source: {}: --features onnx reads an experiment with source = \"onnx\"",
            path.display(),
            serde_json::to_string(&f.source)?
        );
    }
    if f.glimpse != 0.0 {
        bail!(
            "{}: features.glimpse: {}: a hand-centred window is cut per clip at training time; prepare writes whole-frame maps (glimpse = 0)",
            path.display(),
            f.glimpse
        );
    }
    let Some(spec) = f.onnx.clone() else {
        bail!("{}: features.onnx: source = \"onnx\" needs a [features.onnx] section", path.display());
    };
    madiff_experiment::features::onnx::check_files(&spec)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(FeatureSettings::Onnx { spec: Box::new(spec), input_size: f.input_size })
}

/// Where each asked stage of `opts` runs (`cpu`, `cuda:N`), for the summary.
fn stage_devices(opts: &DatasetPrepOptions) -> serde_json::Value {
    let provider = |p: Provider| match p {
        Provider::Cpu => "cpu".to_string(),
        Provider::Cuda(n) => format!("cuda:{n}"),
    };
    let mut d = serde_json::Map::new();
    if opts.homographies {
        d.insert("homographies".into(), json!("cpu"));
    }
    if opts.hands {
        d.insert("hands".into(), json!(provider(opts.tracker.provider)));
    }
    match &opts.features {
        Some(FeatureSettings::MobileNetV2 { device, .. }) => {
            let name = match device.location() {
                candle_core::DeviceLocation::Cpu => "cpu".to_string(),
                candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
                other => format!("{other:?}"),
            };
            d.insert("features".into(), json!(name));
        }
        Some(FeatureSettings::Handfeat { provider: p, .. }) => {
            d.insert("features".into(), json!(provider(*p)));
        }
        Some(FeatureSettings::Onnx { .. }) => {
            d.insert("features".into(), json!("cpu"));
        }
        None => {}
    }
    serde_json::Value::Object(d)
}

/// `--features SOURCE`, or `no --features`, for a message.
fn given(source: Option<&str>) -> String {
    source.map_or_else(|| "no --features".to_string(), |s| format!("--features {s}"))
}

/// Runs `madiff prepare`; exit 1 when a clip failed (listed in the report), 0 otherwise.
pub fn run(args: PrepareArgs) -> anyhow::Result<ExitCode> {
    let format: Format = args.format.parse().map_err(anyhow::Error::msg)?;
    if format == Format::User {
        bail!("--format user is read as it is; prepare takes egopat3d, h2o, ek100, ek55, egtea or synth");
    }
    let split: Split = args.split.parse().map_err(anyhow::Error::msg)?;
    if !args.homographies && !args.hands && args.features.is_none() {
        bail!("nothing to prepare: pass --homographies, --hands and/or --features");
    }
    let source = args.features.as_deref();
    if args.tap.is_some() && source != Some("mobilenet_v2") {
        bail!("--tap is read with --features mobilenet_v2 only (here {}): drop --tap", given(source));
    }
    if args.weights.is_some() && !matches!(source, Some("mobilenet_v2" | "handfeat")) {
        bail!("--weights is read with --features mobilenet_v2 or handfeat only (here {})", given(source));
    }
    if args.models.is_some() && !args.hands {
        bail!("--models is the hand tracker's, read with --hands only");
    }
    let features = match args.features.as_deref() {
        None => None,
        Some("mobilenet_v2") => {
            if matches!(format, Format::Ek100 | Format::Ek55) {
                bail!(
                    "--features: the {} loaders read no per-frame features (egopat3d, synth and h2o do)",
                    args.format
                );
            }
            // Before the weights are looked for: a device this build cannot use is the first
            // thing to say.
            let device = madiff_model::parse_device(&args.device)?;
            let tap = match args.tap.as_deref().unwrap_or("stride32") {
                "stride32" => madiff_vision::backbones::Tap::Stride32,
                "stride16" => madiff_vision::backbones::Tap::Stride16,
                t => bail!("--tap {t:?}: expected stride32 or stride16"),
            };
            let weights = madiff_experiment::features::pretrained::weight_path(
                args.weights.as_ref().map(|p| p.to_string_lossy().into_owned()).as_deref(),
            );
            if !weights.is_file() {
                bail!("--features mobilenet_v2: weight file {} not found: run scripts/setup-assets.sh or pass --weights", weights.display());
            }
            Some(FeatureSettings::MobileNetV2 { tap, weights, device })
        }
        Some("handfeat") => {
            if matches!(format, Format::Ek100 | Format::Ek55) {
                bail!(
                    "--features: the {} loaders read no per-frame features (egopat3d, synth and h2o do)",
                    args.format
                );
            }
            let model = madiff_experiment::features::handfeat::model_path(
                args.weights.as_ref().map(|p| p.to_string_lossy().into_owned()).as_deref(),
            );
            if !model.is_file() {
                bail!("--features handfeat: palm model {} not found: run scripts/setup-assets.sh or pass --weights", model.display());
            }
            Some(FeatureSettings::Handfeat { model, provider: Provider::parse(&args.device)? })
        }
        Some("onnx") => {
            if matches!(format, Format::Ek100 | Format::Ek55) {
                bail!(
                    "--features: the {} loaders read no per-frame features (egopat3d, synth and h2o do)",
                    args.format
                );
            }
            let Some(path) = args.config.as_deref() else {
                bail!("--features onnx needs --config EXPERIMENT.toml: the experiment whose [features.onnx] names the model");
            };
            Some(onnx_settings(path)?)
        }
        Some(other) => bail!("--features {other:?}: the frozen sources are: mobilenet_v2, handfeat, onnx"),
    };
    if args.config.is_some() && source != Some("onnx") {
        bail!("--config is read with --features onnx only");
    }
    if args.shard_count == Some(0) {
        bail!("--shard-count must be at least 1");
    }
    let shard = match args.shard {
        Some(s) => s,
        None => Shard::from_env(|k| std::env::var(k).ok(), args.shard_count)
            .map_err(anyhow::Error::msg)?
            .unwrap_or(Shard::WHOLE),
    };
    if args.jobs == Some(0) {
        bail!("--jobs must be at least 1");
    }
    let workers = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let opts = DatasetPrepOptions {
        format,
        format_name: args.format.to_ascii_lowercase(),
        root: args.root.clone(),
        split,
        load: LoadOptions { ek_fps_compat: args.ek_fps_compat, ..LoadOptions::default() },
        homographies: args.homographies,
        hands: args.hands,
        features,
        shard,
        pair: args.opts.params()?,
        tracker: TrackerSettings {
            models: args.models,
            provider: Provider::parse(&args.device)?,
            ..Default::default()
        },
        workers,
        report: args.report,
        progress: !args.quiet,
    };
    let devices = stage_devices(&opts);
    let s = prepare_dataset(&opts)?;
    let rate = (s.written + s.skipped) as f64 / s.seconds.max(1e-9);
    eprintln!(
        "madiff prepare: {} {} shard {}: {} of {} clips; {} written, {} skipped, {} failed in {:.1} s ({:.2} clips/s); report {}",
        opts.format_name,
        split.name(),
        shard,
        s.jobs,
        s.split_jobs,
        s.written,
        s.skipped,
        s.failed.len(),
        s.seconds,
        rate,
        s.report.display()
    );
    for f in &s.failed {
        eprintln!("madiff prepare: failed: {}: {}", f.clip, f.reason);
    }
    if s.pairs.failed + s.pairs.rejected > 0 {
        eprintln!(
            "madiff prepare: {} of {} pairs failed, {} rejected by the gates, in {} clips: {} interpolated from their neighbours, {} written as the identity; those clips are complete and not failures (listed in the report under \"pairs\")",
            s.pairs.failed,
            s.pairs.pairs,
            s.pairs.rejected,
            s.pairs.clips.len(),
            s.pairs.interpolated,
            s.pairs.failed + s.pairs.rejected - s.pairs.interpolated,
        );
    }
    let summary = json!({
        "shard": shard.to_string(),
        "split_clips": s.split_jobs,
        "clips": s.jobs,
        "written": s.written,
        "skipped": s.skipped,
        "failed": s.failed.iter().map(|f| &f.clip).collect::<Vec<_>>(),
        "seconds": s.seconds,
        "clips_per_s": rate,
        "report": s.report,
        "pairs": {"pairs": s.pairs.pairs, "failed": s.pairs.failed, "rejected": s.pairs.rejected, "interpolated": s.pairs.interpolated},
        "devices": devices,
    });
    println!("{summary}");
    Ok(if s.failed.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
