//! `madiff data …`: dataset utilities on top of `madiff-data`.

use clap::{Args, Subcommand};
use madiff_data::{Format, LoadOptions, Split};
use std::path::PathBuf;
use std::process::ExitCode;

/// Subcommands of `madiff data`.
#[derive(Subcommand)]
pub enum DataCommand {
    /// Load a dataset split and write one JSON line per clip and hand.
    Export(ExportArgs),
}

/// Arguments of `madiff data export`.
#[derive(Args)]
pub struct ExportArgs {
    /// egopat3d, h2o, ek100, ek55, egtea, synth or user.
    #[arg(long, value_parser = parse_format)]
    format: Format,
    /// The dataset root (see docs/formats.md for each layout).
    #[arg(long)]
    root: PathBuf,
    /// train, val, test or test_unseen (alias test_novel).
    #[arg(long, value_parser = parse_split, default_value = "test")]
    split: Split,
    /// Output file (written atomically).
    #[arg(long)]
    out: PathBuf,
    /// EK: sample with the reference's hard-coded 60 fps instead of each video's real fps.
    #[arg(long)]
    ek_fps_compat: bool,
    /// EGTEA: the native frame rate used for 4 fps sampling.
    #[arg(long, default_value_t = 24.0)]
    egtea_fps: f64,
    /// EGTEA: the action csv (`uid, video_id, start_frame[, verb_class]`); default ROOT/egtea.csv.
    #[arg(long)]
    egtea_csv: Option<PathBuf>,
}

fn parse_format(s: &str) -> Result<Format, String> {
    s.parse()
}

fn parse_split(s: &str) -> Result<Split, String> {
    s.parse()
}

/// Run a `madiff data` subcommand.
pub fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Export(a) => {
            let opts = LoadOptions {
                ek_fps_compat: a.ek_fps_compat,
                egtea_fps: a.egtea_fps,
                egtea_csv: a.egtea_csv,
            };
            let clips = madiff_data::load(a.format, &a.root, a.split, &opts)?;
            madiff_data::export::write_jsonl(&a.out, &clips)?;
            println!("wrote {} clips to {}", clips.len(), a.out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}
