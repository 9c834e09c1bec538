//! `madiff demo`: the embedded default. Generates synthetic egocentric reaching clips in memory,
//! trains a small MADiff with the full objective and the fused AdamW, samples the held-out clips
//! with the official sampler and compares ADE/FDE with constant-velocity extrapolation (CVH).
//!
//! The world is deliberately small (it runs in a few minutes on 2 cores): a hand reaches a
//! target with a minimum-jerk, curved profile while the camera pans; per-frame positions are in
//! each frame's own pixels, the homographies map frames to the first (canvas) frame, and the
//! visual features show the target and the hand where the frame sees them.

use anyhow::Context;
use candle_core::{Device, Tensor};
use madiff_model::diffusion::{
    sample, training_losses, LossAwareSampler, NoiseSchedule, SampleOptions, SeededNoise,
};
use madiff_model::losses::LossWeights;
use madiff_model::madiff::hold_future_motion;
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::{Batch, Madiff, Masks, ModelConfig, ParamStore};
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde_json::json;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

/// Frames per clip (padded length).
const LEN: usize = 20;
/// Frame size in pixels (homographies are in these units, as official).
const W: f32 = 320.0;
const H: f32 = 180.0;

/// One synthetic clip: centred normalised waypoints, features, homographies, valid frames.
struct Clip {
    traj: Vec<f32>,
    glip: Vec<f32>,
    motion: Vec<f32>,
    n: usize,
}

fn minimum_jerk(s: f32) -> f32 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

fn clip(cfg: &ModelConfig, rng: &mut StdRng) -> Clip {
    let n = rng.random_range(14..=LEN);
    let (cells_h, cells_w, c) = (cfg.glip_h, cfg.glip_w, cfg.glip_channels);
    // Canvas-frame start (lower border) and target; a lateral bow; reach ends at 60-100 % of the clip.
    let start = [rng.random_range(0.2..0.8f32), rng.random_range(0.85..0.98f32)];
    let target = [rng.random_range(0.15..0.85f32), rng.random_range(0.2..0.6f32)];
    let bow = rng.random_range(-0.15..0.15f32);
    let end = rng.random_range(0.6..1.0f32) * n as f32;
    // Camera pan in pixels per frame (some heads nearly still).
    let pan = if rng.random_bool(0.2) {
        [0.0, 0.0]
    } else {
        [rng.random_range(-3.0..3.0f32), rng.random_range(-1.5..1.5f32)]
    };
    let mut traj = vec![0f32; LEN * 2];
    let mut glip = vec![0f32; LEN * c * cells_h * cells_w];
    let mut motion = vec![0f32; LEN * 9];
    for l in 0..n {
        let s = minimum_jerk(l as f32 / end);
        let dir = [target[0] - start[0], target[1] - start[1]];
        let side = [-dir[1], dir[0]];
        let b = bow * (std::f32::consts::PI * s).sin();
        let canvas = [start[0] + s * dir[0] + b * side[0], start[1] + s * dir[1] + b * side[1]];
        // Frame l sees the canvas shifted by the accumulated pan: x_l = x_canvas − pan·l.
        let off = [pan[0] * l as f32 / W, pan[1] * l as f32 / H];
        let own = [canvas[0] - off[0], canvas[1] - off[1]];
        traj[l * 2] = own[0] - 0.5;
        traj[l * 2 + 1] = own[1] - 0.5;
        // H_l maps frame-l pixels into the canvas: a translation by +pan·l.
        let m = &mut motion[l * 9..(l + 1) * 9];
        m.copy_from_slice(&[1.0, 0.0, pan[0] * l as f32, 0.0, 1.0, pan[1] * l as f32, 0.0, 0.0, 1.0]);
        // Features: channel 0 shows the target, channel 1 the hand (in this frame's view).
        let tgt = [target[0] - off[0], target[1] - off[1]];
        for (ch, p) in [(0usize, tgt), (1usize, own)] {
            for i in 0..cells_h {
                for j in 0..cells_w {
                    let cx = (j as f32 + 0.5) / cells_w as f32;
                    let cy = (i as f32 + 0.5) / cells_h as f32;
                    let d2 = (cx - p[0]).powi(2) + (cy - p[1]).powi(2);
                    glip[((l * c + ch) * cells_h + i) * cells_w + j] = (-d2 / 0.01).exp();
                }
            }
        }
        for ch in 2..c {
            for k in 0..cells_h * cells_w {
                glip[(l * c + ch) * cells_h * cells_w + k] = rng.random_range(-0.1..0.1f32);
            }
        }
    }
    Clip { traj, glip, motion, n }
}

fn to_batch(cfg: &ModelConfig, clips: &[Clip], dev: &Device) -> anyhow::Result<Batch> {
    let b = clips.len();
    let cat = |f: &dyn Fn(&Clip) -> &Vec<f32>| {
        clips.iter().flat_map(|c| f(c).iter().copied()).collect::<Vec<f32>>()
    };
    Ok(Batch {
        traj: Tensor::from_vec(cat(&|c| &c.traj), (b, LEN, 2), dev)?,
        glip: Tensor::from_vec(cat(&|c| &c.glip), (b, LEN, cfg.glip_channels, cfg.glip_h, cfg.glip_w), dev)?,
        motion: Tensor::from_vec(cat(&|c| &c.motion), (b, LEN, 3, 3), dev)?,
        n_valid: clips.iter().map(|c| c.n).collect(),
    })
}

