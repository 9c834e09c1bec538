//! The learned baselines and ablations: every MADiff variant (denoiser kind ×
//! egomotion fusion × visual input) and the Seq2Seq baseline builds, runs, trains every
//! parameter and is deterministic; the default configuration keeps the official names.

mod common;

use candle_core::{DType, Device, Tensor};
use common::{batch, checkpoint_roundtrip, early_change, max_abs_diff, tiny, values};
use madiff_model::checkpoint;
use madiff_model::diffusion::{
    sample, training_losses, LossAwareSampler, NoiseSchedule, NoiseSource, SampleOptions, SeededNoise,
};
use madiff_model::losses::LossWeights;
use madiff_model::optim::{AdamW, AdamWConfig};
use madiff_model::seq2seq::{Seq2Seq, Seq2SeqConfig};
use madiff_model::{DenoiserKind, Madiff, Masks, ModelConfig, MotionFusion, ParamStore, VisualSlots};

const LEN: usize = 10;

/// Every variant the ablation table needs (beyond those of `tests/model.rs`).
fn variants() -> Vec<(String, ModelConfig)> {
    let t = tiny();
    let mut out = vec![
        ("mamba-v2-early".to_string(), ModelConfig { motion_fusion: MotionFusion::Early, ..t.clone() }),
        ("mamba-trajectory-only".to_string(), ModelConfig { use_visual: false, ..t.clone() }),
        (
            "mlp-per-frame".to_string(),
            ModelConfig { denoiser: DenoiserKind::Mlp, mlp_temporal_mix: false, ..t.clone() },
        ),
        (
            "transformer-trajectory-only".to_string(),
            ModelConfig { denoiser: DenoiserKind::Transformer, use_visual: false, ..t.clone() },
        ),
        ("mamba-visual-guidance".to_string(), ModelConfig { visual_guidance: true, ..t.clone() }),
        (
            "mamba-visual-observed".to_string(),
            ModelConfig { visual_slots: VisualSlots::Observed, ..t.clone() },
        ),
    ];
    for kind in [DenoiserKind::Mlp, DenoiserKind::Transformer] {
        for fusion in [MotionFusion::Concat, MotionFusion::Sum, MotionFusion::Early, MotionFusion::None] {
            out.push((
                format!("{kind:?}-{fusion:?}"),
                ModelConfig { denoiser: kind, motion_fusion: fusion, ..t.clone() },
            ));
        }
    }
    out
}

/// The training loss of one batch for a model built from `seed`.
fn loss_of(cfg: &ModelConfig, store: &ParamStore, seed: u64) -> (Madiff, Tensor) {
    let model = Madiff::new(cfg, store).unwrap();
    let b = batch(cfg, &[LEN, 7], LEN, seed);
    let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
    let draw = LossAwareSampler::new(1000, seed).sample(2);
    let out = training_losses(
        &model,
        &b,
        &masks,
        &NoiseSchedule::sqrt(1000),
        &draw,
        &LossWeights::paper(),
        &mut SeededNoise::new(seed + 1),
    )
    .unwrap();
    (model, out.loss)
}

#[test]
fn every_variant_trains_every_parameter() {
    for (name, cfg) in variants() {
        let store = ParamStore::new(&Device::Cpu, 3, true);
        let (model, loss) = loss_of(&cfg, &store, 5);
        assert_eq!(model.denoiser.kind(), cfg.denoiser, "{name}");
        let l = loss.to_scalar::<f32>().unwrap();
        assert!(l.is_finite() && l > 0.0, "{name}: loss {l}");
        let grads = madiff_model::autograd::backward(&loss).unwrap();
        assert!(store.vars().len() > 10, "{name}");
        for (pname, var) in store.vars() {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name}: {pname} got no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0 && norm.is_finite(), "{name}: {pname} gradient norm {norm}");
        }
    }
}

#[test]
fn every_variant_denoises_and_samples_with_the_right_shapes() {
    let sched = NoiseSchedule::sqrt(1000);
    for (name, cfg) in variants() {
        let store = ParamStore::new(&Device::Cpu, 4, false);
        let model = Madiff::new(&cfg, &store).unwrap();
        let b = batch(&cfg, &[LEN, 6, 8], LEN, 2);
        let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
        let enc = model.encode(&b, &masks).unwrap();
        let y = model.denoiser.forward(&enc.latent, &[999.0, 10.0, 0.0], &enc.motion).unwrap();
        assert_eq!(y.dims(), &[3, LEN, cfg.hidden], "{name}");
        let run = sample(&model, &enc, &masks, &sched, &SampleOptions::official(), &mut SeededNoise::new(1))
            .unwrap();
        assert_eq!(run.waypoints.dims(), &[3, LEN, 2], "{name}");
        assert!(values(&run.waypoints).iter().all(|v| v.is_finite()), "{name}");
        // A wrong motion shape is an error naming the input, not a panic.
        let err = model.denoiser.forward(&enc.latent, &[1.0, 1.0, 1.0], &enc.latent.narrow(1, 0, 4).unwrap());
        assert!(err.unwrap_err().to_string().contains("denoiser input"), "{name}");
    }
}

