//! RMSNorm and LayerNorm over the last dimension, with backward (candle's fast norms have none).

use super::kernel::{reduce_partials, slice, with_data};
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Rows per parallel task in the backward pass (each task keeps a partial weight gradient).
const ROWS: usize = 256;

/// RMSNorm (mambapy): y = x · rsqrt(mean(x²) + eps) · w over the last dimension.
pub fn rms_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    let d = x.dim(candle_core::D::Minus1)?;
    if w.dims() != [d] {
        bail!("rms_norm: weight {:?} does not fit input {:?}", w.dims(), x.dims());
    }
    x.contiguous()?.apply_op2(&w.contiguous()?, Rms { d, eps: eps as f32 })
}

/// LayerNorm (PyTorch): y = (x − mean) · rsqrt(var + eps) · w + b, biased variance.
pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f64) -> Result<Tensor> {
    let d = x.dim(candle_core::D::Minus1)?;
    if w.dims() != [d] || b.dims() != [d] {
        bail!("layer_norm: weight {:?} / bias {:?} do not fit input {:?}", w.dims(), b.dims(), x.dims());
    }
    x.contiguous()?.apply_op3(&w.contiguous()?, &b.contiguous()?, Ln { d, eps: eps as f32 })
}

struct Rms {
    d: usize,
    eps: f32,
}

#[inline(always)]
fn inv_rms(x: &[f32], eps: f32) -> f32 {
    let ms = x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32;
    1.0 / (ms + eps).sqrt()
}

/// RMSNorm of the rows of `x` (rows of `d` values) with weight `w`, in parallel over rows.
pub(crate) fn rms_rows(x: &[f32], w: &[f32], d: usize, eps: f32) -> Vec<f32> {
    let mut y = vec![0f32; x.len()];
    y.par_chunks_mut(d).zip(x.par_chunks(d)).with_min_len(16).for_each(|(yr, xr)| {
        let r = inv_rms(xr, eps);
        for i in 0..d {
            yr[i] = xr[i] * r * w[i];
        }
    });
    y
}

/// The backward of [`rms_rows`]: (∂x, ∂w) from the output gradient `g`. The weight gradient
/// is summed over tasks of [`ROWS`] rows in a fixed order.
pub(crate) fn rms_rows_backward(
    xv: &[f32],
    wv: &[f32],
    g: &[f32],
    d: usize,
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut gx = vec![0f32; xv.len()];
    let tasks = xv.len().div_ceil(ROWS * d);
    let mut gw_part = vec![0f32; tasks * d];
    gx.par_chunks_mut(ROWS * d).zip(gw_part.par_chunks_mut(d)).enumerate().for_each(|(t, (gxc, gwp))| {
        for (j, gxr) in gxc.chunks_mut(d).enumerate() {
            let row = t * ROWS + j;
            let (xr, gr) = (&xv[row * d..][..d], &g[row * d..][..d]);
            let r = inv_rms(xr, eps);
            // With x̂ = x·r and ĝ = g·w: dx = r·(ĝ − x̂·mean(ĝ·x̂)).
            let mut m = 0f32;
            for i in 0..d {
                gwp[i] += gr[i] * xr[i] * r;
                m += gr[i] * wv[i] * xr[i] * r;
            }
            m /= d as f32;
            for i in 0..d {
                gxr[i] = r * (gr[i] * wv[i] - xr[i] * r * m);
            }
        }
    });
    (gx, reduce_partials(&gw_part, d))
}

