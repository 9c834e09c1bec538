//! ReLU over a whole tensor in parallel chunks, forward and backward, as one graph node each.
//!
//! candle's own `relu` runs on one thread and its backward takes four passes (compare, cast,
//! multiply, add); in a small CNN on large feature maps these elementwise passes outweigh the
//! convolutions' matrix products. Gradients equal candle's: 1 where the input is ≥ 0.

use super::kernel::{slice, with_data};
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Elements per parallel task.
const CHUNK: usize = 1 << 14;

/// max(x, 0), elementwise; off the CPU (or for other dtypes) candle's `relu`.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return x.relu();
    }
    x.contiguous()?.apply_op1(Relu)
}

struct Relu;

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "madiff-relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "relu x")?;
        let mut out = Vec::with_capacity(x.len());
        out.par_extend(x.par_chunks(CHUNK).flat_map_iter(|c| c.iter().map(|v| v.max(0.0))));
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let gx = with_data(x, "relu x", |xs| {
            with_data(grad, "relu grad", |g| {
                let mut gx = Vec::with_capacity(xs.len());
                gx.par_extend(xs.par_chunks(CHUNK).zip(g.par_chunks(CHUNK)).flat_map_iter(|(xc, gc)| {
                    xc.iter().zip(gc).map(|(v, d)| if *v >= 0.0 { *d } else { 0.0 })
                }));
                Ok(gx)
            })
        })?;
        Ok(Some(Tensor::from_vec(gx, x.shape(), x.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn equals_candles_relu_forward_and_backward() {
        let dev = Device::Cpu;
        let n = 17 * (3 * CHUNK / 17 + 3);
        let vals: Vec<f32> = (0..n).map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0).collect();
        let x = Var::from_tensor(&Tensor::from_vec(vals, (n / 17, 17), &dev).unwrap()).unwrap();
        let w =
            Tensor::from_vec((0..n).map(|i| (i % 5) as f32 - 2.0).collect::<Vec<_>>(), (n / 17, 17), &dev)
                .unwrap();
        let (fused, plain) = (relu(x.as_tensor()).unwrap(), x.as_tensor().relu().unwrap());
        assert_eq!(
            fused.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            plain.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        let gf = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let (gf, gp) = (gf.get(x.as_tensor()).unwrap(), gp.get(x.as_tensor()).unwrap());
        assert_eq!(
            gf.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            gp.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
    }
}
