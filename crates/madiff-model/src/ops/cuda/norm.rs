//! CUDA forward and backward of RMSNorm and LayerNorm (`kernels/norm.cu`).

use super::{int, modules::NORM, storage, tensor, view, with_cuda, zeros};
use candle_core::cuda_backend::cudarc::driver::LaunchConfig;
use candle_core::{CudaStorage, Layout, Result, Shape, Tensor};

/// Rows per column block of the weight-gradient kernels (`MADIFF_NORM_ROWS`).
const ROWS: u32 = 16;

/// One block per row (rows ≥ 1, see `rows_of`); threads a multiple of 32, at most 256, not many
/// more than D.
fn per_row(rows: usize, d: usize) -> LaunchConfig {
    let threads = d.div_ceil(32).clamp(1, 8) as u32 * 32;
    LaunchConfig { grid_dim: (rows as u32, 1, 1), block_dim: (threads, 1, 1), shared_mem_bytes: 0 }
}

/// Column reduction over rows: block (32, ROWS), one block per 32 columns.
fn per_column(d: usize) -> LaunchConfig {
    LaunchConfig { grid_dim: (d.div_ceil(32) as u32, 1, 1), block_dim: (32, ROWS, 1), shared_mem_bytes: 0 }
}

/// Rows of a (…, D) input: at least one (a row block reads its row unconditionally) and at most
/// the grid's 2^31 − 1 blocks.
fn rows_of(elems: usize, d: usize) -> Result<usize> {
    let rows = elems / d.max(1);
    if rows == 0 || d == 0 {
        candle_core::bail!("norm on CUDA: empty input ({elems} values, last dimension {d})");
    }
    int(rows, "norm rows")?;
    Ok(rows)
}

/// RMSNorm forward: y = x · rsqrt(mean(x²) + eps) · w.
pub(crate) fn rms_forward(
    d: usize,
    eps: f32,
    s1: &CudaStorage,
    l1: &Layout,
    s2: &CudaStorage,
    l2: &Layout,
) -> Result<(CudaStorage, Shape)> {
    let (x, w) = (view(s1, l1, "rms_norm x")?, view(s2, l2, "rms_norm weight")?);
    let dev = &s1.device;
    let n = l1.shape().elem_count();
    let rows = rows_of(n, d)?;
    let mut y = zeros(dev, n)?;
    let di = int(d, "rms_norm")?;
    // SAFETY: madiff_rms_fwd(x, w, y, D, eps); x and y hold rows·D values, w D.
    launch!(dev, NORM, "madiff_rms_fwd", per_row(rows, d), [&x, &w, &mut y, &di, &eps]);
    Ok((storage(y, dev), l1.shape().clone()))
}

/// RMSNorm backward: gradients of x and w.
pub(crate) fn rms_backward(
    d: usize,
    eps: f32,
    x: &Tensor,
    w: &Tensor,
    grad: &Tensor,
) -> Result<(Tensor, Tensor)> {
    with_cuda(x, "rms_norm x", |xv, dev| {
        with_cuda(w, "rms_norm weight", |wv, _| {
            with_cuda(grad, "rms_norm grad", |g, _| {
                let n = x.elem_count();
                let rows = rows_of(n, d)?;
                let (mut gx, mut rstd, mut gw) = (zeros(dev, n)?, zeros(dev, rows)?, zeros(dev, d)?);
                let (di, ri) = (int(d, "rms_norm")?, int(rows, "rms_norm")?);
                // SAFETY: madiff_rms_bwd_x(x, w, g, gx, rstd, D, eps) and
                // madiff_rms_bwd_w(x, g, rstd, gw, rows, D); x, g, gx hold rows·D values,
                // rstd rows, w and gw D.
                launch!(
                    dev,
                    NORM,
                    "madiff_rms_bwd_x",
                    per_row(rows, d),
                    [xv, wv, g, &mut gx, &mut rstd, &di, &eps]
                );
                launch!(dev, NORM, "madiff_rms_bwd_w", per_column(d), [xv, g, &rstd, &mut gw, &ri, &di]);
                Ok((tensor(gx, dev, x.shape()), tensor(gw, dev, d)))
            })
        })
    })
}

/// LayerNorm forward: y = (x − mean) · rsqrt(var + eps) · w + b.
#[allow(clippy::too_many_arguments)]
pub(crate) fn ln_forward(
    d: usize,
    eps: f32,
    s1: &CudaStorage,
    l1: &Layout,
    s2: &CudaStorage,
    l2: &Layout,
    s3: &CudaStorage,
    l3: &Layout,
) -> Result<(CudaStorage, Shape)> {
    let x = view(s1, l1, "layer_norm x")?;
    let (w, b) = (view(s2, l2, "layer_norm weight")?, view(s3, l3, "layer_norm bias")?);
    let dev = &s1.device;
    let n = l1.shape().elem_count();
    let rows = rows_of(n, d)?;
    let mut y = zeros(dev, n)?;
    let di = int(d, "layer_norm")?;
    // SAFETY: madiff_ln_fwd(x, w, b, y, D, eps); x and y hold rows·D values, w and b D.
    launch!(dev, NORM, "madiff_ln_fwd", per_row(rows, d), [&x, &w, &b, &mut y, &di, &eps]);
    Ok((storage(y, dev), l1.shape().clone()))
}

/// LayerNorm backward: gradients of x, w and b.
pub(crate) fn ln_backward(
    d: usize,
    eps: f32,
    x: &Tensor,
    w: &Tensor,
    grad: &Tensor,
) -> Result<(Tensor, Tensor, Tensor)> {
    with_cuda(x, "layer_norm x", |xv, dev| {
        with_cuda(w, "layer_norm weight", |wv, _| {
            with_cuda(grad, "layer_norm grad", |g, _| {
                let n = x.elem_count();
                let rows = rows_of(n, d)?;
                let (mut gx, mut mean, mut rstd) = (zeros(dev, n)?, zeros(dev, rows)?, zeros(dev, rows)?);
                let (mut gw, mut gb) = (zeros(dev, d)?, zeros(dev, d)?);
                let (di, ri) = (int(d, "layer_norm")?, int(rows, "layer_norm")?);
                // SAFETY: madiff_ln_bwd_x(x, w, g, gx, mean, rstd, D, eps) and
                // madiff_ln_bwd_wb(x, g, mean, rstd, gw, gb, rows, D); x, g, gx hold rows·D
                // values, mean and rstd rows, w, gw, gb D.
                launch!(
                    dev,
                    NORM,
                    "madiff_ln_bwd_x",
                    per_row(rows, d),
                    [xv, wv, g, &mut gx, &mut mean, &mut rstd, &di, &eps]
                );
                launch!(
                    dev,
                    NORM,
                    "madiff_ln_bwd_wb",
                    per_column(d),
                    [xv, g, &mean, &rstd, &mut gw, &mut gb, &ri, &di]
                );
                Ok((tensor(gx, dev, x.shape()), tensor(gw, dev, d), tensor(gb, dev, d)))
            })
        })
    })
}
