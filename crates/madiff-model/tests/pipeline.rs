//! The sampling pipeline and the training objective against plain loops written out here with
//! the same tensor operations: bit-identical results of the plain path for every scheduler, with
//! and without CDC and temperature, for every denoiser kind; the reusing path against the plain
//! one; and the pipeline over a denoiser that is not MADiff.

#[allow(dead_code)] // the helpers other test files use
mod common;

use candle_core::{Device, Tensor};
use common::{batch, tiny, values};
use madiff_model::diffusion::schedule::WhereF32;
use madiff_model::diffusion::{
    sample, training_losses, CdcGrid, Ddim, LatentDenoiser, LossAwareSampler, NoiseSchedule, NoiseSource,
    Precision, SampleOptions, SamplerKind, SamplingPipeline, Scheduler, SeededNoise, SkippedDdpm,
    TimestepDraw,
};
use madiff_model::losses::{self, LossWeights};
use madiff_model::{Batch, DenoiserKind, Encoded, Madiff, Masks, ModelConfig, ParamStore};

/// A small model of each denoiser kind.
fn configs() -> Vec<ModelConfig> {
    let of_kind = |denoiser| ModelConfig { denoiser, ..tiny() };
    vec![ModelConfig::small(), of_kind(DenoiserKind::Mlp), of_kind(DenoiserKind::Transformer)]
}

/// The plain pipeline `opts` describe (no reuse across steps and samples).
fn plain<'a>(model: &'a Madiff, sched: &NoiseSchedule, opts: &SampleOptions) -> SamplingPipeline<'a> {
    SamplingPipeline { reuse: false, ..SamplingPipeline::from_options(model, sched, opts) }
}

fn bits(t: &Tensor) -> Vec<u32> {
    values(t).iter().map(|v| v.to_bits()).collect()
}

fn per_batch(v: f64, b: usize) -> Tensor {
    Tensor::from_vec(vec![v as f32; b], (b, 1, 1), &Device::Cpu).unwrap()
}

/// The reverse process written out: start state, then per listed timestep denoise, CDC, the
/// DDPM posterior step or the DDIM step, and anchoring. Returns every state and the waypoints.
fn reference(
    model: &Madiff,
    enc: &Encoded,
    masks: &Masks,
    sched: &NoiseSchedule,
    opts: &SampleOptions,
    seed: u64,
) -> (Vec<Tensor>, Tensor) {
    let mut noise = SeededNoise::new(seed);
    let dev = Device::Cpu;
    let f = &enc.latent;
    let b = f.dim(0).unwrap();
    let obs3 = masks.obs.unsqueeze(2).unwrap().broadcast_as(f.shape()).unwrap();
    let fut3 = masks.future.unsqueeze(2).unwrap().broadcast_as(f.shape()).unwrap();
    let tau = opts.temperature;
    let start =
        fut3.where_cond_f32(&noise.draw(f.dims(), &dev).unwrap().affine(tau, 0.0).unwrap(), f).unwrap();
    let steps: Vec<usize> = (0..sched.len()).rev().step_by(opts.gap).collect();
    let mut x = start.clone();
    let mut states = Vec::new();
    for (k, &t) in steps.iter().enumerate() {
        let mut x0 = model.denoiser.forward(&x, &vec![t as f32; b], &enc.motion).unwrap();
        if let Some(grid) = &opts.cdc {
            let px = grid.round(&model.decode(&x0).unwrap()).unwrap();
            x0 = fut3.where_cond_f32(&model.reencode(&px, &enc.visual).unwrap(), &x0).unwrap();
        }
        let z = noise.draw(f.dims(), &dev).unwrap().affine(tau, 0.0).unwrap();
        x = match opts.kind {
            SamplerKind::Ddpm => {
                let mean = (x0.broadcast_mul(&per_batch(sched.coef1[t], b)).unwrap()
                    + x.broadcast_mul(&per_batch(sched.coef2[t], b)).unwrap())
                .unwrap();
                match t {
                    0 => mean,
                    _ => (mean + z.affine((0.5 * sched.model_log_variance[t]).exp(), 0.0).unwrap()).unwrap(),
                }
            }
            SamplerKind::Ddim => {
                let a_t = sched.alphas_cumprod[t];
                let a_prev = steps.get(k + 1).map_or(1.0, |&p| sched.alphas_cumprod[p]);
                let eps = ((&x - x0.affine(a_t.sqrt(), 0.0).unwrap()).unwrap() / (1.0 - a_t).sqrt()).unwrap();
                let sigma =
                    opts.eta * ((1.0 - a_prev) / (1.0 - a_t)).sqrt() * (1.0 - a_t / a_prev).max(0.0).sqrt();
                let dir = (1.0 - a_prev - sigma * sigma).max(0.0).sqrt();
                let mut next =
                    (x0.affine(a_prev.sqrt(), 0.0).unwrap() + eps.affine(dir, 0.0).unwrap()).unwrap();
                if sigma > 0.0 {
                    next = (next + z.affine(sigma, 0.0).unwrap()).unwrap();
                }
                next
            }
        };
        x = obs3.where_cond_f32(&start, &x).unwrap();
        states.push(x.clone());
    }
    let waypoints = model.decode(&x).unwrap();
    (states, waypoints)
}

