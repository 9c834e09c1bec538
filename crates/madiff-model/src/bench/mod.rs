//! `madiff bench`'s measurements: throughput of the denoiser (inference, or a training step with
//! backward and AdamW), of the selective scan, of a whole forecast (one clip, inputs to waypoints)
//! and of a streaming forecast from a prefix cache, each against a same-run sgemm yardstick on
//! the same threads, on the CPU or (in a `cuda` build) a GPU. On a GPU every timed run ends with
//! a device synchronisation, and the yardstick is cuBLAS's sgemm on the same device.
//!
//! Every timing is taken over `iters` runs after one warm-up. The JSON's figures are the best
//! run (`"statistic": "best"`, the least noisy estimate on a shared machine, and the statistic
//! of the yardstick); its `median` object repeats every time-derived figure for the median run.
//! [`flops`] is the FLOP model the throughputs are computed with.

/// Returns an input error (field `bench`) with the formatted message unless `cond` holds.
macro_rules! ensure {
    ($cond:expr, $($msg:tt)+) => {
        if !$cond {
            return Err($crate::Error::input("madiff bench", format!($($msg)+)));
        }
    };
}

mod clip;
mod denoiser;
pub mod flops;
mod scan;

pub use clip::{forecast, prefix, ClipBench};
pub use denoiser::{denoiser, DenoiserBench};
pub use scan::scan;

use crate::{Error, ModelConfig, Result};
use candle_core::{Device, Tensor};
use serde_json::json;
use std::time::Instant;

/// The best and the median of a benchmark's timed runs, in seconds.
#[derive(Debug, Clone, Copy)]
pub(super) struct Timing {
    pub(super) best: f64,
    pub(super) median: f64,
}

impl Timing {
    pub(super) fn best(&self) -> f64 {
        self.best
    }
    pub(super) fn median(&self) -> f64 {
        self.median
    }
}

/// Times `iters` runs after one warm-up. Each run ends with a synchronisation of `dev`, so GPU
/// work is timed to its completion.
pub(super) fn time<F: FnMut() -> Result<()>>(dev: &Device, iters: usize, f: F) -> Result<Timing> {
    let mut fs: [Case<'_>; 1] = [Box::new(f)];
    Ok(time_each(dev, iters, &mut fs)?[0])
}

/// A case of [`time_each`]: a closure whose output is dropped.
pub(super) type Case<'a> = Box<dyn FnMut() -> Result<()> + 'a>;

/// `f` as a [`Case`].
pub(super) fn case<'a, T, E: Into<Error>>(f: impl Fn() -> std::result::Result<T, E> + 'a) -> Case<'a> {
    Box::new(move || f().map(drop).map_err(Into::into))
}

/// A [`Case`] from a closure that needs mutable state (an optimiser).
pub(super) fn case_mut<'a>(f: impl FnMut() -> Result<()> + 'a) -> Case<'a> {
    Box::new(f)
}

/// Times `iters` runs of each of `fs` after one warm-up each, alternating between them so that
/// a change of the machine's load reaches all of them alike.
pub(super) fn time_each(dev: &Device, iters: usize, fs: &mut [Case<'_>]) -> Result<Vec<Timing>> {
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
pub(super) fn phase_medians(runs: &[[f64; 3]], batch: usize) -> serde_json::Value {
    let median = |i: usize| {
        let mut v: Vec<f64> = runs.iter().map(|r| r[i]).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN) * 1e3 / batch as f64
    };
    json!({ "forward": median(0), "backward": median(1), "optimizer": median(2) })
}

/// Adds the best run's figures to `out` with `"statistic": "best"` and the median run's as its
/// `median` object.
pub(super) fn merge(out: &mut serde_json::Value, best: serde_json::Value, median: serde_json::Value) {
    if let (Some(o), serde_json::Value::Object(b)) = (out.as_object_mut(), best) {
        o.insert("statistic".into(), json!("best"));
        o.extend(b);
        o.insert("median".into(), median);
    }
}

/// `cpu` or `cuda:N` for the JSON.
pub(super) fn device_name(dev: &Device) -> String {
    match dev.location() {
        candle_core::DeviceLocation::Cpu => "cpu".to_string(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        other => format!("{other:?}"),
    }
}

/// The sgemm yardstick's product: the in_proj-shaped (rows, k) × (k, 2·d_inner), as a closure
/// to time and its FLOPs.
pub(super) type Sgemm = (Case<'static>, f64);

/// The yardstick's right operand is a contiguous (k, 2·d_inner) matrix, the layout the gemm
/// kernels read fastest (PyTorch's (out, in) weight, transposed, is repacked on every call).
pub(super) fn sgemm_case(cfg: &ModelConfig, rows: usize, k: usize, dev: &Device) -> Result<Sgemm> {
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
pub(super) fn sgemm_gflops(
    cfg: &ModelConfig,
    rows: usize,
    k: usize,
    iters: usize,
    dev: &Device,
) -> Result<f64> {
    let (f, flops) = sgemm_case(cfg, rows, k, dev)?;
    Ok(flops / time(dev, iters.max(10), f)?.best / 1e9)
}

pub(super) fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
