//! Whole-network behaviour: every parameter trains, the variants run, causality, checkpoints,
//! sampling determinism and CDC.

use candle_core::{Device, Tensor};
use madiff_model::checkpoint;
use madiff_model::diffusion::{
    sample, training_losses, CdcGrid, LossAwareSampler, NoiseSchedule, NoiseSource, SampleOptions,
    SamplerKind, SeededNoise,
};
use madiff_model::losses::LossWeights;
use madiff_model::{Batch, Madiff, Masks, ModelConfig, MotionFusion, ParamStore, ScanDirection};

fn batch(cfg: &ModelConfig, n_valid: &[usize], len: usize, seed: u64) -> Batch {
    let dev = Device::Cpu;
    let mut rng = SeededNoise::new(seed);
    let b = n_valid.len();
    let traj = (rng.draw(&[b, len, 2], &dev).unwrap() * 0.2).unwrap();
    let glip = rng.draw(&[b, len, cfg.glip_channels, cfg.glip_h, cfg.glip_w], &dev).unwrap();
    let eye = Tensor::eye(3, candle_core::DType::F32, &dev).unwrap().reshape((1, 1, 3, 3)).unwrap();
    let motion = (rng.draw(&[b, len, 3, 3], &dev).unwrap() * 0.05).unwrap().broadcast_add(&eye).unwrap();
    Batch { traj, glip, motion, n_valid: n_valid.to_vec() }
}

/// A small inference model and an encoded random batch.
fn encoded(seed: u64, n_valid: &[usize], len: usize) -> (Madiff, Masks, madiff_model::Encoded) {
    let cfg = ModelConfig::small();
    let store = ParamStore::new(&Device::Cpu, seed, false);
    let model = Madiff::new(&cfg, &store).unwrap();
    let b = batch(&cfg, n_valid, len, seed + 100);
    let masks = Masks::new(&b.n_valid, len, &Device::Cpu).unwrap();
    let enc = model.encode(&b, &masks).unwrap();
    (model, masks, enc)
}

fn variants() -> Vec<(&'static str, ModelConfig)> {
    let s = ModelConfig::small();
    vec![
        ("mdss", s.clone()),
        ("paper-mixer", ModelConfig { expand: 1, d_conv: 2, ..s.clone() }),
        ("v1-no-motion", ModelConfig { motion_fusion: MotionFusion::None, ..s.clone() }),
        ("v3-sum", ModelConfig { motion_fusion: MotionFusion::Sum, ..s.clone() }),
        ("v4-bidirectional", ModelConfig { scan: ScanDirection::Bidirectional, ..s }),
    ]
}

#[test]
fn every_parameter_gets_a_gradient_in_every_variant() {
    for (name, cfg) in variants() {
        let store = ParamStore::new(&Device::Cpu, 3, true);
        let model = Madiff::new(&cfg, &store).unwrap();
        let b = batch(&cfg, &[12, 9], 12, 1);
        let masks = Masks::new(&b.n_valid, 12, &Device::Cpu).unwrap();
        let sched = NoiseSchedule::sqrt(1000);
        let mut sampler = LossAwareSampler::new(1000, 5);
        let draw = sampler.sample(2);
        let out = training_losses(
            &model,
            &b,
            &masks,
            &sched,
            &draw,
            &LossWeights::paper(),
            &mut SeededNoise::new(9),
        )
        .unwrap();
        let loss = out.loss.to_scalar::<f32>().unwrap();
        assert!(loss.is_finite() && loss > 0.0, "{name}: loss {loss}");
        let grads = out.loss.backward().unwrap();
        for (pname, var) in store.vars() {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name}: {pname} got no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            // A_log of the no-motion variant etc. all matter; position rows beyond L do not.
            if !pname.ends_with("position_embeddings.weight") {
                assert!(norm > 0.0 && norm.is_finite(), "{name}: {pname} gradient norm {norm}");
            }
        }
    }
}

