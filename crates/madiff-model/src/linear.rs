//! A bias-optional linear layer over the last dimension, named like `torch.nn.Linear`.

use crate::error::Result;
use crate::params::{Init, Scope};
use candle_core::Tensor;

/// y = x·Wᵀ (+ b), with W of shape (out, in) as in PyTorch.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// Creates `scope.weight` (and `scope.bias`) with PyTorch's default kaiming-uniform init.
    pub fn new(scope: &Scope, d_in: usize, d_out: usize, bias: bool) -> Result<Self> {
        let bound = 1.0 / (d_in as f32).sqrt();
        let weight = scope.param("weight", &[d_out, d_in], Init::Uniform(bound))?;
        let bias = if bias { Some(scope.param("bias", &[d_out], Init::Uniform(bound))?) } else { None };
        Ok(Self { weight, bias })
    }

    /// Wraps existing tensors.
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias }
    }

    /// The (out, in) weight.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The weight and, where there is one, the bias.
    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        std::iter::once(&self.weight).chain(self.bias.as_ref()).collect()
    }

    /// Applies the layer to (…, in), giving (…, out), as one fused graph node on the CPU.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == candle_core::DType::F32 {
            return crate::ops::linear(x, &self.weight, self.bias.as_ref());
        }
        self.forward_plain(x)
    }

    /// The same layer from candle's elementary ops (reshape, matmul, broadcast-add): the oracle.
    pub fn forward_plain(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let dims = x.dims();
        let d_in = *dims.last().expect("linear input has at least one dimension");
        let rows = x.elem_count() / d_in.max(1);
        let y = x.reshape((rows, d_in))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out = dims.to_vec();
        *out.last_mut().expect("non-empty") = self.weight.dim(0)?;
        y.reshape(out)
    }
}