#[test]
fn variants_are_deterministic_for_a_seed() {
    for (name, cfg) in variants() {
        let a = loss_of(&cfg, &ParamStore::new(&Device::Cpu, 11, true), 5).1.to_scalar::<f32>().unwrap();
        let b = loss_of(&cfg, &ParamStore::new(&Device::Cpu, 11, true), 5).1.to_scalar::<f32>().unwrap();
        let c = loss_of(&cfg, &ParamStore::new(&Device::Cpu, 12, true), 5).1.to_scalar::<f32>().unwrap();
        assert_eq!(a, b, "{name}");
        assert_ne!(a, c, "{name}: another seed gives another model");
    }
}

#[test]
fn default_config_keeps_the_official_names_and_shapes() {
    // The official fixture checkpoint of the small preset holds exactly the default model.
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/madiff_small.pth.tar");
    let path = std::path::Path::new(fixture);
    let tensors = checkpoint::read_official(path).unwrap();
    let store = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(&ModelConfig::small(), &store).unwrap();
    let mut official: Vec<(String, Vec<usize>)> =
        tensors.iter().map(|(n, t)| (n.clone(), t.dims().to_vec())).collect();
    official.sort();
    assert_eq!(store.expected(), official);
    // The official preset's parameter count (42.51 M).
    let full = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(&ModelConfig::official(), &full).unwrap();
    assert_eq!(full.num_params(), 42_507_220);
}

#[test]
fn baseline_denoisers_name_their_parameters_under_model_denoise() {
    for kind in [DenoiserKind::Mlp, DenoiserKind::Transformer] {
        let store = ParamStore::new(&Device::Cpu, 0, false);
        Madiff::new(&ModelConfig { denoiser: kind, ..tiny() }, &store).unwrap();
        let names: Vec<String> = store.vars().into_iter().map(|(n, _)| n).collect();
        assert!(names.iter().all(|n| !n.contains("mamba_encoder")), "{kind:?}");
        for must in [
            "model_denoise.time_embed.0.weight",
            "model_denoise.position_embeddings.weight",
            "model_denoise.blocks.1.ff.2.bias",
        ] {
            assert!(names.iter().any(|n| n == must), "{kind:?} lacks {must}");
        }
    }
    let store = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(&ModelConfig { denoiser: DenoiserKind::Transformer, ..tiny() }, &store).unwrap();
    assert!(store.get("model_denoise.blocks.0.cross_attn.kv_proj.weight").is_some());
    let store = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(
        &ModelConfig { denoiser: DenoiserKind::Transformer, motion_fusion: MotionFusion::Sum, ..tiny() },
        &store,
    )
    .unwrap();
    assert!(store.get("model_denoise.blocks.0.cross_attn.kv_proj.weight").is_none());
}

#[test]
fn causal_denoisers_stay_causal_and_the_transformer_sees_the_whole_clip() {
    for (name, cfg) in variants() {
        let model = Madiff::new(&cfg, &ParamStore::new(&Device::Cpu, 4, false)).unwrap();
        let change = early_change(&model, cfg.hidden);
        match cfg.denoiser {
            DenoiserKind::Transformer => assert!(change > 0.0, "{name}: attention must see later frames"),
            _ => assert_eq!(change, 0.0, "{name}: frames before 7 changed"),
        }
    }
}

#[test]
fn egomotion_matters_exactly_when_fused() {
    for kind in [DenoiserKind::Mamba, DenoiserKind::Mlp, DenoiserKind::Transformer] {
        let mut outs = Vec::new();
        for fusion in [MotionFusion::Concat, MotionFusion::Sum, MotionFusion::Early, MotionFusion::None] {
            let cfg = ModelConfig { denoiser: kind, motion_fusion: fusion, ..tiny() };
            let model = Madiff::new(&cfg, &ParamStore::new(&Device::Cpu, 6, false)).unwrap();
            let mut rng = SeededNoise::new(8);
            let x = rng.draw(&[2, LEN, cfg.hidden], &Device::Cpu).unwrap();
            let m = rng.draw(&[2, LEN, cfg.hidden], &Device::Cpu).unwrap();
            let y = model.denoiser.forward(&x, &[300.0, 3.0], &m).unwrap();
            let y0 = model.denoiser.forward(&x, &[300.0, 3.0], &m.zeros_like().unwrap()).unwrap();
            let d = max_abs_diff(&y, &y0);
            if fusion == MotionFusion::None {
                assert_eq!(d, 0.0, "{kind:?}: no egomotion, yet m changed the output");
                assert!(model.motion_encoder.is_none());
            } else {
                assert!(d > 1e-4, "{kind:?} {fusion:?}: m has no effect ({d})");
            }
            outs.push(values(&y));
        }
        // Early fusion is its own variant, not a copy of Sum or Concat.
        assert_ne!(outs[2], outs[1], "{kind:?}");
        assert_ne!(outs[2], outs[0], "{kind:?}");
    }
}

