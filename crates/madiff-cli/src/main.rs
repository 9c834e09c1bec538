//! `madiff`: the command-line front end. Thin: parses arguments, calls the library crates,
//! prints results, and turns errors into one message and a non-zero exit.

mod bench;
mod cpu_stages;
mod data_cmd;
mod demo;
mod golden_cmd;
mod hands_cmd;
mod homography_cmd;
mod prepare_cmd;
mod serve_cmd;
mod synth_cmd;
mod train_cmd;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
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
    /// Camera egomotion: pair homographies and frame → canvas stacks (SIFT + RANSAC).
    Homography {
        #[command(subcommand)]
        what: homography_cmd::HomographyCommand,
    },
    /// Recompute every tensor of a golden file and compare within tolerance (exit 1 if any fails).
    Golden(golden_cmd::GoldenArgs),
    /// The embedded default: synthesise clips, estimate homographies, train MADiff, its
    /// ablations and the baselines, evaluate them and write report.md / report.json.
    Demo(demo::DemoArgs),
    /// Track hands in a video, a folder of frames or an image (MediaPipe's models on ONNX
    /// Runtime): boxes, centres, 21 landmarks and handedness per frame.
    Hands(hands_cmd::HandsArgs),
    /// Train an experiment (TOML config) on a dataset into a run folder.
    Train(train_cmd::TrainArgs),
    /// Evaluate a run (and CVH) on a split with the benchmarks' metrics.
    Eval(train_cmd::EvalArgs),
    /// Predict future waypoints of clips and draw them.
    Predict(train_cmd::PredictArgs),
    /// Mean ± std of several runs (seeds) per method, and every run, in one table.
    Report(train_cmd::ReportArgs),
    /// Write a synthetic egocentric dataset (EgoPAT3D-DT layout plus synth_manifest.json).
    Synth(synth_cmd::SynthArgs),
    /// Measure the hot path.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// Prepare a raw dataset split: the homography, hand and per-frame feature files the official
    /// loaders read.
    Prepare(prepare_cmd::PrepareArgs),
    /// The streaming service: forecasts for every keyframe of live frames over WebSocket, one
    /// clip per request, health, Prometheus metrics and a live page.
    Serve(serve_cmd::ServeArgs),
    /// Stream a video to `madiff serve` and print or save its forecasts (or load-test it with
    /// several streams).
    Client(serve_cmd::ClientArgs),
    /// Dataset utilities (export a split as JSON lines).
    Data {
        #[command(subcommand)]
        what: data_cmd::DataCommand,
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
    let matches = Cli::command().get_matches();
    if let Some(note) = cpu_stages::note(&matches) {
        eprintln!("{note}");
    }
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let result = match cli.cmd {
        Command::Golden(args) => golden_cmd::run(args),
        Command::Bench { what } => bench::run(what),
        Command::Homography { what } => homography_cmd::run(what),
        Command::Data { what } => data_cmd::run(what),
        Command::Prepare(args) => prepare_cmd::run(args),
        Command::Synth(args) => synth_cmd::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Hands(args) => hands_cmd::run(args),
        Command::Train(args) => train_cmd::train(args),
        Command::Eval(args) => train_cmd::eval(args),
        Command::Predict(args) => train_cmd::predict(args),
        Command::Report(args) => train_cmd::report(args),
        Command::Serve(args) => serve_cmd::serve(args),
        Command::Client(args) => serve_cmd::client(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("madiff: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
