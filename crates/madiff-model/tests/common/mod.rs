//! Helpers shared by the whole-network test files (`model.rs`, `ablations.rs`, `pipeline.rs`):
//! a tiny configuration, a seeded random batch, tensor comparisons, the causality probe and the checkpoint round trip.
// Each test file uses a subset of these.
#![allow(dead_code)]

use candle_core::{DType, Device, Tensor};
use madiff_model::checkpoint;
use madiff_model::diffusion::{NoiseSource, SeededNoise};
use madiff_model::{Batch, Madiff, Masks, ModelConfig, ParamStore};
use std::path::Path;

/// A tiny configuration: 2 blocks of width 16, 4 attention heads.
pub fn tiny() -> ModelConfig {
    ModelConfig {
        hidden: 16,
        visual_channels: 4,
        visual_h: 2,
        visual_w: 3,
        loc_mid: 8,
        post_h1: 8,
        post_h2: 4,
        max_positions: 32,
        attn_heads: Some(4),
        ff_mult: 2,
        ..ModelConfig::small()
    }
}

/// A random batch for `cfg` drawn from `seed`: one clip per entry of `n_valid`, `len` slots,
/// small waypoints and homographies near the identity.
pub fn batch(cfg: &ModelConfig, n_valid: &[usize], len: usize, seed: u64) -> Batch {
    let dev = Device::Cpu;
    let mut rng = SeededNoise::new(seed);
    let b = n_valid.len();
    let traj = (rng.draw(&[b, len, 2], &dev).unwrap() * 0.2).unwrap();
    let visual = rng.draw(&[b, len, cfg.visual_channels, cfg.visual_h, cfg.visual_w], &dev).unwrap();
    let eye = Tensor::eye(3, DType::F32, &dev).unwrap().reshape((1, 1, 3, 3)).unwrap();
    let motion = (rng.draw(&[b, len, 3, 3], &dev).unwrap() * 0.05).unwrap().broadcast_add(&eye).unwrap();
    Batch { traj, visual, motion, n_valid: n_valid.to_vec() }
}

/// All values of `t`, flattened.
pub fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// max |t|.
pub fn max_abs(t: &Tensor) -> f32 {
    t.abs().unwrap().max_all().unwrap().to_scalar().unwrap()
}

/// max |a − b|.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    max_abs(&(a - b).unwrap())
}

/// How much the denoiser's outputs at frames < 7 change when frame 7 of its 10-frame input x_t
/// changes (0 for a causal denoiser).
pub fn early_change(model: &Madiff, hidden: usize) -> f32 {
    const FRAMES: usize = 10;
    let dev = Device::Cpu;
    let mut rng = SeededNoise::new(2);
    let x = rng.draw(&[1, FRAMES, hidden], &dev).unwrap();
    let m = rng.draw(&[1, FRAMES, hidden], &dev).unwrap();
    let bump = Tensor::zeros((1, FRAMES, hidden), DType::F32, &dev)
        .unwrap()
        .slice_assign(&[0..1, 7..8, 0..hidden], &Tensor::ones((1, 1, hidden), DType::F32, &dev).unwrap())
        .unwrap();
    let y = model.denoiser.forward(&x, &[500.0], &m).unwrap();
    let y2 = model.denoiser.forward(&(&x + &bump).unwrap(), &[500.0], &m).unwrap();
    max_abs_diff(&y.narrow(1, 0, 7).unwrap(), &y2.narrow(1, 0, 7).unwrap())
}

/// Saves a model of `cfg` (seed 8) to `path`, loads the file into a model built from another
/// seed and asserts that the configuration and the denoiser's output on one encoded 10-frame
/// batch come back the same; returns the tensors read from the file.
pub fn checkpoint_roundtrip(cfg: &ModelConfig, path: &Path) -> Vec<(String, Tensor)> {
    let store = ParamStore::new(&Device::Cpu, 8, false);
    let model = Madiff::new(cfg, &store).unwrap();
    checkpoint::save(path, &store.tensors(), cfg, &Default::default()).unwrap();
    let (cfg2, tensors, _) = checkpoint::load(path).unwrap();
    assert_eq!(&cfg2, cfg);
    let store2 = ParamStore::new(&Device::Cpu, 99, false);
    let model2 = Madiff::new(&cfg2, &store2).unwrap();
    store2.load(&tensors.iter().cloned().collect(), path).unwrap();
    let b = batch(cfg, &[10], 10, 3);
    let masks = Masks::new(&b.n_valid, 10, &Device::Cpu).unwrap();
    let (e1, e2) = (model.encode(&b, &masks).unwrap(), model2.encode(&b, &masks).unwrap());
    let y1 = model.denoiser.forward(&e1.latent, &[10.0], &e1.motion).unwrap();
    let y2 = model2.denoiser.forward(&e2.latent, &[10.0], &e2.motion).unwrap();
    assert_eq!(values(&y1), values(&y2));
    tensors
}
