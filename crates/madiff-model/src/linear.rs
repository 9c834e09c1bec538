//! A bias-optional linear layer over the last dimension, named like `torch.nn.Linear`.

use crate::error::Result;
use crate::ops::Transposed;
use crate::params::{Init, Scope, WeightCache};
use candle_core::{DType, Tensor};

/// y = x·Wᵀ (+ b), with W of shape (out, in) as in PyTorch.
///
/// A layer made from parameters keeps, on the CPU while its weight is not trainable, the weight's
/// transpose ([`Transposed`]), which the products read in place of repacking the weight per call
/// (the same values, bit for bit), at the cost of a second copy of the weight.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
    /// The weight's transpose, kept while the weight's values are those it was made from;
    /// shared by clones, and absent for layers wrapping tensors ([`Linear::from_parts`]).
    transposed: Option<WeightCache<(), Transposed>>,
}

impl Linear {
    /// Creates `scope.weight` (and `scope.bias`) with PyTorch's default kaiming-uniform init.
    pub fn new(scope: &Scope, d_in: usize, d_out: usize, bias: bool) -> Result<Self> {
        let bound = 1.0 / (d_in as f32).sqrt();
        let weight = scope.param("weight", &[d_out, d_in], Init::Uniform(bound))?;
        let bias = if bias { Some(scope.param("bias", &[d_out], Init::Uniform(bound))?) } else { None };
        Ok(Self { weight, bias, transposed: Some(WeightCache::new(1)) })
    }

    /// Wraps parameters created otherwise, keeping the transpose as [`Linear::new`] does.
    pub fn from_params(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias, transposed: Some(WeightCache::new(1)) }
    }

    /// Wraps existing tensors (no transpose is kept).
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias, transposed: None }
    }

    /// The weight's transpose, where one is kept: a layer made from parameters, an f32 weight on
    /// the CPU that is not trainable.
    pub fn transposed(&self) -> candle_core::Result<Option<Transposed>> {
        let w = &self.weight;
        match &self.transposed {
            Some(cache) if w.device().is_cpu() && w.dtype() == DType::F32 && !w.is_variable() => {
                Ok(Some(cache.get_or(&[w], (), || Transposed::new(w))?))
            }
            _ => Ok(None),
        }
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
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return crate::ops::linear_with(x, &self.weight, self.bias.as_ref(), self.transposed()?.as_ref());
        }
        self.forward_plain(x)
    }

    /// The first `n` outputs of a bias-free layer: x (…, in) → (…, n), the rest of the product
    /// skipped.
    pub fn forward_first(&self, x: &Tensor, n: usize) -> candle_core::Result<Tensor> {
        if self.bias.is_some() {
            candle_core::bail!("linear: first outputs of a layer with a bias");
        }
        let head = self.weight.narrow(0, 0, n)?;
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            let t = self.transposed()?.map(|t| t.first_outputs(n)).transpose()?;
            return crate::ops::linear_with(x, &head, None, t.as_ref());
        }
        Self::from_parts(head, None).forward_plain(x)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamStore;
    use crate::testing::randn;
    use candle_core::Device;
    use std::sync::Arc;

    fn values(t: &Tensor) -> Vec<u32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn a_kept_transpose_gives_the_plain_values_and_follows_the_weights() {
        let store = ParamStore::new(&Device::Cpu, 3, false);
        let lin = Linear::new(&store.root().pp("l"), 24, 64, true).unwrap();
        let x = randn(&[2, 20, 24], 1);
        let t = lin.transposed().unwrap().expect("a parameter layer keeps its transpose");
        assert!(Arc::ptr_eq(&t.data(), &lin.clone().transposed().unwrap().unwrap().data()), "made again");
        let wrapped = Linear::from_parts(lin.weight().clone(), lin.bias.clone());
        assert!(wrapped.transposed().unwrap().is_none());
        assert_eq!(values(&lin.forward(&x).unwrap()), values(&wrapped.forward(&x).unwrap()));
        assert_eq!(values(&lin.forward(&x).unwrap()), values(&lin.forward_plain(&x).unwrap()));
        let head = Linear::from_parts(lin.weight().narrow(0, 0, 32).unwrap(), None);
        let no_bias = Linear::from_params(lin.weight().clone(), None);
        assert_eq!(values(&no_bias.forward_first(&x, 32).unwrap()), values(&head.forward(&x).unwrap()));
        assert!(lin.forward_first(&x, 32).is_err(), "first outputs of a layer with a bias");
        // Weights loaded in place: the next product reads them.
        let (_, var) = store.vars().into_iter().find(|(n, _)| n == "l.weight").unwrap();
        var.set(&(var.as_tensor() * -2.0).unwrap()).unwrap();
        assert_eq!(values(&lin.forward(&x).unwrap()), values(&wrapped.forward(&x).unwrap()));
        // Trainable weights keep nothing.
        let train = ParamStore::new(&Device::Cpu, 3, true);
        assert!(Linear::new(&train.root().pp("l"), 24, 64, false).unwrap().transposed().unwrap().is_none());
    }
}
