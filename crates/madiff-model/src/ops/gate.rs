//! The output gate of the Mamba mixer: y ⊙ SiLU(z), with z the second half of in_proj's output.

use super::kernel::{silu, silu_grad, slice, with_data};
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// out = y ⊙ SiLU(z) where `y` is (B, L, D) and z is the last D channels of `xz` (B, L, 2D).
pub fn silu_gate(y: &Tensor, xz: &Tensor) -> Result<Tensor> {
    let (b, l, d) = y.dims3()?;
    if xz.dims() != [b, l, 2 * d] {
        bail!("silu_gate: y {:?} and xz {:?} do not fit together", y.dims(), xz.dims());
    }
    y.contiguous()?.apply_op2(&xz.contiguous()?, Gate { d })
}

struct Gate {
    d: usize,
}

impl CustomOp2 for Gate {
    fn name(&self) -> &'static str {
        "madiff-silu-gate"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (y, xz) = (slice(s1, l1, "gate y")?, slice(s2, l2, "gate xz")?);
        let d = self.d;
        let mut out = vec![0f32; y.len()];
        out.par_chunks_mut(d).zip(y.par_chunks(d)).zip(xz.par_chunks(2 * d)).for_each(|((o, yr), xr)| {
            for i in 0..d {
                o[i] = yr[i] * silu(xr[d + i]);
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        super::cuda::gate::forward(self.d, s1, l1, s2, l2)
    }

    fn bwd(
        &self,
        y: &Tensor,
        xz: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = self.d;
        #[cfg(feature = "cuda")]
        if y.device().is_cuda() {
            let (gy, gxz) = super::cuda::gate::backward(d, y, xz, grad)?;
            return Ok((Some(gy), Some(gxz)));
        }
        let (gy, gxz) = with_data(y, "gate y", |yv| {
            with_data(xz, "gate xz", |xv| {
                with_data(grad, "gate grad", |g| {
                    let mut gy = vec![0f32; yv.len()];
                    let mut gxz = vec![0f32; xv.len()];
                    gy.par_chunks_mut(d).zip(gxz.par_chunks_mut(2 * d)).enumerate().for_each(
                        |(r, (gyr, gxr))| {
                            let (yr, xr, gr) =
                                (&yv[r * d..][..d], &xv[r * 2 * d..][..2 * d], &g[r * d..][..d]);
                            for i in 0..d {
                                let z = xr[d + i];
                                gyr[i] = gr[i] * silu(z);
                                gxr[d + i] = gr[i] * yr[i] * silu_grad(z);
                            }
                        },
                    );
                    Ok((gy, gxz))
                })
            })
        })?;
        let dev = y.device();
        Ok((Some(Tensor::from_vec(gy, y.shape(), dev)?), Some(Tensor::from_vec(gxz, xz.shape(), dev)?)))
    }
}
