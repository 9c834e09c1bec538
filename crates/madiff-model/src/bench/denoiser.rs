//! One denoiser call (or a training step) on random inputs, and the call inside sampling.

use super::flops::{denoiser_flops, shared_call_flops};
use super::{
    case, case_mut, device_name, merge, peak_rss_mib, phase_medians, sgemm_case, sgemm_gflops, time,
    time_each,
};
use crate::denoiser::SharedHoiMamba;
use crate::diffusion::{NoiseSource, SeededNoise};
use crate::madiff::observed_frames;
use crate::optim::{AdamW, AdamWConfig};
use crate::{Batch, Kernels, ModelConfig, ParamStore, PresetName, Result};
use candle_core::{Device, Tensor};
use serde_json::json;
use std::time::Instant;

/// What `madiff bench denoiser` times: `batch` items of `len` frames, inference or (with `train`)
/// a training step; on the CPU optionally the call inside sampling on items made of
/// `batch / samples` clips with `samples` copies each, and its bf16 arithmetic.
#[derive(Debug, Clone, Copy)]
pub struct DenoiserBench {
    /// Clips per batch.
    pub batch: usize,
    /// Padded clip length.
    pub len: usize,
    /// A training step (forward, backward, AdamW) instead of inference.
    pub train: bool,
    /// Copies per clip for the call inside sampling (`None`: that call is not timed unless `bf16`).
    pub samples: Option<usize>,
    /// Also time the call inside sampling in bf16.
    pub bf16: bool,
    /// Timed repetitions after one warm-up.
    pub iters: usize,
}

/// Times one denoiser call of `cfg` (or a training step) on `dev` and returns the figures as
/// JSON; errors name the option at fault (`--batch`, `--len`, `--samples`, `--bf16`).
pub fn denoiser(
    cfg: &ModelConfig,
    preset: PresetName,
    b: &DenoiserBench,
    dev: &Device,
) -> Result<serde_json::Value> {
    let DenoiserBench { batch, len, train, samples, bf16, iters } = *b;
    ensure!(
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
        ensure!(
            dev.is_cpu(),
            "{flag}: the call inside sampling runs on the CPU only; drop {flag} with --device {}",
            super::device_name(dev)
        );
    }
    let samples = samples.unwrap_or(1);
    ensure!(samples > 0 && batch % samples == 0, "--samples must be positive and divide --batch ({batch})");
    run(cfg, preset, Shape { batch, len, samples, bf16, asked }, train, iters.max(1), dev)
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

fn run(
    cfg: &ModelConfig,
    preset: PresetName,
    shape: Shape,
    train: bool,
    iters: usize,
    dev: &Device,
) -> Result<serde_json::Value> {
    let Shape { batch, len, .. } = shape;
    let store = ParamStore::new(dev, 1, train);
    let model = crate::denoiser::HoiMamba::new(cfg, &store.root().pp("model_denoise"))?;
    if let Some(flag) = shape.asked {
        ensure!(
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
                let base = crate::denoiser::HoiMamba::new(cfg, &base_store.root().pp("model_denoise"))?;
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
            let grads = crate::autograd::backward(&out.mul(&probe)?.sum_all()?)?;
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
                base_opt.step(&crate::autograd::backward(&out.mul(&probe)?.sum_all()?)?)?;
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
    model: &crate::denoiser::HoiMamba,
    Shape { batch, len, samples, bf16, .. }: Shape,
    iters: usize,
    x: &Tensor,
    m: &Tensor,
) -> Result<serde_json::Value> {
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
pub(super) fn random_clip(cfg: &ModelConfig, len: usize) -> Result<Batch> {
    let dev = Device::Cpu;
    let mut r = SeededNoise::new(3);
    let traj = (r.draw(&[1, len, 2], &dev)? * 0.2)?;
    let visual = r.draw(&[1, len, cfg.visual_channels, cfg.visual_h, cfg.visual_w], &dev)?;
    let eye = Tensor::eye(3, candle_core::DType::F32, &dev)?.reshape((1, 1, 3, 3))?;
    let motion = (r.draw(&[1, len, 3, 3], &dev)? * 0.05)?.broadcast_add(&eye)?;
    Ok(Batch { traj, visual, motion, n_valid: vec![len] })
}
