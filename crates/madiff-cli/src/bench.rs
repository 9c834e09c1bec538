//! `madiff bench`: throughput of the denoiser (inference, or a training step with backward and
//! AdamW), of the selective scan, of a whole forecast (one clip, inputs to waypoints) and of a
//! streaming forecast from a prefix cache (`bench prefix`) against
//! a same-run sgemm yardstick on the same threads, on the CPU or (in a `cuda` build) a GPU:
//! `--device cpu|cuda|cuda:N`. On a GPU every timed run ends with a device synchronisation, and
//! the yardstick is cuBLAS's sgemm on the same device.
//!
//! Every timing is taken over `--iters` runs after one warm-up. The JSON's figures are the best
//! run (`"statistic": "best"`, the least noisy estimate on a shared machine, and the statistic
//! of the yardstick); its `median` object repeats every time-derived figure for the median run.

use anyhow::Context;
use candle_core::{Device, Tensor};
use clap::Subcommand;
use madiff_model::denoiser::SharedHoiMamba;
use madiff_model::diffusion::{
    NoiseSchedule, NoiseSource, Precision, PrefixCache, SampleOptions, SamplingPipeline, SeededNoise,
};
use madiff_model::madiff::{hold_future_motion, observed_frames};
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::{Batch, Kernels, Madiff, Masks, ModelConfig, ParamStore, Preset, PresetName};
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
    Forecast(ClipBench),
    /// A streaming forecast of one clip whose past grew by one token since its last forecast:
    /// sampled from a prefix cache warmed on the shorter past (only the new past token and the
    /// future tokens are computed), beside the shared-prefix path (`run_many` with reuse) and
    /// the plain path, and a cold cache, in the same run; all from the encoded clip (with
    /// --bf16 also the cached and shared-prefix paths in bf16).
    Prefix(ClipBench),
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
pub struct ClipBench {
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
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    match cmd {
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
            anyhow::ensure!(
                batch > 0 && len > 0 && len <= cfg.max_positions,
                "--batch must be positive and --len in 1..={}",
                cfg.max_positions
            );
            let asked = match (samples, bf16) {
                (Some(_), _) => Some("--samples"),
                (None, true) => Some("--bf16"),
                (None, false) => None,
            };
            if let Some(flag) = asked {
                anyhow::ensure!(
                    dev.is_cpu(),
                    "{flag}: the call inside sampling runs on the CPU only; drop {flag} with --device {device}"
                );
            }
            let samples = samples.unwrap_or(1);
            anyhow::ensure!(
                samples > 0 && batch % samples == 0,
                "--samples must be positive and divide --batch ({batch})"
            );
            let shape = Shape { batch, len, samples, bf16, asked };
            let out = denoiser(&cfg, preset, shape, train, iters.max(1), &dev)?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Forecast(ClipBench { preset, samples, steps, len, iters, bf16 }) => {
            let cfg = Preset::get(preset).model;
            anyhow::ensure!(
                samples > 0 && steps > 0 && len > 1 && len <= cfg.max_positions,
                "--samples and --steps must be positive and --len in 2..={}",
                cfg.max_positions
            );
            let out = forecast(&cfg, preset, Sampling { samples, steps, len, bf16 }, iters.max(1))?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Prefix(ClipBench { preset, samples, steps, len, iters, bf16 }) => {
            let cfg = Preset::get(preset).model;
            anyhow::ensure!(
                samples > 0 && steps > 0 && len > 1 && len <= cfg.max_positions,
                "--samples and --steps must be positive and --len in 2..={}",
                cfg.max_positions
            );
            let sampling = Sampling { samples, steps, len, bf16 };
            println!("{}", serde_json::to_string_pretty(&prefix(&cfg, preset, sampling, iters.max(1))?)?);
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
    let figures = |pick: fn(&Timing) -> f64| {
        json!({
            "forward_ms": pick(&fwd) * 1e3, "forward_backward_ms": pick(&fwd_bwd) * 1e3,
            "ns_per_state_update_forward": pick(&fwd) * 1e9 / updates,
        })
    };
    let mut out = json!({
        "device": device_name(dev),
        "batch": batch, "len": len, "d_inner": d, "d_state": n,
        "iters": iters,
    });
    merge(&mut out, figures(Timing::best), figures(Timing::median));
    if dev.is_cpu() {
        // The inference scan (from given states, as sampling runs it) in its two arithmetics,
        // alternated in one run.
        use madiff_model::ops::{selective_scan_carry, ScanArith};
        let (xt, dt, pt) = (x.as_detached_tensor(), dbc.as_detached_tensor(), p.as_detached_tensor());
        let run = |arith| selective_scan_carry(&xt, &dt, &pt, None, arith);
        let diff = ((&run(ScanArith::Fused)?.0 - &run(ScanArith::Exact)?.0)?.abs()?.max_all()?)
            .to_scalar::<f32>()?;
        let t = time_each(dev, iters, &mut [case(|| run(ScanArith::Exact)), case(|| run(ScanArith::Fused))])?;
        let fig = |e: f64, f: f64| {
            json!({"exact_ms": e * 1e3, "fused_ms": f * 1e3, "fused_speedup": e / f,
                   "fused_ns_per_state_update": f * 1e9 / updates})
        };
        let mut inf = json!({"fused_max_abs_difference": diff});
        merge(&mut inf, fig(t[0].best, t[1].best), fig(t[0].median, t[1].median));
        out.as_object_mut().expect("an object").insert("inference".into(), inf);
    }
    Ok(out)
}

/// FLOPs per frame of one Mamba block whose in_proj reads `in_width` input channels and whose
/// out_proj computes `out_rows` output channels (the official block: d_model and d_model).
fn block_flops_per_frame(cfg: &ModelConfig, in_width: usize, out_rows: usize) -> f64 {
    let (di, r, n, k) = (cfg.d_inner(), cfg.dt_rank(), cfg.d_state, cfg.d_conv);
    let branches = if cfg.scan == madiff_model::ScanDirection::Bidirectional { 2 } else { 1 };
    let per_branch = 2.0 * (di * (r + 2 * n)) as f64
        + 2.0 * (r * di) as f64
        + 2.0 * (di * k) as f64
        + 6.0 * (di * n) as f64;
    2.0 * (in_width * 2 * di) as f64 + 2.0 * (di * out_rows) as f64 + branches as f64 * per_branch
}

/// FLOPs of one denoiser call on one clip of `len` frames. `executed`: what this implementation
/// computes (with concatenated motion only the latent half of out_proj, since the motion half
/// is discarded); otherwise the official computation's count (≈ 3.2 GFLOP, official preset).
pub fn denoiser_flops(cfg: &ModelConfig, len: usize, executed: bool) -> f64 {
    let concat = cfg.motion_fusion == madiff_model::MotionFusion::Concat;
    let out_rows = if executed && concat { cfg.hidden } else { cfg.d_model() };
    let h = cfg.hidden as f64;
    cfg.n_layers as f64 * len as f64 * block_flops_per_frame(cfg, cfg.d_model(), out_rows)
        + 2.0 * (h * 2.0 * h * 2.0)
}

/// FLOPs of the blocks of a denoiser call inside sampling on `rows` frames (the shared
/// prefix counted once): the latent half of in_proj and out_proj only.
fn shared_call_flops(cfg: &ModelConfig, rows: usize) -> f64 {
    cfg.n_layers as f64 * rows as f64 * block_flops_per_frame(cfg, cfg.hidden, cfg.hidden)
}

/// FLOPs of the motion half of in_proj for `frames` frames, computed once per sampling run.
fn motion_half_flops(cfg: &ModelConfig, frames: usize) -> f64 {
    cfg.n_layers as f64 * frames as f64 * 2.0 * (cfg.hidden * 2 * cfg.d_inner()) as f64
}

/// The best and the median of a benchmark's timed runs, in seconds.
#[derive(Debug, Clone, Copy)]
struct Timing {
    best: f64,
    median: f64,
}

impl Timing {
    fn best(&self) -> f64 {
        self.best
    }
    fn median(&self) -> f64 {
        self.median
    }
}

/// Times `iters` runs after one warm-up. Each run ends with a synchronisation of `dev`, so GPU
/// work is timed to its completion.
fn time<F: FnMut() -> anyhow::Result<()>>(dev: &Device, iters: usize, f: F) -> anyhow::Result<Timing> {
    let mut fs: [Case<'_>; 1] = [Box::new(f)];
    Ok(time_each(dev, iters, &mut fs)?[0])
}

/// A case of [`time_each`]: a closure whose output is dropped.
type Case<'a> = Box<dyn FnMut() -> anyhow::Result<()> + 'a>;

/// `f` as a [`Case`].
fn case<'a, T, E: Into<anyhow::Error>>(f: impl Fn() -> Result<T, E> + 'a) -> Case<'a> {
    Box::new(move || f().map(drop).map_err(Into::into))
}

/// A [`Case`] from a closure that needs mutable state (an optimiser).
fn case_mut<'a>(f: impl FnMut() -> anyhow::Result<()> + 'a) -> Case<'a> {
    Box::new(f)
}