fn option_grid() -> Vec<SampleOptions> {
    let o = SampleOptions::official();
    let (ddim, grid) = (SamplerKind::Ddim, Some(CdcGrid::egopat3d()));
    vec![
        o,
        SampleOptions { gap: 250, ..o },
        SampleOptions { kind: ddim, ..o },
        SampleOptions { gap: 250, kind: ddim, eta: 1.0, ..o },
        SampleOptions { gap: 100, kind: ddim, eta: 0.5, temperature: 0.5, ..o },
        SampleOptions { cdc: grid, ..o },
        SampleOptions { kind: ddim, eta: 0.3, cdc: grid, temperature: 0.7, ..o },
    ]
}

fn encoded(cfg: &ModelConfig) -> (Madiff, Batch, Masks, Encoded) {
    let model = Madiff::new(cfg, &ParamStore::new(&Device::Cpu, 5, false)).unwrap();
    let b = batch(cfg, &[12, 7], 12, 105);
    let masks = Masks::new(&b.n_valid, 12, &Device::Cpu).unwrap();
    let enc = model.encode(&b, &masks).unwrap();
    (model, b, masks, enc)
}

#[test]
fn the_pipeline_reproduces_the_reference_loop_bit_for_bit() {
    let sched = NoiseSchedule::sqrt(1000);
    for cfg in configs() {
        let (model, _, masks, enc) = encoded(&cfg);
        for opts in option_grid() {
            let (states, waypoints) = reference(&model, &enc, &masks, &sched, &opts, 11);
            let run = plain(&model, &sched, &opts).run(&enc, &masks, &mut SeededNoise::new(11)).unwrap();
            let what = format!("{:?} {opts:?}", cfg.denoiser);
            assert_eq!(run.steps, (0..1000).rev().step_by(opts.gap).collect::<Vec<_>>(), "{what}");
            assert_eq!(run.states.len(), states.len(), "{what}");
            for (got, want) in run.states.iter().zip(&states) {
                assert_eq!(bits(got), bits(want), "{what}");
            }
            assert_eq!(bits(&run.waypoints), bits(&waypoints), "{what}");
        }
    }
}

#[test]
fn schedulers_built_by_hand_equal_the_options_and_many_samples_equal_a_tiled_run() {
    let sched = NoiseSchedule::sqrt(1000);
    let (model, _, masks, enc) = encoded(&ModelConfig::small());
    let by_hand: [(Box<dyn Scheduler>, SampleOptions); 2] = [
        (Box::new(SkippedDdpm::new(&sched, 333)), SampleOptions::official()),
        (
            Box::new(Ddim::new(&sched, 250, 0.5)),
            SampleOptions { gap: 250, kind: SamplerKind::Ddim, eta: 0.5, ..SampleOptions::official() },
        ),
    ];
    for (scheduler, opts) in by_hand {
        let pipe =
            SamplingPipeline { temperature: 0.8, reuse: false, ..SamplingPipeline::new(&model, scheduler) };
        let got = pipe.run(&enc, &masks, &mut SeededNoise::new(3)).unwrap();
        let opts = SampleOptions { temperature: 0.8, ..opts };
        let (_, want) = reference(&model, &enc, &masks, &sched, &opts, 3);
        assert_eq!(bits(&got.waypoints), bits(&want), "{opts:?}");
    }
    // k samples: one run over the batch tiled k times, sample-major.
    let k = 3;
    let w = plain(&model, &sched, &SampleOptions::official())
        .run_many(&enc, &masks, &mut SeededNoise::new(4), k)
        .unwrap();
    let tile = |t: &Tensor| Tensor::cat(&vec![t; k], 0).unwrap();
    let enc_k = Encoded {
        motion: tile(&enc.motion),
        visual: tile(&enc.visual),
        loc: tile(&enc.loc),
        latent: tile(&enc.latent),
    };
    let masks_k = Masks::new(&[12, 7, 12, 7, 12, 7], 12, &Device::Cpu).unwrap();
    let (_, want) = reference(&model, &enc_k, &masks_k, &sched, &SampleOptions::official(), 4);
    assert_eq!(w.dims(), &[k, 2, 12, 2]);
    assert_eq!(bits(&w), bits(&want));
}

