//! One clip forecast end to end, and a streaming forecast from a prefix cache.

use super::denoiser::random_clip;
use super::flops::{denoiser_flops, motion_half_flops, shared_call_flops};
use super::{case, merge, sgemm_case, time, time_each, Timing};
use crate::diffusion::{NoiseSchedule, Precision, PrefixCache, SampleOptions, SamplingPipeline, SeededNoise};
use crate::madiff::{hold_future_motion, observed_frames};
use crate::{Batch, Madiff, Masks, ModelConfig, ParamStore, Preset, PresetName, Result};
use candle_core::{Device, Tensor};
use serde_json::json;

/// What `madiff bench forecast` and `madiff bench prefix` sample: `samples` samples of one clip
/// of `len` frames (all valid, the first floor(0.6·len) observed) in `steps` denoising steps.
#[derive(Debug, Clone, Copy)]
pub struct ClipBench {
    /// Samples drawn for the clip.
    pub samples: usize,
    /// Denoising steps (the official sampler takes 4: t = 999, 666, 333, 0).
    pub steps: usize,
    /// Frames of the clip.
    pub len: usize,
    /// Timed repetitions of each path after one warm-up.
    pub iters: usize,
    /// Also time the reusing paths in bf16.
    pub bf16: bool,
}

impl ClipBench {
    fn checked(&self, cfg: &ModelConfig) -> Result<Sampling> {
        let ClipBench { samples, steps, len, bf16, .. } = *self;
        ensure!(
            samples > 0 && steps > 0 && len > 1 && len <= cfg.max_positions,
            "--samples and --steps must be positive and --len in 2..={}",
            cfg.max_positions
        );
        Ok(Sampling { samples, steps, len, bf16 })
    }
}

/// Times one clip forecast of the `preset` model end to end on the CPU, with reuse and on the
/// plain path, and returns the figures as JSON.
pub fn forecast(preset: PresetName, b: &ClipBench) -> Result<serde_json::Value> {
    let cfg = Preset::get(preset).model;
    let sampling = b.checked(&cfg)?;
    run_forecast(&cfg, preset, sampling, b.iters.max(1))
}

/// Times a streaming forecast of the `preset` model from a prefix cache on the CPU, beside the
/// shared-prefix and plain paths, and returns the figures as JSON.
pub fn prefix(preset: PresetName, b: &ClipBench) -> Result<serde_json::Value> {
    let cfg = Preset::get(preset).model;
    let sampling = b.checked(&cfg)?;
    run_prefix(&cfg, preset, sampling, b.iters.max(1))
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
fn run_forecast(
    cfg: &ModelConfig,
    preset: PresetName,
    Sampling { samples, steps, len, bf16 }: Sampling,
    iters: usize,
) -> Result<serde_json::Value> {
    let dev = Device::Cpu;
    let ClipSetup { model, schedule, timesteps, opts, clip } = clip_setup(cfg, preset, steps, len)?;
    let run_as = |reuse: bool, precision: Precision| -> Result<Tensor> {
        let masks = Masks::new(&clip.n_valid, len, &dev)?;
        let batch = Batch { motion: hold_future_motion(&clip.motion, &masks)?, ..clip.clone() };
        let enc = model.encode(&batch, &masks)?;
        let pipe =
            SamplingPipeline { reuse, precision, ..SamplingPipeline::from_options(&model, &schedule, &opts) };
        Ok(pipe.run_many(&enc, &masks, &mut SeededNoise::new(4), samples)?)
    };
    let run = |reuse: bool| run_as(reuse, Precision::F32);
    let max_diff =
        |a: Tensor, b: &Tensor| -> Result<f32> { Ok((a - b)?.abs()?.max_all()?.to_scalar::<f32>()?) };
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
            case(|| -> Result<_> { Ok(run(true)?.flatten_all()?.to_vec1::<f32>()?) }),
            case(|| -> Result<_> { Ok(run(false)?.flatten_all()?.to_vec1::<f32>()?) }),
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
                case(|| -> Result<_> { Ok(run_as(true, Precision::Bf16)?.flatten_all()?.to_vec1::<f32>()?) }),
                case(|| -> Result<_> { Ok(run(true)?.flatten_all()?.to_vec1::<f32>()?) }),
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

fn clip_setup(cfg: &ModelConfig, preset: PresetName, steps: usize, len: usize) -> Result<ClipSetup> {
    let model = Madiff::new(cfg, &ParamStore::new(&Device::Cpu, 1, false))?;
    let schedule = NoiseSchedule::sqrt(1000);
    let (gap, timesteps) = skipped_gap(&schedule, steps)?;
    let opts = SampleOptions { gap, ..Preset::get(preset).sampling };
    let clip = random_clip(cfg, len)?;
    Ok(ClipSetup { model, schedule, timesteps, opts, clip })
}

fn skipped_gap(schedule: &NoiseSchedule, steps: usize) -> Result<(usize, Vec<usize>)> {
    let gap = match steps {
        1 => schedule.len(),
        s => (schedule.len() - 1) / (s - 1),
    };
    let timesteps = schedule.skipped_timesteps(gap);
    ensure!(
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
fn run_prefix(
    cfg: &ModelConfig,
    preset: PresetName,
    Sampling { samples, steps, len, bf16 }: Sampling,
    iters: usize,
) -> Result<serde_json::Value> {
    ensure!(!bf16 || crate::ops::bf16_available(), "--bf16 needs a CPU with AMX (amx-bf16, amx-tile)");
    let dev = Device::Cpu;
    let ClipSetup { model, schedule, timesteps, opts, clip } = clip_setup(cfg, preset, steps, len)?;
    let n_obs = observed_frames(len);
    ensure!(n_obs >= 1, "--len {len}: no observed frame to cache");
    // The clip as a stream sees it with `n` frames observed: the future egomotion holds the
    // last observed homography.
    let encode = |n: usize| -> Result<(crate::Encoded, Masks)> {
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
    let cached_as =
        |cache: &PrefixCache, precision: Precision| -> Result<(Tensor, crate::diffusion::CacheStats)> {
            let mut cache = cache.clone();
            Ok(pipe_as(true, precision).run_many_cached(&enc, &masks, &mut noise(), samples, &mut cache)?)
        };
    let cached = |cache: &PrefixCache| cached_as(cache, Precision::F32);
    let full =
        |reuse: bool| -> Result<Tensor> { Ok(pipe(reuse).run_many(&enc, &masks, &mut noise(), samples)?) };
    let (cached_w, stats) = cached(&warm)?;
    let (_, cold_stats) = cached(&PrefixCache::new())?;
    ensure!(stats.cached, "the {preset:?} denoiser cannot continue a prefix cache");
    let max_diff =
        |a: &Tensor, b: Tensor| -> Result<f32> { Ok((a - b)?.abs()?.max_all()?.to_scalar::<f32>()?) };
    let diff_shared = max_diff(&cached_w, full(true)?)?;
    let diff_plain = max_diff(&cached_w, full(false)?)?;
    let empty = PrefixCache::new();
    let host = |w: Tensor| -> Result<Vec<f32>> { Ok(w.flatten_all()?.to_vec1::<f32>()?) };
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
        let half = || -> Result<Tensor> {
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
