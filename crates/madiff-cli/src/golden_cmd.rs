//! `madiff golden`: recompute every tensor of a golden file and compare within tolerance.

use clap::Args;
use madiff_model::Kernels;
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `madiff golden`.
#[derive(Args)]
pub struct GoldenArgs {
    /// A safetensors file in the layout described by the repository's golden/README.md.
    file: PathBuf,
    /// Use the plain tensor-op oracle instead of the fused kernels.
    #[arg(long)]
    reference: bool,
    /// Where to recompute: cpu, cuda or cuda:N (CUDA needs a `cuda` build, docs/gpu.md).
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Prints the JSON report; exit 1 when a tensor is outside its tolerance.
pub fn run(a: GoldenArgs) -> anyhow::Result<ExitCode> {
    let kernels = if a.reference { Kernels::Reference } else { Kernels::Fused };
    let device = madiff_model::parse_device(&a.device)?;
    let report = madiff_model::golden::run_on(&a.file, kernels, &device)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(if report.ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
