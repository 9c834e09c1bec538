//! `madiff bench`: the command line of the measurements in [`madiff_model::bench`] (the
//! denoiser, the selective scan, a whole forecast and a streaming forecast from a prefix cache,
//! each against a same-run sgemm yardstick), printed as JSON.

use anyhow::Context;
use clap::Subcommand;
use madiff_model::bench::{self as measure, DenoiserBench};
use madiff_model::{ModelConfig, Preset, PresetName};
use std::process::ExitCode;

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// One denoiser call (or with --train a forward + backward + AdamW step) on random inputs.
    Denoiser {
        /// `official`, `paper` or `small`.
        #[arg(long, default_value = "official")]
        preset: PresetName,
        /// A JSON model configuration (any sizes), instead of the preset.
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Clips per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Padded clip length.
        #[arg(long, default_value_t = 40)]
        len: usize,
        /// Benchmark a training step instead of inference.
        #[arg(long)]
        train: bool,
        /// Inference on the CPU: the call inside sampling (timed beside the plain call, the
        /// motion half computed once, the past of the first floor(0.6·len) frames once per clip)
        /// on `batch` items made of `batch / samples` clips with `samples` copies each (default
        /// 1). Refused with --train, off the CPU and for a model without the shared path.
        #[arg(long, conflicts_with = "train")]
        samples: Option<usize>,
        /// Inference on the CPU: also time the call inside sampling in bf16 (products on AMX
        /// tiles, scans in fused arithmetic). Refused with --train, off the CPU and for a model
        /// without the shared path.
        #[arg(long, conflicts_with = "train")]
        bf16: bool,
        /// Timed repetitions (after one warm-up).
        #[arg(long, default_value_t = 3)]
        iters: usize,
        /// Where to run: cpu, cuda or cuda:N (CUDA needs a `cuda` build, docs/gpu.md).
        #[arg(long, default_value = "cpu")]
        device: String,
    },
    /// One clip forecast end to end: inputs (waypoints, visual features, homographies) to the
    /// waypoints of every sample, with reuse across steps and samples and, in the same run, the
    /// plain path (with --bf16 also the reusing path with its large products in bf16).
    Forecast(ClipArgs),
    /// A streaming forecast of one clip whose past grew by one token since its last forecast:
    /// sampled from a prefix cache warmed on the shorter past (only the new past token and the
    /// future tokens are computed), beside the shared-prefix path (`run_many` with reuse) and
    /// the plain path, and a cold cache, in the same run; all from the encoded clip (with
    /// --bf16 also the cached and shared-prefix paths in bf16).
    Prefix(ClipArgs),
    /// The fused selective scan alone (forward, and forward + backward), official widths.
    Scan {
        /// Clips per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Sequence length.
        #[arg(long, default_value_t = 40)]
        len: usize,
        /// Timed repetitions (after one warm-up).
        #[arg(long, default_value_t = 5)]
        iters: usize,
        /// Where to run: cpu, cuda or cuda:N (CUDA needs a `cuda` build, docs/gpu.md).
        #[arg(long, default_value = "cpu")]
        device: String,
    },
}

/// The clip and sampler of `bench forecast` and `bench prefix`.
#[derive(clap::Args)]
pub struct ClipArgs {
    /// `official`, `paper` or `small` (the demo's sizes).
    #[arg(long, default_value = "official")]
    preset: PresetName,
    /// Samples drawn for the clip.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Denoising steps (the official sampler takes 4: t = 999, 666, 333, 0).
    #[arg(long, default_value_t = 4)]
    steps: usize,
    /// Frames of the clip (all valid; the first floor(0.6·len) observed).
    #[arg(long, default_value_t = 40)]
    len: usize,
    /// Timed repetitions of each path (after one warm-up).
    #[arg(long, default_value_t = 5)]
    iters: usize,
    /// Also time the reusing paths in bf16 (products on AMX tiles, scans in fused arithmetic).
    #[arg(long)]
    bf16: bool,
}

/// Runs a benchmark and prints its JSON.

/// Runs a benchmark and prints its JSON.
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    let out = match cmd {
        BenchCommand::Denoiser { preset, config, batch, len, train, samples, bf16, iters, device } => {
            let dev = madiff_model::parse_device(&device)?;
            let cfg = match &config {
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    let cfg: ModelConfig = serde_json::from_str(&text)
                        .with_context(|| format!("{}: invalid model config", path.display()))?;
                    cfg.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                    cfg
                }
                None => Preset::get(preset).model,
            };
            measure::denoiser(&cfg, preset, &DenoiserBench { batch, len, train, samples, bf16, iters }, &dev)?
        }
        BenchCommand::Forecast(args) => measure::forecast(args.preset, &args.clip())?,
        BenchCommand::Prefix(args) => measure::prefix(args.preset, &args.clip())?,
        BenchCommand::Scan { batch, len, iters, device } => {
            measure::scan(batch, len, iters.max(1), &madiff_model::parse_device(&device)?)?
        }
    };
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

impl ClipArgs {
    fn clip(&self) -> measure::ClipBench {
        let ClipArgs { samples, steps, len, iters, bf16, .. } = *self;
        measure::ClipBench { samples, steps, len, iters, bf16 }
    }
}