/// Row (b, i) of a (B, L, H) tensor's values, L = `l` and H = `h`.
fn row(v: &[f32], l: usize, b: usize, i: usize, h: usize) -> Vec<f32> {
    v[(b * l + i) * h..(b * l + i + 1) * h].to_vec()
}

#[test]
fn the_cue_options_route_the_visual_token_where_they_say() {
    let base = tiny();
    let b = batch(&base, &[LEN, 8], LEN, 3);
    let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
    let mut other = b.clone();
    other.visual = (&b.visual * 3.0).unwrap();
    let h = base.hidden;
    let encode = |cfg: &ModelConfig, batch: &madiff_model::Batch| {
        let model = Madiff::new(cfg, &ParamStore::new(&Device::Cpu, 5, false)).unwrap();
        model.encode(batch, &masks).unwrap()
    };
    // Official: the guidance is the egomotion alone, and every valid slot's latent sees g.
    let (e, e3) = (encode(&base, &b), encode(&base, &other));
    assert_eq!(values(&e.motion), values(&e3.motion));
    let (f, f3) = (values(&e.latent), values(&e3.latent));
    for (clip, n) in b.n_valid.iter().enumerate() {
        for i in 0..*n {
            assert_ne!(row(&f, LEN, clip, i, h), row(&f3, LEN, clip, i, h), "clip {clip} slot {i}");
        }
    }
    // Guidance: μ + g, with the same latent as official.
    let guided = ModelConfig { visual_guidance: true, ..base.clone() };
    let g = encode(&guided, &b);
    let want = (&e.motion + &e.visual).unwrap();
    assert!(max_abs_diff(&g.motion, &want) < 1e-6);
    assert_eq!(values(&g.latent), values(&e.latent));
    // Observed slots only: future and padding latents no longer depend on g.
    let observed = ModelConfig { visual_slots: VisualSlots::Observed, ..base.clone() };
    let (o, o3) = (encode(&observed, &b), encode(&observed, &other));
    let (fo, fo3) = (values(&o.latent), values(&o3.latent));
    for (clip, &no) in masks.n_obs.iter().enumerate() {
        for i in 0..LEN {
            let same = row(&fo, LEN, clip, i, h) == row(&fo3, LEN, clip, i, h);
            assert_eq!(same, i >= no, "clip {clip} slot {i} (n_obs {no})");
        }
    }
    assert_eq!(values(&o.motion), values(&e.motion));
}

#[test]
fn trajectory_only_models_ignore_visual_features() {
    for kind in [DenoiserKind::Mamba, DenoiserKind::Mlp, DenoiserKind::Transformer] {
        let cfg = ModelConfig { denoiser: kind, use_visual: false, ..tiny() };
        let store = ParamStore::new(&Device::Cpu, 1, false);
        let model = Madiff::new(&cfg, &store).unwrap();
        assert!(model.glip_encoder.is_none());
        assert!(store.vars().iter().all(|(n, _)| !n.starts_with("glip_encoder.")));
        let mut b = batch(&cfg, &[LEN, 8], LEN, 3);
        let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
        let e1 = model.encode(&b, &masks).unwrap();
        // Other values, even another shape: ignored.
        b.visual = Tensor::ones((2, LEN, 1), DType::F32, &Device::Cpu).unwrap();
        let e2 = model.encode(&b, &masks).unwrap();
        assert_eq!(values(&e1.latent), values(&e2.latent));
        assert_eq!(values(&e1.visual), vec![0.0; 2 * LEN * cfg.hidden]);
    }
    // With visual features the same change is rejected by name.
    let model = Madiff::new(&tiny(), &ParamStore::new(&Device::Cpu, 1, false)).unwrap();
    let mut b = batch(&tiny(), &[LEN], LEN, 3);
    let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
    b.visual = Tensor::ones((1, LEN, 1), DType::F32, &Device::Cpu).unwrap();
    assert!(model.encode(&b, &masks).unwrap_err().to_string().contains("visual"));
}

