//! The output gate of the Mamba mixer: y ⊙ SiLU(z), with z the second half of in_proj's output.

use super::kernel::{as_uninit, gate_into, silu, silu_grad, slice, with_data, Unfilled};
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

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

/// y ⊙ SiLU(z) for every row, with z the second half of the rows of `xz` (rows of 2d values).
pub(crate) fn gate_rows(y: &[f32], xz: &[f32], d: usize) -> Vec<f32> {
    let mut out = vec![0f32; y.len()];
    out.par_chunks_mut(d)
        .zip(y.par_chunks(d))
        .zip(xz.par_chunks(2 * d))
        .with_min_len(16)
        .for_each(|((o, yr), xr)| gate_into(o, yr, &xr[d..]));
    out
}

/// The backward of [`gate_rows`] from the output gradient `g`: writes ∂y into `gy` and ∂z into
/// the second half of every row of `gxz`, leaving its first half as it is.
pub(crate) fn gate_rows_backward(
    yv: &[f32],
    xv: &[f32],
    g: &[f32],
    d: usize,
    gy: &mut [MaybeUninit<f32>],
    gxz: &mut [MaybeUninit<f32>],
) {
    gy.par_chunks_mut(d).zip(gxz.par_chunks_mut(2 * d)).enumerate().with_min_len(16).for_each(
        |(r, (gyr, gxr))| {
            let (yr, zr, gr) = (&yv[r * d..][..d], &xv[r * 2 * d + d..][..d], &g[r * d..][..d]);
            let outs = gyr.iter_mut().zip(&mut gxr[d..]);
            for ((gyo, gzo), ((&z, &yv), &gv)) in outs.zip(zr.iter().zip(yr).zip(gr)) {
                gyo.write(gv * silu(z));
                gzo.write(gv * yv * silu_grad(z));
            }
        },
    );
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
        Ok((CpuStorage::F32(gate_rows(y, xz, self.d)), l1.shape().clone()))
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
                    let mut gy = Unfilled::new(yv.len());
                    // The x half of ∂xz stays zero: the gate reads only z.
                    let mut gxz = vec![0f32; xv.len()];
                    // SAFETY: the buffers hold yv.len() and xv.len() values; this task alone
                    // touches them.
                    let (gyw, gxzw) = unsafe { (gy.ptr().uninit_row(0, yv.len()), as_uninit(&mut gxz)) };
                    gate_rows_backward(yv, xv, g, d, gyw, gxzw);
                    // SAFETY: every value of ∂y was written.
                    Ok((unsafe { gy.assume_written() }, gxz))
                })
            })
        })?;
        let dev = y.device();
        Ok((Some(Tensor::from_vec(gy, y.shape(), dev)?), Some(Tensor::from_vec(gxz, xz.shape(), dev)?)))
    }
}
