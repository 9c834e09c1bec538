//! `madiff`: the command-line front end. Thin: parses arguments, calls the library crates,
//! prints results, and turns errors into one message and a non-zero exit.

mod bench;
mod demo;

use clap::{Parser, Subcommand};
use madiff_model::Kernels;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "madiff",
    version,
    about = "MADiff hand trajectory prediction (motion-aware Mamba diffusion)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Recompute every tensor of a golden file and compare within tolerance (exit 1 if any fails).
    Golden {
        /// A safetensors file in the layout of shared/golden/README.md.
        file: PathBuf,
        /// Use the plain tensor-op oracle instead of the fused kernels.
        #[arg(long)]
        reference: bool,
    },
    /// Train a small MADiff on embedded synthetic clips, sample held-out clips, compare with CVH.
    Demo {
        /// Output folder for report.json.
        #[arg(long, default_value = "madiff-demo")]
        out: PathBuf,
        /// Training steps (batches of 32).
        #[arg(long, default_value_t = 1500)]
        steps: usize,
        /// Seed of data, initialisation and sampling.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Measure the hot path.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's option index of `purge_delay` (mimalloc.h, `mi_option_e`).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn main() -> ExitCode {
    // Never hand freed pages back to the kernel: the next step reuses them, instead of paying
    // page faults and zeroing for every tensor again.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.cmd {
        Command::Golden { file, reference } => golden(&file, reference),
        Command::Bench { what } => bench::run(what),
        Command::Demo { out, steps, seed } => demo::run(&out, steps, seed),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("madiff: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn golden(file: &std::path::Path, reference: bool) -> anyhow::Result<ExitCode> {
    let kernels = if reference { Kernels::Reference } else { Kernels::Fused };
    let report = madiff_model::golden::run(file, kernels)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(if report.ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