/// Times `iters` runs of each of `fs` after one warm-up each, alternating between them so that
/// a change of the machine's load reaches all of them alike.
fn time_each(dev: &Device, iters: usize, fs: &mut [Case<'_>]) -> anyhow::Result<Vec<Timing>> {
    let mut runs = vec![Vec::with_capacity(iters.max(1)); fs.len()];
    for f in fs.iter_mut() {
        f()?;
        dev.synchronize()?;
    }
    for _ in 0..iters.max(1) {
        for (f, r) in fs.iter_mut().zip(&mut runs) {
            let t0 = Instant::now();
            f()?;
            dev.synchronize()?;
            r.push(t0.elapsed().as_secs_f64());
        }
    }
    Ok(runs
        .into_iter()
        .map(|mut r| {
            r.sort_by(f64::total_cmp);
            let mid = r.len() / 2;
            let median = if r.len() % 2 == 1 { r[mid] } else { 0.5 * (r[mid - 1] + r[mid]) };
            Timing { best: r[0], median }
        })
        .collect())
}

/// The median of each phase of a training step (forward, backward, optimizer), in ms per clip.
fn phase_medians(runs: &[[f64; 3]], batch: usize) -> serde_json::Value {
    let median = |i: usize| {
        let mut v: Vec<f64> = runs.iter().map(|r| r[i]).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN) * 1e3 / batch as f64
    };
    json!({ "forward": median(0), "backward": median(1), "optimizer": median(2) })
}