/// ADE and FDE of predicted vs true future waypoints in [0,1] image coordinates, per clip then
/// averaged over clips (the USST/MADiff protocol).
fn displacement(pred: &[f32], clips: &[Clip], masks: &Masks) -> (f64, f64) {
    let (mut ade, mut fde) = (0.0, 0.0);
    for (i, c) in clips.iter().enumerate() {
        let no = masks.n_obs[i];
        let errs: Vec<f64> = (no..c.n)
            .map(|l| {
                let p = &pred[(i * LEN + l) * 2..][..2];
                let g = &c.traj[l * 2..][..2];
                (((p[0] - g[0]) as f64).powi(2) + ((p[1] - g[1]) as f64).powi(2)).sqrt()
            })
            .collect();
        ade += errs.iter().sum::<f64>() / errs.len() as f64;
        fde += *errs.last().unwrap_or(&0.0);
    }
    (ade / clips.len() as f64, fde / clips.len() as f64)
}

/// Constant velocity from the last two observed points.
fn cvh(clips: &[Clip], masks: &Masks) -> Vec<f32> {
    let mut out = vec![0f32; clips.len() * LEN * 2];
    for (i, c) in clips.iter().enumerate() {
        let no = masks.n_obs[i];
        let (a, b) = (&c.traj[(no - 2) * 2..][..2], &c.traj[(no - 1) * 2..][..2]);
        for l in no..c.n {
            let k = (l - no + 1) as f32;
            out[(i * LEN + l) * 2] = b[0] + k * (b[0] - a[0]);
            out[(i * LEN + l) * 2 + 1] = b[1] + k * (b[1] - a[1]);
        }
    }
    out
}

/// Runs the demo and writes `out/report.json`.
pub fn run(out: &Path, steps: usize, seed: u64) -> anyhow::Result<ExitCode> {
    let dev = Device::Cpu;
    let cfg = ModelConfig { hidden: 64, n_layers: 2, ..ModelConfig::small() };
    let mut rng = StdRng::seed_from_u64(seed);
    let train: Vec<Clip> = (0..512).map(|_| clip(&cfg, &mut rng)).collect();
    let mut test_rng = StdRng::seed_from_u64(seed ^ 0x7e57);
    let test: Vec<Clip> = (0..128).map(|_| clip(&cfg, &mut test_rng)).collect();

    let store = ParamStore::new(&dev, seed, true);
    let model = Madiff::new(&cfg, &store)?;
    let mut opt = AdamW::official(store.vars(), AdamWConfig { lr: 1e-3, ..Default::default() });
    let sched = NoiseSchedule::sqrt(1000);
    let mut sampler = LossAwareSampler::new(1000, seed);
    let mut noise = SeededNoise::new(seed + 1);
    let weights = LossWeights::paper();
    let bs = 32;
    let bar = indicatif::ProgressBar::new(steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} {msg}").context("progress style")?,
    );
    let t0 = Instant::now();
    let mut curve = Vec::with_capacity(steps);
    for step in 0..steps {
        let idx: Vec<usize> = (0..bs).map(|_| rng.random_range(0..train.len())).collect();
        let clips: Vec<Clip> = idx
            .iter()
            .map(|&i| Clip {
                traj: train[i].traj.clone(),
                glip: train[i].glip.clone(),
                motion: train[i].motion.clone(),
                n: train[i].n,
            })
            .collect();
        let batch = to_batch(&cfg, &clips, &dev)?;
        let masks = Masks::new(&batch.n_valid, LEN, &dev)?;
        let draw = sampler.sample(bs);
        let l = training_losses(&model, &batch, &masks, &sched, &draw, &weights, &mut noise)?;
        let loss = l.loss.to_scalar::<f32>()?;
        anyhow::ensure!(loss.is_finite(), "training diverged at step {step} (loss {loss})");
        opt.step(&l.loss.backward()?)?;
        let totals: Vec<f64> = l.total.to_vec1::<f32>()?.iter().map(|&v| v as f64).collect();
        sampler.update(&draw.t, &totals);
        curve.push(loss);
        bar.set_message(format!("loss {loss:.4}"));
        bar.inc(1);
    }
    bar.finish();
    let train_secs = t0.elapsed().as_secs_f64();

    let batch = to_batch(&cfg, &test, &dev)?;
    let masks = Masks::new(&batch.n_valid, LEN, &dev)?;
    let held = Batch { motion: hold_future_motion(&batch.motion, &masks)?, ..batch };
    let enc = model.encode(&held, &masks)?;
    let run =
        sample(&model, &enc, &masks, &sched, &SampleOptions::official(), &mut SeededNoise::new(seed + 2))?;
    let pred = run.waypoints.flatten_all()?.to_vec1::<f32>()?;
    let (ade, fde) = displacement(&pred, &test, &masks);
    let (cade, cfde) = displacement(&cvh(&test, &masks), &test, &masks);
    let report = json!({
        "methods": {
            "madiff": {"ADE": ade, "FDE": fde},
            "cvh": {"ADE": cade, "FDE": cfde},
        },
        "train": {"steps": steps, "batch": bs, "seconds": train_secs, "clips_per_second": (steps * bs) as f64 / train_secs,
                  "first_loss": curve.first(), "last_loss": curve.last()},
        "test_clips": test.len(),
        "seed": seed,
    });
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("report.json");
    let tmp = out.join(".report.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    eprintln!("report written to {}", path.display());
    Ok(ExitCode::SUCCESS)
}
