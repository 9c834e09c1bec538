//! `madiff bench`: throughput of the denoiser (inference and training step) against a same-run
//! sgemm yardstick.

use clap::Subcommand;
use std::process::ExitCode;

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// One denoiser call (or with --train a forward + backward + AdamW step) on random inputs.
    Denoiser {
        /// `official` or `paper`.
        #[arg(long, default_value = "official")]
        preset: String,
        /// Clips per batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Padded clip length.
        #[arg(long, default_value_t = 40)]
        len: usize,
        /// Benchmark a training step instead of inference.
        #[arg(long)]
        train: bool,
        /// Timed repetitions (after one warm-up).
        #[arg(long, default_value_t = 3)]
        iters: usize,
    },
}

/// Runs a benchmark and prints its JSON.
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCommand::Denoiser { .. } => anyhow::bail!("not yet"),
    }
}
