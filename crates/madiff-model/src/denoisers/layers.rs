//! Small building blocks of the baseline denoisers: LayerNorm with the crate's differentiable
//! kernels, a GELU feed-forward, and the causal running mean used as temporal mixing.

use crate::error::Result;
use crate::linear::Linear;
use crate::ops::{self, reference};
use crate::params::{Init, Kernels, Scope};
use candle_core::Tensor;

/// LayerNorm over the last dimension (PyTorch: biased variance, affine), `weight` and `bias`.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
    kernels: Kernels,
}

impl LayerNorm {
    /// Creates `s.weight` = 1 and `s.bias` = 0 of width `dim`.
    pub fn new(s: &Scope, dim: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            weight: s.param("weight", &[dim], Init::Const(1.0))?,
            bias: s.param("bias", &[dim], Init::Const(0.0))?,
            eps,
            kernels: s.kernels(),
        })
    }

    /// The weight and the bias.
    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        vec![&self.weight, &self.bias]
    }

    /// Normalises (…, dim).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self.kernels {
            Kernels::Fused | Kernels::PerOp => ops::layer_norm(x, &self.weight, &self.bias, self.eps),
            Kernels::Reference => reference::layer_norm(x, &self.weight, &self.bias, self.eps),
        }
    }
}

/// Linear d_in → width → GELU (erf) → Linear width → d_out, named `s.0` and `s.2` as an
/// `nn.Sequential(Linear, GELU, Linear)`.
#[derive(Debug, Clone)]
pub struct FeedForward {
    fc1: Linear,
    fc2: Linear,
}

impl FeedForward {
    /// Creates `s.0.{weight,bias}` and `s.2.{weight,bias}`.
    pub fn new(s: &Scope, d_in: usize, width: usize, d_out: usize) -> Result<Self> {
        Ok(Self {
            fc1: Linear::new(&s.pp("0"), d_in, width, true)?,
            fc2: Linear::new(&s.pp("2"), width, d_out, true)?,
        })
    }

    /// (…, d_in) → (…, d_out).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)
    }
}

/// The causal running mean over frames: y_l = (1/(l+1))·Σ_{j≤l} x_j for x (B, L, D).
///
/// One (L × L) lower-triangular averaging matrix times x, so it is differentiable by candle's
/// matmul backward and a frame never sees a later one (padding, at the end, never leaks back).
pub fn causal_mean(x: &Tensor) -> candle_core::Result<Tensor> {
    let l = x.dim(1)?;
    let mut a = vec![0f32; l * l];
    for i in 0..l {
        a[i * l..i * l + i + 1].fill(1.0 / (i + 1) as f32);
    }
    Tensor::from_vec(a, (l, l), x.device())?.broadcast_matmul(&x.contiguous()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn causal_mean_averages_the_prefix() {
        let x = Tensor::from_vec(vec![1f32, 10., 3., 20., 5., 30.], (1, 3, 2), &Device::Cpu).unwrap();
        let y: Vec<f32> = causal_mean(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let want = [1., 10., 2., 15., 3., 20.];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{y:?}");
        }
    }
}