#[test]
fn forward_denoiser_is_causal_bidirectional_is_not() {
    for (name, cfg) in variants() {
        let store = ParamStore::new(&Device::Cpu, 4, false);
        let model = Madiff::new(&cfg, &store).unwrap();
        let mut rng = SeededNoise::new(2);
        let dev = Device::Cpu;
        let x = rng.draw(&[1, 10, cfg.hidden], &dev).unwrap();
        let m = rng.draw(&[1, 10, cfg.hidden], &dev).unwrap();
        let y = model.denoiser.forward(&x, &[500.0], &m).unwrap();
        let bump = Tensor::zeros((1, 10, cfg.hidden), candle_core::DType::F32, &dev)
            .unwrap()
            .slice_assign(
                &[0..1, 7..8, 0..cfg.hidden],
                &Tensor::ones((1, 1, cfg.hidden), candle_core::DType::F32, &dev).unwrap(),
            )
            .unwrap();
        let y2 = model.denoiser.forward(&(&x + &bump).unwrap(), &[500.0], &m).unwrap();
        let early = (y.narrow(1, 0, 7).unwrap() - y2.narrow(1, 0, 7).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        if cfg.scan == ScanDirection::Bidirectional {
            assert!(early > 0.0, "{name}: the anti-causal branch must see the future");
        } else {
            assert_eq!(early, 0.0, "{name}: positions before 7 changed");
        }
    }
}

#[test]
fn sampling_is_deterministic_anchored_and_cdc_lands_on_pixels() {
    let (model, masks, enc) = encoded(5, &[12, 7], 12);
    let sched = NoiseSchedule::sqrt(1000);
    let run = |opts: SampleOptions, seed| {
        sample(&model, &enc, &masks, &sched, &opts, &mut SeededNoise::new(seed)).unwrap()
    };
    let a = run(SampleOptions::official(), 1);
    let a2 = run(SampleOptions::official(), 1);
    let other = run(SampleOptions::official(), 2);
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(v(&a.waypoints), v(&a2.waypoints));
    assert_ne!(v(&a.waypoints), v(&other.waypoints));
    assert_eq!(a.steps, vec![999, 666, 333, 0]);
    // Past slots hold the clean latent after every step.
    let obs = masks.obs.unsqueeze(2).unwrap().broadcast_as(enc.latent.shape()).unwrap();
    for s in &a.states {
        let d = ((s - &enc.latent).unwrap() * &obs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(d, 0.0);
    }
    for kind in [SamplerKind::Ddim { eta: 0.0 }, SamplerKind::Ddim { eta: 1.0 }] {
        let r = run(SampleOptions { gap: 250, kind, cdc: None }, 3);
        assert!(v(&r.waypoints).iter().all(|x| x.is_finite()));
    }
    let grid = CdcGrid::egopat3d();
    let rounded = grid.round(&a.waypoints).unwrap();
    for (i, x) in v(&rounded).iter().enumerate() {
        let px = (x + 0.5) * if i % 2 == 0 { 960.0 } else { 540.0 };
        assert!((px - px.round()).abs() < 1e-3, "{px} is not on the pixel grid");
    }
    let cdc = run(SampleOptions { cdc: Some(grid), ..SampleOptions::official() }, 1);
    assert_ne!(v(&cdc.waypoints), v(&a.waypoints));
}

#[test]
fn official_checkpoint_loads_and_reproduces_the_golden_output() {
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/madiff_small.pth.tar");
    let path = std::path::Path::new(fixture);
    let tensors = checkpoint::read_official(path).unwrap();
    let cfg = checkpoint::infer_config(&tensors, path).unwrap();
    assert_eq!(cfg, ModelConfig::small());
    let store = ParamStore::new(&Device::Cpu, 0, false);
    let model = Madiff::new(&cfg, &store).unwrap();
    checkpoint::check_against(&store.expected(), &tensors, path).unwrap();
    store.load(&tensors.into_iter().collect(), path).unwrap();
    // Same output as the safetensors golden weights.
    let shared = madiff_model::golden::shared_dir();
    let gold =
        candle_core::safetensors::load(shared.join("golden/madiff_small.safetensors"), &Device::Cpu).unwrap();
    let t: Vec<f32> = gold["denoise.t"].to_vec1().unwrap();
    let out = model.denoiser.forward(&gold["denoise.x_t"], &t, &gold["denoise.motion"]).unwrap();
    let d = (out - &gold["denoise.output"])
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d < 1e-4, "max |Δ| = {d}");
}

#[test]
fn own_checkpoint_roundtrip_keeps_outputs_and_rejects_mismatches() {
    let cfg = ModelConfig { scan: ScanDirection::Bidirectional, ..ModelConfig::small() };
    let store = ParamStore::new(&Device::Cpu, 8, false);
    let model = Madiff::new(&cfg, &store).unwrap();
    let dir = std::env::temp_dir().join(format!("madiff-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    checkpoint::save(&path, &store.tensors(), &cfg, &Default::default()).unwrap();
    let (cfg2, tensors, _) = checkpoint::load(&path).unwrap();
    assert_eq!(cfg2, cfg);
    let store2 = ParamStore::new(&Device::Cpu, 99, false);
    let model2 = Madiff::new(&cfg2, &store2).unwrap();
    store2.load(&tensors.iter().cloned().collect(), &path).unwrap();
    let b = batch(&cfg, &[10], 10, 3);
    let masks = Masks::new(&b.n_valid, 10, &Device::Cpu).unwrap();
    let e1 = model.encode(&b, &masks).unwrap();
    let e2 = model2.encode(&b, &masks).unwrap();
    let y1 = model.denoiser.forward(&e1.latent, &[10.0], &e1.motion).unwrap();
    let y2 = model2.denoiser.forward(&e2.latent, &[10.0], &e2.motion).unwrap();
    assert_eq!(
        y1.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        y2.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    );
    // A forward-only model cannot take this bidirectional checkpoint.
    let fwd = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(&ModelConfig::small(), &fwd).unwrap();
    let err = checkpoint::check_against(&fwd.expected(), &tensors, &path).unwrap_err().to_string();
    assert!(err.contains("model.safetensors") && err.contains("_b"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_name_the_field() {
    let cfg = ModelConfig::small();
    let store = ParamStore::new(&Device::Cpu, 0, false);
    let model = Madiff::new(&cfg, &store).unwrap();
    let mut b = batch(&cfg, &[8], 8, 4);
    let masks = Masks::new(&b.n_valid, 8, &Device::Cpu).unwrap();
    let mut v = b.traj.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v[3] = f32::NAN;
    b.traj = Tensor::from_vec(v, (1, 8, 2), &Device::Cpu).unwrap();
    let err = model.encode(&b, &masks).unwrap_err().to_string();
    assert!(err.contains("traj") && err.contains("non-finite"), "{err}");
    let b = batch(&ModelConfig { glip_channels: 3, ..cfg.clone() }, &[8], 8, 4);
    let err = model.encode(&b, &masks).unwrap_err().to_string();
    assert!(err.contains("glip"), "{err}");
    assert!(Masks::new(&[9], 8, &Device::Cpu).unwrap_err().to_string().contains("n_valid"));
}

#[test]
fn many_samples_per_clip_differ_and_keep_the_past() {
    let (model, masks, enc) = encoded(6, &[12, 8], 12);
    let sched = NoiseSchedule::sqrt(1000);
    let w = madiff_model::diffusion::sample_many(
        &model,
        &enc,
        &masks,
        &sched,
        &SampleOptions::official(),
        &mut SeededNoise::new(4),
        5,
    )
    .unwrap();
    assert_eq!(w.dims(), &[5, 2, 12, 2]);
    let first = w.get(0).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let second = w.get(1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    // Past waypoints decode the same anchored latent in every sample; the future differs.
    let past = 7 * 2; // n_obs of the first clip (floor(0.6·12) = 7)
    assert_eq!(&first[..past], &second[..past]);
    assert_ne!(&first[past..24], &second[past..24]);
}