fn seq_cfg(use_visual: bool) -> Seq2SeqConfig {
    Seq2SeqConfig { use_visual, ..Seq2SeqConfig::for_model(&tiny(), 12) }
}

#[test]
fn seq2seq_trains_every_parameter_and_is_deterministic() {
    for use_visual in [true, false] {
        let cfg = seq_cfg(use_visual);
        let loss_for = |seed: u64| {
            let store = ParamStore::new(&Device::Cpu, seed, true);
            let model = Seq2Seq::from_config(&cfg, &store).unwrap();
            let b = batch(&tiny(), &[LEN, 7, 5], LEN, 9);
            let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
            (store, model.loss(&b, &masks).unwrap())
        };
        let (store, loss) = loss_for(1);
        assert_eq!(loss.dims(), &[] as &[usize]);
        let l = loss.to_scalar::<f32>().unwrap();
        assert!(l.is_finite() && l > 0.0);
        assert_eq!(l, loss_for(1).1.to_scalar::<f32>().unwrap());
        assert_ne!(l, loss_for(2).1.to_scalar::<f32>().unwrap());
        let has_visual = store.vars().iter().any(|(n, _)| n.starts_with("seq2seq.visual_embed."));
        assert_eq!(has_visual, use_visual);
        let grads = madiff_model::autograd::backward(&loss).unwrap();
        for (name, var) in store.vars() {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} got no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0 && norm.is_finite(), "{name}: gradient norm {norm}");
        }
    }
}

#[test]
fn seq2seq_learns_under_the_shared_optimizer() {
    let store = ParamStore::new(&Device::Cpu, 3, true);
    let model = Seq2Seq::from_config(&seq_cfg(true), &store).unwrap();
    let b = batch(&tiny(), &[LEN, 8], LEN, 4);
    let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap();
    let mut opt = AdamW::official(store.vars(), AdamWConfig { lr: 1e-2, ..Default::default() });
    let first = model.loss(&b, &masks).unwrap().to_scalar::<f32>().unwrap();
    for _ in 0..30 {
        let loss = model.loss(&b, &masks).unwrap();
        let missing = opt.step(&madiff_model::autograd::backward(&loss).unwrap()).unwrap();
        assert!(missing.is_empty(), "{missing:?}");
    }
    let last = model.loss(&b, &masks).unwrap().to_scalar::<f32>().unwrap();
    assert!(last < 0.5 * first, "loss {first} → {last}");
}

#[test]
fn seq2seq_predicts_only_from_the_past() {
    let model = Seq2Seq::new(&tiny(), 12, &ParamStore::new(&Device::Cpu, 5, false)).unwrap();
    let mut b = batch(&tiny(), &[LEN], LEN, 6);
    let masks = Masks::new(&b.n_valid, LEN, &Device::Cpu).unwrap(); // n_obs = 6
    let p1 = model.predict(&b, &masks).unwrap();
    assert_eq!(p1.dims(), &[1, LEN, 2]);
    // Changing the true future (waypoints and features) leaves the prediction as it is.
    let dev = Device::Cpu;
    let future = Tensor::ones((1, 4, 2), DType::F32, &dev).unwrap();
    b.traj = b.traj.slice_assign(&[0..1, 6..LEN, 0..2], &future).unwrap();
    let g = tiny();
    let gf = Tensor::ones((1, 4, g.visual_channels, g.visual_h, g.visual_w), DType::F32, &dev).unwrap();
    b.visual = b
        .visual
        .slice_assign(&[0..1, 6..LEN, 0..g.visual_channels, 0..g.visual_h, 0..g.visual_w], &gf)
        .unwrap();
    assert_eq!(values(&p1), values(&model.predict(&b, &masks).unwrap()));
}

#[test]
fn ablation_checkpoints_roundtrip_with_their_config() {
    let cfg = ModelConfig {
        denoiser: DenoiserKind::Transformer,
        motion_fusion: MotionFusion::Early,
        use_visual: false,
        ..tiny()
    };
    let dir = std::env::temp_dir().join(format!("madiff-ablation-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("transformer.safetensors");
    let tensors = checkpoint_roundtrip(&cfg, &path);
    // The default Mamba model cannot take these weights: the error names the file.
    let mamba = ParamStore::new(&Device::Cpu, 0, false);
    Madiff::new(&tiny(), &mamba).unwrap();
    let err = checkpoint::check_against(&mamba.expected(), &tensors, &path).unwrap_err().to_string();
    assert!(err.contains("transformer.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
