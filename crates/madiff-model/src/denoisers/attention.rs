//! Multi-head scaled dot-product attention (Vaswani et al. 2017, Eq. 1: softmax(QKᵀ/√d_k)·V),
//! built from differentiable tensor ops only.

use crate::error::Result;
use crate::linear::Linear;
use crate::params::Scope;
use candle_core::{Tensor, D};

/// Softmax over the last dimension from exp/sum/div, so candle's autograd reaches it (candle's
/// `softmax_last_dim` kernel has no backward). The row maximum is subtracted for stability and
/// detached: softmax is shift-invariant, so its gradient through the maximum is zero anyway.
pub fn softmax_last_dim(x: &Tensor) -> candle_core::Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// Attention of queries from one sequence over keys/values of another (the same one for
/// self-attention): `q_proj`, `kv_proj` (keys then values) and `out_proj`, all with bias.
#[derive(Debug, Clone)]
pub struct Attention {
    q_proj: Linear,
    kv_proj: Linear,
    out_proj: Linear,
    heads: usize,
}

impl Attention {
    /// Creates the projections of width `dim` split into `heads` heads under `s`.
    pub fn new(s: &Scope, dim: usize, heads: usize) -> Result<Self> {
        Ok(Self {
            q_proj: Linear::new(&s.pp("q_proj"), dim, dim, true)?,
            kv_proj: Linear::new(&s.pp("kv_proj"), dim, 2 * dim, true)?,
            out_proj: Linear::new(&s.pp("out_proj"), dim, dim, true)?,
            heads,
        })
    }

    /// (B, L, D) → (B, heads, L, D/heads).
    fn split(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        x.reshape((b, l, self.heads, d / self.heads))?.transpose(1, 2)?.contiguous()
    }

    /// Queries from x (B, L, D) attend over every frame of `context` (B, S, D); (B, L, D) out.
    pub fn forward(&self, x: &Tensor, context: &Tensor) -> candle_core::Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        let q = self.split(&self.q_proj.forward(x)?)?;
        let kv = self.kv_proj.forward(context)?;
        let k = self.split(&kv.narrow(2, 0, d)?)?;
        let v = self.split(&kv.narrow(2, d, d)?)?;
        let scale = 1.0 / ((d / self.heads) as f64).sqrt();
        let scores = (q.matmul(&k.t()?.contiguous()?)? * scale)?;
        let mixed = softmax_last_dim(&scores)?.matmul(&v)?; // (B, heads, L, D/heads)
        self.out_proj.forward(&mixed.transpose(1, 2)?.contiguous()?.reshape((b, l, d))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamStore;
    use candle_core::Device;

    #[test]
    fn softmax_rows_sum_to_one_and_match_candle() {
        let x = Tensor::from_vec(vec![1f32, 2., 3., -50., 0., 50.], (2, 3), &Device::Cpu).unwrap();
        let ours = softmax_last_dim(&x).unwrap();
        let theirs = candle_nn::ops::softmax_last_dim(&x).unwrap();
        let d = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(d < 1e-6, "{d}");
    }

    #[test]
    fn softmax_has_a_gradient() {
        let v = candle_core::Var::from_vec(vec![0.5f32, -1., 2.], 3, &Device::Cpu).unwrap();
        let w = Tensor::new(&[1f32, 0., 0.], &Device::Cpu).unwrap();
        let y = (softmax_last_dim(v.as_tensor()).unwrap() * w).unwrap().sum_all().unwrap();
        let g = y.backward().unwrap().get(v.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        // d p0 / d x = p0 (δ − p): positive for x0, negative for the others, summing to zero.
        assert!(g[0] > 0.0 && g[1] < 0.0 && g[2] < 0.0 && g.iter().sum::<f32>().abs() < 1e-6, "{g:?}");
    }

    #[test]
    fn attention_keeps_the_query_shape_and_mixes_frames() {
        let store = ParamStore::new(&Device::Cpu, 1, false);
        let att = Attention::new(&store.root(), 8, 2).unwrap();
        let mut rng = crate::diffusion::SeededNoise::new(3);
        use crate::diffusion::NoiseSource;
        let x = rng.draw(&[2, 5, 8], &Device::Cpu).unwrap();
        let ctx = rng.draw(&[2, 7, 8], &Device::Cpu).unwrap();
        let y = att.forward(&x, &ctx).unwrap();
        assert_eq!(y.dims(), &[2, 5, 8]);
        // Changing the last context frame changes the first query's output.
        let ctx2 = ctx
            .slice_assign(
                &[0..2, 6..7, 0..8],
                &Tensor::ones((2, 1, 8), candle_core::DType::F32, &Device::Cpu).unwrap(),
            )
            .unwrap();
        let y2 = att.forward(&x, &ctx2).unwrap();
        let d = (y.narrow(1, 0, 1).unwrap() - y2.narrow(1, 0, 1).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d > 0.0);
    }
}
