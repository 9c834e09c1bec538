//! Helpers of the crate's unit tests: seeded random tensors and their distance.

use candle_core::{Device, Tensor};

/// A standard-normal tensor of `shape` from `seed`, on the CPU.
pub(crate) fn randn(shape: &[usize], seed: u64) -> Tensor {
    let mut n = crate::diffusion::SeededNoise::new(seed);
    crate::diffusion::NoiseSource::draw(&mut n, shape, &Device::Cpu).unwrap()
}

/// The largest |a − b| of two tensors of one shape.
pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap()
}
