//! Whole-network behaviour: every parameter trains, the variants run, causality, checkpoints,
//! sampling determinism and CDC.

mod common;

use candle_core::{Device, Tensor};
use common::{batch, checkpoint_roundtrip, early_change, max_abs, max_abs_diff, values};
use madiff_model::checkpoint;
use madiff_model::diffusion::{
    sample, training_losses, CdcGrid, LossAwareSampler, NoiseSchedule, SampleOptions, SamplerKind,
    SeededNoise,
};
use madiff_model::losses::LossWeights;
use madiff_model::{Madiff, Masks, ModelConfig, MotionFusion, ParamStore, ScanDirection};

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
        let grads = madiff_model::autograd::backward(&out.loss).unwrap();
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
        let early = early_change(&model, cfg.hidden);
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
    assert_eq!(values(&a.waypoints), values(&a2.waypoints));
    assert_ne!(values(&a.waypoints), values(&other.waypoints));
    assert_eq!(a.steps, vec![999, 666, 333, 0]);
    // Past slots hold the clean latent after every step.
    let obs = masks.obs.unsqueeze(2).unwrap().broadcast_as(enc.latent.shape()).unwrap();
    for s in &a.states {
        assert_eq!(max_abs(&((s - &enc.latent).unwrap() * &obs).unwrap()), 0.0);
    }
    for eta in [0.0, 1.0] {
        let r = run(SampleOptions { gap: 250, kind: SamplerKind::Ddim, eta, ..SampleOptions::official() }, 3);
        assert!(values(&r.waypoints).iter().all(|x| x.is_finite()));
    }
    let grid = CdcGrid::egopat3d();
    let rounded = grid.round(&a.waypoints).unwrap();
    for (i, x) in values(&rounded).iter().enumerate() {
        let px = (x + 0.5) * if i % 2 == 0 { 960.0 } else { 540.0 };
        assert!((px - px.round()).abs() < 1e-3, "{px} is not on the pixel grid");
    }
    let cdc = run(SampleOptions { cdc: Some(grid), ..SampleOptions::official() }, 1);
    assert_ne!(values(&cdc.waypoints), values(&a.waypoints));
}

#[test]
fn temperature_scales_the_sampler_noise() {
    let (model, masks, enc) = encoded(5, &[12, 7], 12);
    let sched = NoiseSchedule::sqrt(1000);
    let ddim = |temperature, seed| {
        let opts = SampleOptions { kind: SamplerKind::Ddim, temperature, ..SampleOptions::official() };
        values(&sample(&model, &enc, &masks, &sched, &opts, &mut SeededNoise::new(seed)).unwrap().waypoints)
    };
    // Temperature 0 removes every draw: deterministic DDIM no longer depends on the seed.
    assert_eq!(ddim(0.0, 1), ddim(0.0, 2));
    assert_ne!(ddim(1.0, 1), ddim(1.0, 2));
    // Lower temperatures pull the samples together.
    let spread = |temperature: f64| {
        let (a, b) = (ddim(temperature, 5), ddim(temperature, 6));
        a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>()
    };
    assert!(spread(0.25) < spread(1.0), "{} vs {}", spread(0.25), spread(1.0));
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
    let golden = concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/madiff_small.safetensors");
    let gold = candle_core::safetensors::load(golden, &Device::Cpu).unwrap();
    let t: Vec<f32> = gold["denoise.t"].to_vec1().unwrap();
    let out = model.denoiser.forward(&gold["denoise.x_t"], &t, &gold["denoise.motion"]).unwrap();
    let d = max_abs_diff(&out, &gold["denoise.output"]);
    assert!(d < 1e-4, "max |Δ| = {d}");
}

#[test]
fn own_checkpoint_roundtrip_keeps_outputs_and_rejects_mismatches() {
    let cfg = ModelConfig { scan: ScanDirection::Bidirectional, ..ModelConfig::small() };
    let dir = std::env::temp_dir().join(format!("madiff-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let tensors = checkpoint_roundtrip(&cfg, &path);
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
    let err = b.check_finite().unwrap_err().to_string();
    assert!(err.contains("traj") && err.contains("non-finite"), "{err}");
    let mut short = b.clone();
    short.traj = short.traj.narrow(2, 0, 1).unwrap();
    let err = model.encode(&short, &masks).unwrap_err().to_string();
    assert!(err.contains("traj") && err.contains("expected (B, L, 2)"), "{err}");
    short.n_valid = vec![9];
    short.traj = b.traj.clone();
    assert!(model.encode(&short, &masks).unwrap_err().to_string().contains("n_valid"));
    let b = batch(&ModelConfig { visual_channels: 3, ..cfg.clone() }, &[8], 8, 4);
    let err = model.encode(&b, &masks).unwrap_err().to_string();
    assert!(err.contains("visual"), "{err}");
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
    let (first, second) = (values(&w.get(0).unwrap()), values(&w.get(1).unwrap()));
    // Past waypoints decode the same anchored latent in every sample; the future differs.
    let past = 7 * 2; // n_obs of the first clip (floor(0.6·12) = 7)
    assert_eq!(&first[..past], &second[..past]);
    assert_ne!(&first[past..24], &second[past..24]);
}
