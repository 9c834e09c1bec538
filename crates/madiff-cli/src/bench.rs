//! `madiff bench`: throughput of the denoiser (inference, or a training step with backward and
//! AdamW) against a same-run sgemm yardstick on the same threads, on the CPU or (in a `cuda`
//! build) a GPU: `--device cpu|cuda|cuda:N`. On a GPU every timed run ends with a device
//! synchronisation, and the yardstick is cuBLAS's sgemm on the same device.

use anyhow::Context;
use candle_core::{Device, Tensor};
use clap::Subcommand;
use madiff_model::diffusion::{NoiseSource, SeededNoise};
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::{ModelConfig, ParamStore, Preset, PresetName};
use serde_json::json;
use std::process::ExitCode;
use std::time::Instant;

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
        /// Timed repetitions (after one warm-up).
        #[arg(long, default_value_t = 3)]
        iters: usize,
        /// Where to run: cpu, cuda or cuda:N (CUDA needs a `cuda` build, docs/gpu.md).
        #[arg(long, default_value = "cpu")]
        device: String,
    },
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

/// Runs a benchmark and prints its JSON.
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCommand::Denoiser { preset, config, batch, len, train, iters, device } => {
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
            anyhow::ensure!(
                batch > 0 && len > 0 && len <= cfg.max_positions,
                "--batch must be positive and --len in 1..={}",
                cfg.max_positions
            );
            let out = denoiser(&cfg, preset, batch, len, train, iters.max(1), &dev)?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Scan { batch, len, iters, device } => {
            let dev = madiff_model::parse_device(&device)?;
            println!("{}", serde_json::to_string_pretty(&scan(batch, len, iters.max(1), &dev)?)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn scan(batch: usize, len: usize, iters: usize, dev: &Device) -> anyhow::Result<serde_json::Value> {
    let (d, n) = (ModelConfig::official().d_inner(), 16);
    let mut r = SeededNoise::new(1);
    let x = candle_core::Var::from_tensor(&r.draw(&[batch, len, d], dev)?)?;
    let dbc = candle_core::Var::from_tensor(&(r.draw(&[batch, len, d + 2 * n], dev)? * 0.5)?)?;
    let p = candle_core::Var::from_tensor(&(r.draw(&[d, n + 2], dev)? * 0.5)?)?;
    let fwd = time(dev, iters, || {
        madiff_model::ops::selective_scan(
            &x.as_detached_tensor(),
            &dbc.as_detached_tensor(),
            &p.as_detached_tensor(),
            false,
        )?;
        Ok(())
    })?;
    let fwd_bwd = time(dev, iters, || {
        let y = madiff_model::ops::selective_scan(&x, &dbc, &p, false)?;
        y.sum_all()?.backward()?;
        Ok(())
    })?;
    let updates = (batch * len * d * n) as f64;
    Ok(json!({
        "device": device_name(dev),
        "batch": batch, "len": len, "d_inner": d, "d_state": n,
        "forward_ms": fwd * 1e3, "forward_backward_ms": fwd_bwd * 1e3,
        "ns_per_state_update_forward": fwd * 1e9 / updates,
    }))
}

/// FLOPs of one denoiser call on one clip of `len` frames. `executed`: what this implementation
/// computes (with concatenated motion only the latent half of out_proj, since the motion half
/// is discarded); otherwise the official computation's count (≈ 3.2 GFLOP, official preset).
pub fn denoiser_flops(cfg: &ModelConfig, len: usize, executed: bool) -> f64 {
    let (dm, di, r, n, k) = (cfg.d_model(), cfg.d_inner(), cfg.dt_rank(), cfg.d_state, cfg.d_conv);
    let branches = if cfg.scan == madiff_model::ScanDirection::Bidirectional { 2 } else { 1 };
    let l = len as f64;
    let per_branch = 2.0 * l * (di * (r + 2 * n)) as f64
        + 2.0 * l * (r * di) as f64
        + 2.0 * l * (di * k) as f64
        + 6.0 * l * (di * n) as f64;
    let concat = cfg.motion_fusion == madiff_model::MotionFusion::Concat;
    let out_rows = if executed && concat { cfg.hidden } else { dm };
    let per_layer =
        2.0 * l * (dm * 2 * di) as f64 + 2.0 * l * (di * out_rows) as f64 + branches as f64 * per_branch;
    let h = cfg.hidden as f64;
    cfg.n_layers as f64 * per_layer + 2.0 * (h * 2.0 * h * 2.0)
}

/// Best time of `iters` runs after one warm-up (the minimum is the least noisy estimate on a
/// shared machine, and the same statistic is used for the yardstick). Each run ends with a
/// synchronisation of `dev`, so GPU work is timed to its completion.
fn time<F: FnMut() -> anyhow::Result<()>>(dev: &Device, iters: usize, mut f: F) -> anyhow::Result<f64> {
    f()?;
    dev.synchronize()?;
    let mut best = f64::INFINITY;
    for _ in 0..iters {
        let t0 = Instant::now();
        f()?;
        dev.synchronize()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

/// `cpu` or `cuda:N` for the JSON.
fn device_name(dev: &Device) -> String {
    match dev.location() {
        candle_core::DeviceLocation::Cpu => "cpu".to_string(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        other => format!("{other:?}"),
    }
}

/// sgemm yardstick: the in_proj-shaped product (B·L, d_model) × (d_model, 2·d_inner), GFLOP/s.
fn sgemm_gflops(cfg: &ModelConfig, rows: usize, iters: usize, dev: &Device) -> anyhow::Result<f64> {
    let a = Tensor::randn(0f32, 1.0, (rows, cfg.d_model()), &Device::Cpu)?.to_device(dev)?;
    let b = Tensor::randn(0f32, 1.0, (2 * cfg.d_inner(), cfg.d_model()), &Device::Cpu)?.to_device(dev)?;
    let secs = time(dev, iters.max(10), || {
        a.matmul(&b.t()?)?;
        Ok(())
    })?;
    Ok(2.0 * rows as f64 * cfg.d_model() as f64 * 2.0 * cfg.d_inner() as f64 / secs / 1e9)
}

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn denoiser(
    cfg: &ModelConfig,
    preset: PresetName,
    batch: usize,
    len: usize,
    train: bool,
    iters: usize,
    dev: &Device,
) -> anyhow::Result<serde_json::Value> {
    let store = ParamStore::new(dev, 1, train);
    let model = madiff_model::denoiser::HoiMamba::new(cfg, &store.root().pp("model_denoise"))?;
    let mut noise = SeededNoise::new(2);
    let shape = [batch, len, cfg.hidden];
    let x = noise.draw(&shape, dev)?;
    let m = noise.draw(&shape, dev)?;
    let probe = noise.draw(&shape, dev)?;
    let t: Vec<f32> = (0..batch).map(|i| ((i * 337) % 1000) as f32).collect();
    let passes = if train { 3.0 } else { 1.0 };
    let flops = denoiser_flops(cfg, len, true) * passes;
    let nominal = denoiser_flops(cfg, len, false) * passes;
    let secs = if train {
        let mut opt = AdamW::official(store.vars(), AdamWConfig::default());
        time(dev, iters, || {
            let out = model.forward(&x, &t, &m)?;
            let grads = out.mul(&probe)?.sum_all()?.backward()?;
            opt.step(&grads)?;
            Ok(())
        })?
    } else {
        time(dev, iters, || {
            model.forward(&x, &t, &m)?;
            Ok(())
        })?
    };
    let gflops = flops * batch as f64 / secs / 1e9;
    let effective = nominal * batch as f64 / secs / 1e9;
    let sgemm = sgemm_gflops(cfg, batch * len, iters, dev)?;
    Ok(json!({
        "preset": preset,
        "device": device_name(dev),
        "mode": if train { "train_step" } else { "denoiser_call" },
        "batch": batch,
        "len": len,
        "threads": rayon::current_num_threads(),
        "params": store.num_params(),
        "ms_per_batch": secs * 1e3,
        "ms_per_clip": secs * 1e3 / batch as f64,
        "gflop_per_clip": flops / 1e9,
        "gflops": gflops,
        "sgemm_gflops": sgemm,
        "efficiency": gflops / sgemm,
        "nominal_gflop_per_clip": nominal / 1e9,
        "effective_gflops": effective,
        "effective_efficiency": effective / sgemm,
        "peak_rss_mib": peak_rss_mib(),
    }))
}