/// Largest absolute difference of two tensors of one shape.
fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    values(a).iter().zip(values(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn reuse_across_steps_and_samples_equals_the_plain_path() {
    // Without CDC: its rounding to pixels can turn a last-bit difference into a pixel's.
    let sched = NoiseSchedule::sqrt(1000);
    let o = SampleOptions::official();
    let grid = [o, SampleOptions { kind: SamplerKind::Ddim, eta: 0.5, temperature: 0.7, ..o }];
    for cfg in configs() {
        let (model, _, masks, enc) = encoded(&cfg);
        for opts in grid {
            let what = format!("{:?} {opts:?}", cfg.denoiser);
            let reuse = SamplingPipeline::from_options(&model, &sched, &opts);
            let (a, b) = (
                reuse.run(&enc, &masks, &mut SeededNoise::new(8)).unwrap(),
                plain(&model, &sched, &opts).run(&enc, &masks, &mut SeededNoise::new(8)).unwrap(),
            );
            for (x, y) in a.states.iter().zip(&b.states) {
                assert!(max_diff(x, y) < 1e-4, "{what}: a state differs by {}", max_diff(x, y));
            }
            assert!(max_diff(&a.waypoints, &b.waypoints) < 1e-5, "{what}");
            // Three samples per clip share the anchored past (n_obs 7 and 4: 4 frames).
            let many = |p: &SamplingPipeline| p.run_many(&enc, &masks, &mut SeededNoise::new(9), 3).unwrap();
            let (a, b) = (many(&reuse), many(&plain(&model, &sched, &opts)));
            let d = max_diff(&a, &b);
            assert!(d < 1e-5, "{what}: {} samples differ by {d}", a.dim(0).unwrap());
            if cfg.denoiser != DenoiserKind::Mamba {
                assert_eq!(bits(&a), bits(&b), "{what}: no prepared path, the same computation");
            }
        }
    }
}

#[test]
#[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
fn bf16_sampling_stays_near_the_plain_path() {
    if !madiff_model::ops::bf16_available() {
        // Run with --ignored on a CPU without AMX.
        println!("skipped: no AMX bf16 on this CPU, bf16 sampling did not run");
        return;
    }
    let sched = NoiseSchedule::sqrt(1000);
    let opts = SampleOptions::official();
    let (model, _, masks, enc) = encoded(&ModelConfig::small());
    let bf16 = SamplingPipeline {
        precision: Precision::Bf16,
        ..SamplingPipeline::from_options(&model, &sched, &opts)
    };
    let got = bf16.run_many(&enc, &masks, &mut SeededNoise::new(9), 3).unwrap();
    let want = plain(&model, &sched, &opts).run_many(&enc, &masks, &mut SeededNoise::new(9), 3).unwrap();
    let d = max_diff(&got, &want);
    assert!(d > 0.0 && d < 2e-2, "bf16 waypoints differ by {d}");
}

#[test]
fn bf16_sampling_is_refused_where_it_cannot_run() {
    let sched = NoiseSchedule::sqrt(1000);
    let opts = SampleOptions::official();
    let (model, _, masks, enc) = encoded(&ModelConfig::small());
    let bf16 = SamplingPipeline {
        precision: Precision::Bf16,
        ..SamplingPipeline::from_options(&model, &sched, &opts)
    };
    if !madiff_model::ops::bf16_available() {
        let got = bf16.run_many(&enc, &masks, &mut SeededNoise::new(9), 3);
        assert!(got.unwrap_err().to_string().contains("AMX"));
    }
    // Without reuse, or for a denoiser without a bf16 path, bf16 is an error.
    let no_reuse = SamplingPipeline { reuse: false, ..bf16 };
    assert!(no_reuse.run(&enc, &masks, &mut SeededNoise::new(9)).unwrap_err().to_string().contains("bf16"));
    let (mlp, _, masks, enc) = encoded(&ModelConfig { denoiser: DenoiserKind::Mlp, ..tiny() });
    let pipe = SamplingPipeline {
        precision: Precision::Bf16,
        ..SamplingPipeline::from_options(&mlp, &sched, &opts)
    };
    assert!(pipe.run(&enc, &masks, &mut SeededNoise::new(9)).unwrap_err().to_string().contains("bf16"));
}

/// The training objective written out on the concrete network.
fn reference_loss(model: &Madiff, b: &Batch, masks: &Masks, draw: &TimestepDraw, seed: u64) -> Vec<Tensor> {
    let sched = NoiseSchedule::sqrt(1000);
    let mut noise = SeededNoise::new(seed);
    let dev = Device::Cpu;
    let enc = model.encode(b, masks).unwrap();
    let f = &enc.latent;
    let x_tilde = (f + noise.draw(f.dims(), &dev).unwrap().affine(sched.jitter_std(), 0.0).unwrap()).unwrap();
    let noised = (1.0 - &masks.obs).unwrap();
    let x_t = sched.q_sample(&x_tilde, &draw.t, &noise.draw(f.dims(), &dev).unwrap(), &noised).unwrap();
    let t: Vec<f32> = draw.t.iter().map(|&v| v as f32).collect();
    let x0_hat = model.denoiser.forward(&x_t, &t, &enc.motion).unwrap();
    let at_zero: Vec<f32> = draw.t.iter().map(|&v| if v == 0 { 1.0 } else { 0.0 }).collect();
    let at_zero =
        Tensor::from_vec(at_zero, (t.len(), 1), &dev).unwrap().broadcast_as(masks.obs.shape()).unwrap();
    let target =
        at_zero.unsqueeze(2).unwrap().broadcast_as(f.shape()).unwrap().where_cond_f32(f, &x_tilde).unwrap();
    let mse = losses::latent_mse(&target, &x0_hat, &masks.valid).unwrap();
    let prior = losses::prior_term(&x_tilde, *sched.alphas_cumprod.last().unwrap()).unwrap();
    let gt = b.traj.broadcast_mul(&masks.valid.unsqueeze(2).unwrap()).unwrap();
    let pred = model.decode(&x0_hat).unwrap();
    let vanilla = model.decode(f).unwrap();
    let decoded = losses::trajectory_sq_error(&pred, &gt, &masks.valid).unwrap();
    let reg = losses::trajectory_sq_error(&vanilla, &gt, &masks.valid).unwrap();
    let angle = losses::angle_loss(&pred, &gt, &masks.future).unwrap();
    let length = losses::length_loss(&pred, &gt, &masks.future).unwrap();
    let w = LossWeights::paper();
    let total = (mse.affine(w.latent, 0.0).unwrap()
        + prior.affine(w.prior, 0.0).unwrap()
        + decoded.affine(w.decoded, 0.0).unwrap()
        + reg.affine(w.reg, 0.0).unwrap()
        + angle.affine(w.angle, 0.0).unwrap()
        + length.affine(w.length, 0.0).unwrap())
    .unwrap();
    let iw = Tensor::from_vec(draw.weights.clone(), draw.weights.len(), &dev).unwrap();
    let loss = (&total * iw).unwrap().mean_all().unwrap();
    vec![loss.reshape(1).unwrap(), mse, prior, decoded, reg, angle, length, total]
}

#[test]
fn the_training_objective_reproduces_the_reference_bit_for_bit() {
    let sched = NoiseSchedule::sqrt(1000);
    for cfg in configs() {
        let store = ParamStore::new(&Device::Cpu, 3, true);
        let model = Madiff::new(&cfg, &store).unwrap();
        let b = batch(&cfg, &[12, 7], 12, 105);
        let masks = Masks::new(&b.n_valid, 12, &Device::Cpu).unwrap();
        let drawn = LossAwareSampler::new(1000, 5).sample(2);
        // One drawn timestep and t = 0 (where the target is the un-jittered latent).
        let draw = TimestepDraw { t: vec![drawn.t[0], 0], weights: drawn.weights };
        let l = training_losses(
            &model,
            &b,
            &masks,
            &sched,
            &draw,
            &LossWeights::paper(),
            &mut SeededNoise::new(9),
        )
        .unwrap();
        let got = [
            &l.loss.reshape(1).unwrap(),
            &l.mse,
            &l.prior,
            &l.decoded,
            &l.reg,
            &l.angle,
            &l.length,
            &l.total,
        ];
        let want = reference_loss(&model, &b, &masks, &draw, 9);
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(bits(g), bits(w), "{:?}", cfg.denoiser);
        }
        // Same gradients too.
        let (ga, gb) = (
            madiff_model::autograd::backward(&l.loss).unwrap(),
            madiff_model::autograd::backward(&want[0].sum_all().unwrap()).unwrap(),
        );
        for (name, var) in store.vars() {
            let (a, b) = (ga.get(var.as_tensor()).unwrap(), gb.get(var.as_tensor()).unwrap());
            assert_eq!(bits(a), bits(b), "{:?} {name}", cfg.denoiser);
        }
        // A draw for another batch size, or beyond the schedule, is an error.
        let bad = TimestepDraw { t: vec![1000, 0], weights: vec![1.0, 1.0] };
        let mut n = SeededNoise::new(9);
        let e = training_losses(&model, &b, &masks, &sched, &bad, &LossWeights::paper(), &mut n).unwrap_err();
        assert!(e.to_string().contains("timestep 1000"), "{e}");
        let short = TimestepDraw { t: vec![3], weights: vec![1.0] };
        assert!(training_losses(&model, &b, &masks, &sched, &short, &LossWeights::paper(), &mut n).is_err());
    }
}

/// A denoiser that is not MADiff, on latents of width 2: x̂0 = x_t / 2, identity decode and
/// re-encode.
struct Halve;

impl LatentDenoiser for Halve {
    fn denoise(&self, x_t: &Tensor, _t: &[usize], _cond: &Encoded) -> madiff_model::Result<Tensor> {
        Ok(x_t.affine(0.5, 0.0)?)
    }
    fn decode(&self, x: &Tensor) -> madiff_model::Result<Tensor> {
        Ok(x.clone())
    }
    fn reencode(&self, traj: &Tensor, _cond: &Encoded) -> madiff_model::Result<Tensor> {
        Ok(traj.clone())
    }
}

#[test]
fn the_pipeline_runs_any_latent_denoiser_and_anchors_the_past() {
    let sched = NoiseSchedule::sqrt(1000);
    let dev = Device::Cpu;
    let latent = SeededNoise::new(1).draw(&[2, 6, 2], &dev).unwrap();
    let z = latent.zeros_like().unwrap();
    let cond = Encoded { motion: z.clone(), visual: z.clone(), loc: z, latent: latent.clone() };
    let masks = Masks::new(&[6, 4], 6, &dev).unwrap(); // n_obs 3 and 2
    for kind in [SamplerKind::Ddpm, SamplerKind::Ddim] {
        let opts = SampleOptions { kind, ..SampleOptions::official() };
        let run = sample(&Halve, &cond, &masks, &sched, &opts, &mut SeededNoise::new(2)).unwrap();
        assert_eq!(run.steps, vec![999, 666, 333, 0]);
        let (got, want) = (values(&run.waypoints), values(&latent));
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let (clip, slot) = (i / 12, (i / 2) % 6);
            if slot < [3, 2][clip] {
                assert_eq!(g, w, "{kind:?}: past slot {slot} of clip {clip} moved");
            }
        }
        assert_ne!(got, want, "{kind:?}: the future was not sampled");
    }
    // Masks of another batch are an error naming them.
    let other = Masks::new(&[6], 6, &dev).unwrap();
    let e = sample(&Halve, &cond, &other, &sched, &SampleOptions::official(), &mut SeededNoise::new(2));
    assert!(e.unwrap_err().to_string().contains("masks"));
}
