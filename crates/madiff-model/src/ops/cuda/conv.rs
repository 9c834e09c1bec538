//! CUDA forward and backward of the causal depthwise conv + SiLU (`kernels/conv.cu`).

use super::{elementwise, int, modules::CONV, storage, tensor, view, with_cuda, zeros};
use candle_core::cuda_backend::cudarc::driver::LaunchConfig;
use candle_core::{bail, CudaStorage, Layout, Result, Shape, Tensor};

/// Largest d_conv of the weight-gradient kernel (`MADIFF_CONV_MAX_K`).
const MAX_K: usize = 16;
/// Rows per column block of the weight-gradient kernel (`MADIFF_CONV_ROWS`).
const ROWS: u32 = 16;

/// Sizes of one convolution: batch, length, channels, taps, direction.
#[derive(Clone, Copy)]
pub(crate) struct ConvDims {
    pub b: usize,
    pub l: usize,
    pub d: usize,
    pub k: usize,
    pub reverse: bool,
}

impl ConvDims {
    fn ints(&self) -> Result<[i32; 5]> {
        Ok([
            int(self.b, "conv")?,
            int(self.l, "conv")?,
            int(self.d, "conv")?,
            int(self.k, "conv")?,
            self.reverse as i32,
        ])
    }
    fn elems(&self) -> usize {
        self.b * self.l * self.d
    }
}

/// y = SiLU(bias + causal depthwise conv of the x half of xz), (B, L, D).
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward(
    dm: ConvDims,
    s1: &CudaStorage,
    l1: &Layout,
    s2: &CudaStorage,
    l2: &Layout,
    s3: &CudaStorage,
    l3: &Layout,
) -> Result<(CudaStorage, Shape)> {
    let (xz, w, bias) = (view(s1, l1, "conv xz")?, view(s2, l2, "conv weight")?, view(s3, l3, "conv bias")?);
    let dev = &s1.device;
    let n = dm.elems();
    let mut y = zeros(dev, n)?;
    let [b, l, d, k, rev] = dm.ints()?;
    // SAFETY: madiff_conv_fwd(xz, w, bias, y, B, L, D, K, rev); xz holds B·L·2D values, w D·K,
    // bias D, y B·L·D.
    launch!(dev, CONV, "madiff_conv_fwd", elementwise(n), [&xz, &w, &bias, &mut y, &b, &l, &d, &k, &rev]);
    Ok((storage(y, dev), Shape::from((dm.b, dm.l, dm.d))))
}

/// Gradients of xz (x half; the z half is zero), the weight (D, 1, K) and the bias (D).
pub(crate) fn backward(
    dm: ConvDims,
    xz: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    grad: &Tensor,
) -> Result<(Tensor, Tensor, Tensor)> {
    if dm.k > MAX_K {
        bail!("causal_conv1d_silu: the CUDA backward supports d_conv ≤ {MAX_K}, got {}", dm.k);
    }
    with_cuda(xz, "conv xz", |x, dev| {
        with_cuda(weight, "conv weight", |w, _| {
            with_cuda(bias, "conv bias", |bs, _| {
                with_cuda(grad, "conv grad", |g, _| {
                    let n = dm.elems();
                    let mut gpre = zeros(dev, n)?;
                    let mut gxz = zeros(dev, 2 * n)?;
                    let (mut gw, mut gb) = (zeros(dev, dm.d * dm.k)?, zeros(dev, dm.d)?);
                    let [b, l, d, k, rev] = dm.ints()?;
                    // SAFETY (all three): sizes as in `forward`; gpre holds B·L·D values, gxz
                    // B·L·2D, gw D·K, gb D.
                    launch!(
                        dev,
                        CONV,
                        "madiff_conv_bwd_pre",
                        elementwise(n),
                        [x, w, bs, g, &mut gpre, &b, &l, &d, &k, &rev]
                    );
                    launch!(
                        dev,
                        CONV,
                        "madiff_conv_bwd_x",
                        elementwise(n),
                        [w, &gpre, &mut gxz, &b, &l, &d, &k, &rev]
                    );
                    let cfg = LaunchConfig {
                        grid_dim: (dm.d.div_ceil(32) as u32, 1, 1),
                        block_dim: (32, ROWS, 1),
                        shared_mem_bytes: 0,
                    };
                    launch!(
                        dev,
                        CONV,
                        "madiff_conv_bwd_wb",
                        cfg,
                        [x, &gpre, &mut gw, &mut gb, &b, &l, &d, &k, &rev]
                    );
                    Ok((
                        tensor(gxz, dev, (dm.b, dm.l, 2 * dm.d)),
                        tensor(gw, dev, (dm.d, 1, dm.k)),
                        tensor(gb, dev, dm.d),
                    ))
                })
            })
        })
    })
}
