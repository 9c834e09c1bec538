//! CUDA AdamW step (`kernels/adamw.cu`): parameter and both moments updated in one pass.

use super::{elementwise, modules::ADAMW, uint, view};
use crate::optim::Hyper;
use candle_core::cuda_backend::cudarc::driver::CudaSlice;
use candle_core::{bail, CudaStorage, Layout, Result};

/// Updates the parameter `p` in place from gradient `g`, with the device moments `m`, `v`.
pub(crate) fn step(
    p: &mut CudaStorage,
    pl: &Layout,
    g: &CudaStorage,
    gl: &Layout,
    m: &mut CudaSlice<f32>,
    v: &mut CudaSlice<f32>,
    h: Hyper,
) -> Result<()> {
    let n = pl.shape().elem_count();
    if gl.shape().elem_count() != n || m.len() != n || v.len() != n {
        bail!("adamw: parameter, gradient and moments differ in size");
    }
    let Some((p0, p1)) = pl.contiguous_offsets() else { bail!("adamw: contiguous tensors only") };
    let dev = p.device.clone();
    let gv = view(g, gl, "adamw grad")?;
    let pslice = match p.as_cuda_slice_mut::<f32>() {
        Ok(s) => s,
        Err(_) => bail!("adamw: f32 parameters only"),
    };
    let mut pv = pslice.slice_mut(p0..p1);
    let nu = uint(n, "adamw")?;
    // SAFETY: madiff_adamw(p, g, m, v, n, lr, decay, b1, b2, c1, c2, bc1, bc2, eps); the four
    // buffers hold n values each (checked above).
    launch!(
        &dev,
        ADAMW,
        "madiff_adamw",
        elementwise(n),
        [&mut pv, &gv, m, v, &nu, &h.lr, &h.decay, &h.b1, &h.b2, &h.c1, &h.c2, &h.bc1, &h.bc2, &h.eps]
    );
    Ok(())
}