impl CustomOp2 for Rms {
    fn name(&self) -> &'static str {
        "madiff-rms-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w) = (slice(s1, l1, "rms_norm x")?, slice(s2, l2, "rms_norm weight")?);
        Ok((CpuStorage::F32(rms_rows(x, w, self.d, self.eps)), l1.shape().clone()))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        super::cuda::norm::rms_forward(self.d, self.eps, s1, l1, s2, l2)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = self.d;
        #[cfg(feature = "cuda")]
        if x.device().is_cuda() {
            let (gx, gw) = super::cuda::norm::rms_backward(d, self.eps, x, w, grad)?;
            return Ok((Some(gx), Some(gw)));
        }
        let (gx, gw) = with_data(x, "rms_norm x", |xv| {
            with_data(w, "rms_norm weight", |wv| {
                with_data(grad, "rms_norm grad", |g| Ok(rms_rows_backward(xv, wv, g, d, self.eps)))
            })
        })?;
        let dev = x.device();
        Ok((Some(Tensor::from_vec(gx, x.shape(), dev)?), Some(Tensor::from_vec(gw, d, dev)?)))
    }
}

struct Ln {
    d: usize,
    eps: f32,
}

/// Mean and inverse standard deviation of one row.
#[inline(always)]
fn moments(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f32;
    let mu = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mu) * (v - mu)).sum::<f32>() / n;
    (mu, 1.0 / (var + eps).sqrt())
}

impl CustomOp3 for Ln {
    fn name(&self) -> &'static str {
        "madiff-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = slice(s1, l1, "layer_norm x")?;
        let (w, b) = (slice(s2, l2, "layer_norm weight")?, slice(s3, l3, "layer_norm bias")?);
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(self.d).zip(x.par_chunks(self.d)).for_each(|(yr, xr)| {
            let (mu, r) = moments(xr, self.eps);
            for i in 0..self.d {
                yr[i] = (xr[i] - mu) * r * w[i] + b[i];
            }
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
        s3: &candle_core::CudaStorage,
        l3: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        super::cuda::norm::ln_forward(self.d, self.eps, s1, l1, s2, l2, s3, l3)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = self.d;
        #[cfg(feature = "cuda")]
        if x.device().is_cuda() {
            let (gx, gw, gb) = super::cuda::norm::ln_backward(d, self.eps, x, w, grad)?;
            return Ok((Some(gx), Some(gw), Some(gb)));
        }
        let (gx, gwb) = with_data(x, "layer_norm x", |xv| {
            with_data(w, "layer_norm weight", |wv| {
                with_data(grad, "layer_norm grad", |g| {
                    let mut gx = vec![0f32; xv.len()];
                    let tasks = xv.len().div_ceil(ROWS * d);
                    let mut part = vec![0f32; tasks * 2 * d];
                    gx.par_chunks_mut(ROWS * d).zip(part.par_chunks_mut(2 * d)).enumerate().for_each(
                        |(t, (gxc, p))| {
                            let (gwp, gbp) = p.split_at_mut(d);
                            for (j, gxr) in gxc.chunks_mut(d).enumerate() {
                                let row = t * ROWS + j;
                                let (xr, gr) = (&xv[row * d..][..d], &g[row * d..][..d]);
                                let (mu, r) = moments(xr, self.eps);
                                // dx = r·(ĝ − mean(ĝ) − x̂·mean(ĝ·x̂)), ĝ = g·w.
                                let (mut m1, mut m2) = (0f32, 0f32);
                                for i in 0..d {
                                    let xh = (xr[i] - mu) * r;
                                    gwp[i] += gr[i] * xh;
                                    gbp[i] += gr[i];
                                    let gh = gr[i] * wv[i];
                                    m1 += gh;
                                    m2 += gh * xh;
                                }
                                m1 /= d as f32;
                                m2 /= d as f32;
                                for i in 0..d {
                                    let xh = (xr[i] - mu) * r;
                                    gxr[i] = r * (gr[i] * wv[i] - m1 - xh * m2);
                                }
                            }
                        },
                    );
                    Ok((gx, reduce_partials(&part, 2 * d)))
                })
            })
        })?;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(gx, x.shape(), dev)?),
            Some(Tensor::from_vec(gwb[..d].to_vec(), d, dev)?),
            Some(Tensor::from_vec(gwb[d..].to_vec(), d, dev)?),
        ))
    }
}