/// Adds the best run's figures to `out` with `"statistic": "best"` and the median run's as its
/// `median` object.
fn merge(out: &mut serde_json::Value, best: serde_json::Value, median: serde_json::Value) {
    if let (Some(o), serde_json::Value::Object(b)) = (out.as_object_mut(), best) {
        o.insert("statistic".into(), json!("best"));
        o.extend(b);
        o.insert("median".into(), median);
    }
}

/// `cpu` or `cuda:N` for the JSON.
fn device_name(dev: &Device) -> String {
    match dev.location() {
        candle_core::DeviceLocation::Cpu => "cpu".to_string(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        other => format!("{other:?}"),
    }
}

/// The sgemm yardstick's product: the in_proj-shaped (rows, k) × (k, 2·d_inner), as a closure
/// to time and its FLOPs.
type Sgemm = (Case<'static>, f64);

/// The yardstick's right operand is a contiguous (k, 2·d_inner) matrix, the layout the gemm
/// kernels read fastest (PyTorch's (out, in) weight, transposed, is repacked on every call).
fn sgemm_case(cfg: &ModelConfig, rows: usize, k: usize, dev: &Device) -> anyhow::Result<Sgemm> {
    let a = Tensor::randn(0f32, 1.0, (rows, k), &Device::Cpu)?.to_device(dev)?;
    let b = Tensor::randn(0f32, 1.0, (k, 2 * cfg.d_inner()), &Device::Cpu)?.to_device(dev)?;
    let flops = 2.0 * rows as f64 * k as f64 * 2.0 * cfg.d_inner() as f64;
    Ok((
        Box::new(move || {
            a.matmul(&b)?;
            Ok(())
        }),
        flops,
    ))
}

/// sgemm yardstick ([`sgemm_case`]) in GFLOP/s, from its best run (of at least 10).
fn sgemm_gflops(cfg: &ModelConfig, rows: usize, k: usize, iters: usize, dev: &Device) -> anyhow::Result<f64> {
    let (f, flops) = sgemm_case(cfg, rows, k, dev)?;
    Ok(flops / time(dev, iters.max(10), f)?.best / 1e9)
}

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The batch of a denoiser benchmark: `batch` items of `len` frames, `samples` copies per clip;
/// whether the call inside sampling is timed in bf16 too; and the flag, if any, that asked for
/// the call inside sampling (`--samples` or `--bf16`).
#[derive(Debug, Clone, Copy)]
struct Shape {
    batch: usize,
    len: usize,
    samples: usize,
    bf16: bool,
    asked: Option<&'static str>,
}

fn denoiser(
    cfg: &ModelConfig,
    preset: PresetName,
    shape: Shape,
    train: bool,
    iters: usize,
    dev: &Device,
) -> anyhow::Result<serde_json::Value> {
    let Shape { batch, len, .. } = shape;
    let store = ParamStore::new(dev, 1, train);
    let model = madiff_model::denoiser::HoiMamba::new(cfg, &store.root().pp("model_denoise"))?;
    if let Some(flag) = shape.asked {
        anyhow::ensure!(
            SharedHoiMamba::supports(&model),
            "{flag}: the call inside sampling needs concatenated egomotion and causal scans; this model has motion_fusion {:?} and scan {:?}",
            cfg.motion_fusion,
            cfg.scan
        );
    }
    let mut noise = SeededNoise::new(2);
    let dims = [batch, len, cfg.hidden];
    let x = noise.draw(&dims, dev)?;
    let m = noise.draw(&dims, dev)?;
    let probe = noise.draw(&dims, dev)?;
    let t: Vec<f32> = (0..batch).map(|i| ((i * 337) % 1000) as f32).collect();
    let passes = if train { 3.0 } else { 1.0 };
    let mut phase_split = None;
    let flops = denoiser_flops(cfg, len, true) * passes;
    let nominal = denoiser_flops(cfg, len, false) * passes;
    let mut per_op = None;
    let secs = if train {
        let mut opt = AdamW::official(store.vars(), AdamWConfig::default());
        // The baseline of the same run, on the CPU (where the whole-block node runs): every
        // kernel its own graph node.
        let mut baseline = match dev.is_cpu() {
            true => {
                let base_store = ParamStore::new(dev, 1, true).with_kernels(Kernels::PerOp);
                let base =
                    madiff_model::denoiser::HoiMamba::new(cfg, &base_store.root().pp("model_denoise"))?;
                Some((base, AdamW::official(base_store.vars(), AdamWConfig::default())))
            }
            false => None,
        };
        let phases = std::cell::RefCell::new(Vec::new());
        let step = case_mut(|| {
            let t0 = Instant::now();
            let out = model.forward(&x, &t, &m)?;
            dev.synchronize()?;
            let t1 = Instant::now();
            let grads = madiff_model::autograd::backward(&out.mul(&probe)?.sum_all()?)?;
            dev.synchronize()?;
            let t2 = Instant::now();
            opt.step(&grads)?;
            dev.synchronize()?;
            let t3 = Instant::now();
            phases.borrow_mut().push([t1 - t0, t2 - t1, t3 - t2].map(|d| d.as_secs_f64()));
            Ok(())
        });
        let mut cases = vec![step];
        if let Some((base, base_opt)) = baseline.as_mut() {
            cases.push(case_mut(|| {
                let out = base.forward(&x, &t, &m)?;
                base_opt.step(&madiff_model::autograd::backward(&out.mul(&probe)?.sum_all()?)?)?;
                Ok(())
            }));
        }
        let timings = time_each(dev, iters, &mut cases)?;
        drop(cases);
        phase_split = Some(phase_medians(&phases.into_inner()[1..], batch));
        if let Some(b) = timings.get(1) {
            per_op = Some(json!({
                "ms_per_clip": b.best * 1e3 / batch as f64,
                "median_ms_per_clip": b.median * 1e3 / batch as f64,
                "speedup": b.best / timings[0].best,
                "median_speedup": b.median / timings[0].median,
            }));
        }
        timings[0]
    } else {
        time(dev, iters, || {
            model.forward(&x, &t, &m)?;
            Ok(())
        })?
    };
    let sgemm = sgemm_gflops(cfg, batch * len, cfg.d_model(), iters, dev)?;
    let figures = |s: f64| {
        let (gflops, effective) = (flops * batch as f64 / s / 1e9, nominal * batch as f64 / s / 1e9);
        json!({
            "ms_per_batch": s * 1e3,
            "ms_per_clip": s * 1e3 / batch as f64,
            "gflops": gflops,
            "efficiency": gflops / sgemm,
            "effective_gflops": effective,
            "effective_efficiency": effective / sgemm,
        })
    };
    let mut out = json!({
        "preset": preset,
        "device": device_name(dev),
        "mode": if train { "train_step" } else { "denoiser_call" },
        "batch": batch,
        "len": len,
        "iters": iters,
        "threads": rayon::current_num_threads(),
        "params": store.num_params(),
        "gflop_per_clip": flops / 1e9,
        "sgemm_gflops": sgemm,
        "nominal_gflop_per_clip": nominal / 1e9,
    });
    merge(&mut out, figures(secs.best), figures(secs.median));
    if let Some(p) = phase_split {
        out.as_object_mut().expect("an object").insert("phases_median_ms_per_clip".into(), p);
    }
    if let Some(p) = per_op {
        out.as_object_mut().expect("an object").insert("per_op_nodes".into(), p);
    }
    if !train && dev.is_cpu() && SharedHoiMamba::supports(&model) {
        let s = sampling_call(cfg, &model, shape, iters, &x, &m)?;
        out.as_object_mut().expect("an object").insert("sampling_call".into(), s);
    }
    out.as_object_mut().expect("an object").insert("peak_rss_mib".into(), json!(peak_rss_mib()));
    Ok(out)
}

/// The denoiser call inside sampling: [`SharedHoiMamba`] over `batch / samples` clips whose
/// copies share their first floor(0.6·len) frames, beside the plain call of the same run.
fn sampling_call(
    cfg: &ModelConfig,
    model: &madiff_model::denoiser::HoiMamba,
    Shape { batch, len, samples, bf16, .. }: Shape,
    iters: usize,
    x: &Tensor,
    m: &Tensor,
) -> anyhow::Result<serde_json::Value> {
    let (dev, clips) = (Device::Cpu, batch / samples);
    let prefix = observed_frames(len).min(len - 1);
    let prefix = if samples > 1 { prefix } else { 0 };
    // Copies of a clip: the motion of the first copy, x_t equal over the shared prefix.
    let m = m.narrow(0, 0, clips)?;
    let x = if prefix > 0 {
        let past = Tensor::cat(&vec![&x.narrow(0, 0, clips)?.narrow(1, 0, prefix)?; samples], 0)?;
        Tensor::cat(&[&past, &x.narrow(1, prefix, len - prefix)?], 1)?
    } else {
        x.clone()
    };
    let t0 = Instant::now();
    let shared = SharedHoiMamba::new(model, &m, samples, prefix, false)?;
    let prepare = t0.elapsed().as_secs_f64();
    let m_k = Tensor::cat(&vec![&m; samples], 0)?;
    let t = vec![666f32; batch];
    let rows = clips * prefix + batch * (len - prefix);
    let (sgemm_run, sgemm_flops) = sgemm_case(cfg, rows, cfg.hidden, &dev)?;
    let timings = time_each(
        &dev,
        iters,
        &mut [case(|| shared.forward(&x, 666.0)), case(|| model.forward(&x, &t, &m_k)), sgemm_run],
    )?;
    let (secs, plain) = (timings[0], timings[1]);
    let flops = shared_call_flops(cfg, rows);
    let sgemm = sgemm_flops / timings[2].best / 1e9;
    let figures = |s: f64, p: f64| {
        json!({
            "ms_per_call": s * 1e3,
            "ms_per_clip": s * 1e3 / batch as f64,
            "plain_ms_per_clip": p * 1e3 / batch as f64,
            "speedup": p / s,
            "gflops": flops / s / 1e9,
            "efficiency": flops / s / 1e9 / sgemm,
        })
    };
    let mut out = json!({
        "clips": clips,
        "samples": samples,
        "shared_prefix": prefix,
        "rows": rows,
        "prepare_ms": prepare * 1e3,
        "gflop_per_call": flops / 1e9,
        "sgemm_gflops": sgemm,
        "sgemm_shape": [rows, cfg.hidden, 2 * cfg.d_inner()],
    });
    merge(&mut out, figures(secs.best, plain.best), figures(secs.median, plain.median));
    if bf16 {
        // In a second alternation, beside the f32 call again.
        let half = SharedHoiMamba::new(model, &m, samples, prefix, true)?;
        let t = time_each(
            &dev,
            iters,
            &mut [case(|| half.forward(&x, 666.0)), case(|| shared.forward(&x, 666.0))],
        )?;
        let fig = |b: f64, f: f64| {
            json!({"ms_per_clip": b * 1e3 / batch as f64, "f32_ms_per_clip": f * 1e3 / batch as f64,
                   "speedup_over_f32": f / b})
        };
        let mut b = json!({});
        merge(&mut b, fig(t[0].best, t[1].best), fig(t[0].median, t[1].median));
        out.as_object_mut().expect("an object").insert("bf16".into(), b);
    }
    Ok(out)
}

/// A random clip of `len` valid frames for `cfg`: small waypoints, visual features per frame,
/// homographies near the identity.
fn random_clip(cfg: &ModelConfig, len: usize) -> anyhow::Result<Batch> {
    let dev = Device::Cpu;
    let mut r = SeededNoise::new(3);
    let traj = (r.draw(&[1, len, 2], &dev)? * 0.2)?;
    let glip = r.draw(&[1, len, cfg.glip_channels, cfg.glip_h, cfg.glip_w], &dev)?;
    let eye = Tensor::eye(3, candle_core::DType::F32, &dev)?.reshape((1, 1, 3, 3))?;
    let motion = (r.draw(&[1, len, 3, 3], &dev)? * 0.05)?.broadcast_add(&eye)?;
    Ok(Batch { traj, glip, motion, n_valid: vec![len] })
}

/// What a forecast benchmark samples: `samples` samples of one clip of `len` frames in `steps`
/// steps, and whether the bf16 path is timed too.
#[derive(Debug, Clone, Copy)]
struct Sampling {
    samples: usize,
    steps: usize,
    len: usize,
    bf16: bool,
}

/// One clip forecast end to end (hold of the future egomotion, encoders, `steps` denoising
/// steps for `samples` samples, decoder), with reuse and on the plain path (and with `bf16` the
/// reusing path in bf16), on the CPU, the runs of each path and of the two sgemm yardsticks
/// interleaved.
fn forecast(
    cfg: &ModelConfig,
    preset: PresetName,
    Sampling { samples, steps, len, bf16 }: Sampling,
    iters: usize,
) -> anyhow::Result<serde_json::Value> {
    let dev = Device::Cpu;
    let ClipSetup { model, schedule, timesteps, opts, clip } = clip_setup(cfg, preset, steps, len)?;
    let run_as = |reuse: bool, precision: Precision| -> anyhow::Result<Tensor> {
        let masks = Masks::new(&clip.n_valid, len, &dev)?;
        let batch = Batch { motion: hold_future_motion(&clip.motion, &masks)?, ..clip.clone() };
        let enc = model.encode(&batch, &masks)?;
        let pipe =
            SamplingPipeline { reuse, precision, ..SamplingPipeline::from_options(&model, &schedule, &opts) };
        Ok(pipe.run_many(&enc, &masks, &mut SeededNoise::new(4), samples)?)
    };
    let run = |reuse: bool| run_as(reuse, Precision::F32);
    let max_diff =
        |a: Tensor, b: &Tensor| -> anyhow::Result<f32> { Ok((a - b)?.abs()?.max_all()?.to_scalar::<f32>()?) };
    let plain_w = run(false)?;
    let diff = max_diff(run(true)?, &plain_w)?;
    let bf16_diff = match bf16 {
        true => Some(max_diff(run_as(true, Precision::Bf16)?, &plain_w)?),
        false => None,
    };
    let prefix = if samples > 1 { observed_frames(len).min(len - 1) } else { 0 };
    let rows = prefix + samples * (len - prefix);
    let (sgemm_run, sgemm_flops) = sgemm_case(cfg, rows, cfg.hidden, &dev)?;
    let (sgemm_plain_run, sgemm_plain_flops) = sgemm_case(cfg, samples * len, cfg.d_model(), &dev)?;
    let timings = time_each(
        &dev,
        iters,
        &mut [
            case(|| -> anyhow::Result<_> { Ok(run(true)?.flatten_all()?.to_vec1::<f32>()?) }),
            case(|| -> anyhow::Result<_> { Ok(run(false)?.flatten_all()?.to_vec1::<f32>()?) }),
            sgemm_run,
            sgemm_plain_run,
        ],
    )?;
    let (reused, plain) = (timings[0], timings[1]);
    // The bf16 path in a second alternation, beside the f32 reusing path again.
    let bf16_timing = match bf16 {
        true => Some(time_each(
            &dev,
            iters,
            &mut [
                case(|| -> anyhow::Result<_> {
                    Ok(run_as(true, Precision::Bf16)?.flatten_all()?.to_vec1::<f32>()?)
                }),
                case(|| -> anyhow::Result<_> { Ok(run(true)?.flatten_all()?.to_vec1::<f32>()?) }),
            ],
        )?),
        false => None,
    };
    let flops = steps as f64 * shared_call_flops(cfg, rows) + motion_half_flops(cfg, len);
    let plain_flops = (steps * samples) as f64 * denoiser_flops(cfg, len, true);
    let sgemm = sgemm_flops / timings[2].best / 1e9;
    let sgemm_plain = sgemm_plain_flops / timings[3].best / 1e9;
    let figures = |r: f64, p: f64| {
        json!({
            "ms": r * 1e3,
            "plain_ms": p * 1e3,
            "speedup": p / r,
            "gflops": flops / r / 1e9,
            "efficiency": flops / r / 1e9 / sgemm,
            "plain_gflops": plain_flops / p / 1e9,
            "plain_efficiency": plain_flops / p / 1e9 / sgemm_plain,
        })
    };
    let mut out = json!({
        "preset": preset,
        "device": "cpu",
        "mode": "forecast",
        "samples": samples,
        "steps": timesteps,
        "len": len,
        "shared_prefix": prefix,
        "iters": iters,
        "threads": rayon::current_num_threads(),
        "max_abs_difference": diff,
        "denoiser_gflop": flops / 1e9,
        "plain_denoiser_gflop": plain_flops / 1e9,
        "sgemm_gflops": sgemm,
        "sgemm_shape": [rows, cfg.hidden, 2 * cfg.d_inner()],
        "plain_sgemm_gflops": sgemm_plain,
        "plain_sgemm_shape": [samples * len, cfg.d_model(), 2 * cfg.d_inner()],
    });
    merge(&mut out, figures(reused.best, plain.best), figures(reused.median, plain.median));
    if let (Some(t), Some(d)) = (bf16_timing, bf16_diff) {
        let fig = |b: f64, f: f64| json!({"ms": b * 1e3, "f32_ms": f * 1e3, "speedup_over_f32": f / b});
        let mut b = json!({"max_abs_difference_to_plain": d});
        merge(&mut b, fig(t[0].best, t[1].best), fig(t[0].median, t[1].median));
        out.as_object_mut().expect("an object").insert("bf16".into(), b);
    }
    Ok(out)
}

/// The gap of the skipped sampler that visits `steps` timesteps of `schedule`, and those
/// timesteps; errors where no gap gives that many.
/// What `bench forecast` and `bench prefix` sample: a freshly initialised model on the CPU,
/// the sqrt schedule, the preset's sampler at `steps` skipped steps, and a random clip.
struct ClipSetup {
    model: Madiff,
    schedule: NoiseSchedule,
    timesteps: Vec<usize>,
    opts: SampleOptions,
    clip: Batch,
}

fn clip_setup(cfg: &ModelConfig, preset: PresetName, steps: usize, len: usize) -> anyhow::Result<ClipSetup> {
    let model = Madiff::new(cfg, &ParamStore::new(&Device::Cpu, 1, false))?;
    let schedule = NoiseSchedule::sqrt(1000);
    let (gap, timesteps) = skipped_gap(&schedule, steps)?;
    let opts = SampleOptions { gap, ..Preset::get(preset).sampling };
    let clip = random_clip(cfg, len)?;
    Ok(ClipSetup { model, schedule, timesteps, opts, clip })
}

fn skipped_gap(schedule: &NoiseSchedule, steps: usize) -> anyhow::Result<(usize, Vec<usize>)> {
    let gap = match steps {
        1 => schedule.len(),
        s => (schedule.len() - 1) / (s - 1),
    };
    let timesteps = schedule.skipped_timesteps(gap);
    anyhow::ensure!(
        timesteps.len() == steps,
        "--steps {steps}: no gap through {} timesteps gives that many steps",
        schedule.len()
    );
    Ok((gap, timesteps))
}

/// A streaming forecast from a prefix cache ([`PrefixCache`]): one clip of `len` frames whose
/// past is its first n_obs = floor(0.6·len) frames, `samples` samples in `steps` steps, timed
/// (a) from a cache warmed on the first n_obs − 1 frames (the past grown by one token), (b) on
/// the shared-prefix path (`run_many`, reuse on), (c) on the plain path (reuse off) and (d) from
/// an empty cache, the runs of the four interleaved; all sample the encoded clip (the encoders,
/// run once per forecast by each path alike, are timed apart). With `bf16`, (a) and (b) again
/// with their large products in bf16, in a second alternation.
fn prefix(
    cfg: &ModelConfig,
    preset: PresetName,
    Sampling { samples, steps, len, bf16 }: Sampling,
    iters: usize,
) -> anyhow::Result<serde_json::Value> {
    anyhow::ensure!(
        !bf16 || madiff_model::ops::bf16_available(),
        "--bf16 needs a CPU with AMX (amx-bf16, amx-tile)"
    );
    let dev = Device::Cpu;
    let ClipSetup { model, schedule, timesteps, opts, clip } = clip_setup(cfg, preset, steps, len)?;
    let n_obs = observed_frames(len);
    anyhow::ensure!(n_obs >= 1, "--len {len}: no observed frame to cache");
    // The clip as a stream sees it with `n` frames observed: the future egomotion holds the
    // last observed homography.
    let encode = |n: usize| -> anyhow::Result<(madiff_model::Encoded, Masks)> {
        let masks = Masks::with_observed(&clip.n_valid, &[n], len, &dev)?;
        let batch = Batch { motion: hold_future_motion(&clip.motion, &masks)?, ..clip.clone() };
        Ok((model.encode(&batch, &masks)?, masks))
    };
    let pipe_as = |reuse: bool, precision: Precision| SamplingPipeline {
        reuse,
        precision,
        ..SamplingPipeline::from_options(&model, &schedule, &opts)
    };
    let pipe = |reuse: bool| pipe_as(reuse, Precision::F32);
    let noise = || SeededNoise::new(4);
    let mut warm = PrefixCache::new();
    let (prev, prev_masks) = encode(n_obs - 1)?;
    pipe(true).run_many_cached(&prev, &prev_masks, &mut noise(), samples, &mut warm)?;
    let (enc, masks) = encode(n_obs)?;
    let cached_as = |cache: &PrefixCache,
                     precision: Precision|
     -> anyhow::Result<(Tensor, madiff_model::diffusion::CacheStats)> {
        let mut cache = cache.clone();
        Ok(pipe_as(true, precision).run_many_cached(&enc, &masks, &mut noise(), samples, &mut cache)?)
    };
    let cached = |cache: &PrefixCache| cached_as(cache, Precision::F32);
    let full = |reuse: bool| -> anyhow::Result<Tensor> {
        Ok(pipe(reuse).run_many(&enc, &masks, &mut noise(), samples)?)
    };
    let (cached_w, stats) = cached(&warm)?;
    let (_, cold_stats) = cached(&PrefixCache::new())?;
    anyhow::ensure!(stats.cached, "the {preset:?} denoiser cannot continue a prefix cache");
    let max_diff =
        |a: &Tensor, b: Tensor| -> anyhow::Result<f32> { Ok((a - b)?.abs()?.max_all()?.to_scalar::<f32>()?) };
    let diff_shared = max_diff(&cached_w, full(true)?)?;
    let diff_plain = max_diff(&cached_w, full(false)?)?;
    let empty = PrefixCache::new();
    let host = |w: Tensor| -> anyhow::Result<Vec<f32>> { Ok(w.flatten_all()?.to_vec1::<f32>()?) };
    let timings = time_each(
        &dev,
        iters,
        &mut [
            case(|| host(cached(&warm)?.0)),
            case(|| host(full(true)?)),
            case(|| host(full(false)?)),
            case(|| host(cached(&empty)?.0)),
        ],
    )?;
    let encode_t = time(&dev, iters, || {
        encode(n_obs)?;
        Ok(())
    })?;
    let figures = |pick: fn(&Timing) -> f64| {
        let [a, b, c, d] = [0, 1, 2, 3].map(|i| pick(&timings[i]));
        json!({
            "cached_ms": a * 1e3,
            "shared_ms": b * 1e3,
            "plain_ms": c * 1e3,
            "cold_cache_ms": d * 1e3,
            "speedup_over_shared": b / a,
            "speedup_over_plain": c / a,
            "encode_ms": pick(&encode_t) * 1e3,
        })
    };
    let mut out = json!({
        "preset": preset,
        "device": "cpu",
        "mode": "prefix",
        "scope": "sampling from the encoded clip (encode_ms apart)",
        "samples": samples,
        "steps": timesteps,
        "len": len,
        "n_obs": n_obs,
        "iters": iters,
        "threads": rayon::current_num_threads(),
        "cache": {"reused": stats.reused, "computed": stats.computed},
        "cache_mib": warm.memory_bytes() as f64 / (1u64 << 20) as f64,
        "cold_cache": {"reused": cold_stats.reused, "computed": cold_stats.computed},
        "max_abs_difference_to_shared": diff_shared,
        "max_abs_difference_to_plain": diff_plain,
    });
    merge(&mut out, figures(Timing::best), figures(Timing::median));
    if bf16 {
        let half = || -> anyhow::Result<Tensor> {
            Ok(pipe_as(true, Precision::Bf16).run_many(&enc, &masks, &mut noise(), samples)?)
        };
        let diff = max_diff(&cached_as(&warm, Precision::Bf16)?.0, full(false)?)?;
        let t = time_each(
            &dev,
            iters,
            &mut [case(|| host(cached_as(&warm, Precision::Bf16)?.0)), case(|| host(half()?))],
        )?;
        let fig = |a: f64, b: f64| json!({"cached_ms": a * 1e3, "shared_ms": b * 1e3, "speedup_over_shared": b / a});
        let mut b = json!({"max_abs_difference_to_plain": diff});
        merge(&mut b, fig(t[0].best, t[1].best), fig(t[0].median, t[1].median));
        out.as_object_mut().expect("an object").insert("bf16".into(), b);
    }
    Ok(out)
}
