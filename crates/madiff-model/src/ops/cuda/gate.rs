//! CUDA forward and backward of the SiLU gate (`kernels/gate.cu`).

use super::{elementwise, modules::GATE, storage, tensor, uint, view, with_cuda, zeros};
use candle_core::{CudaStorage, Layout, Result, Shape, Tensor};

/// out = y ⊙ SiLU(z) for y (…, D) and xz (…, 2D).
pub(crate) fn forward(
    d: usize,
    s1: &CudaStorage,
    l1: &Layout,
    s2: &CudaStorage,
    l2: &Layout,
) -> Result<(CudaStorage, Shape)> {
    let (y, xz) = (view(s1, l1, "gate y")?, view(s2, l2, "gate xz")?);
    let dev = &s1.device;
    let n = l1.shape().elem_count();
    let mut out = zeros(dev, n)?;
    let (nu, du) = (uint(n, "gate")?, uint(d, "gate")?);
    // SAFETY: madiff_gate_fwd(y, xz, out, n, d); y and out hold n values, xz 2n.
    launch!(dev, GATE, "madiff_gate_fwd", elementwise(n), [&y, &xz, &mut out, &nu, &du]);
    Ok((storage(out, dev), l1.shape().clone()))
}

/// Gradients of y and xz (its x half is zero) from the output gradient.
pub(crate) fn backward(d: usize, y: &Tensor, xz: &Tensor, grad: &Tensor) -> Result<(Tensor, Tensor)> {
    with_cuda(y, "gate y", |yv, dev| {
        with_cuda(xz, "gate xz", |xv, _| {
            with_cuda(grad, "gate grad", |g, _| {
                let n = y.elem_count();
                let (mut gy, mut gxz) = (zeros(dev, n)?, zeros(dev, 2 * n)?);
                let (nu, du) = (uint(n, "gate")?, uint(d, "gate")?);
                // SAFETY: madiff_gate_bwd(y, xz, g, gy, gxz, n, d); y, g, gy hold n values,
                // xz and gxz 2n.
                launch!(
                    dev,
                    GATE,
                    "madiff_gate_bwd",
                    elementwise(n),
                    [yv, xv, g, &mut gy, &mut gxz, &nu, &du]
                );
                Ok((tensor(gy, dev, y.shape()), tensor(gxz, dev, xz.shape())))
            })
        })
    })
}
