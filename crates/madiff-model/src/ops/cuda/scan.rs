//! CUDA forward and backward of the fused selective scan (`kernels/scan.cu`).

use super::{elementwise, int, modules::SCAN, storage, tensor, view, with_cuda, zeros};
use candle_core::cuda_backend::cudarc::driver::LaunchConfig;
use candle_core::{bail, CudaStorage, Layout, Result, Shape, Tensor};

/// Channels per block (`MADIFF_SCAN_THREADS`).
const THREADS: usize = 128;
/// The compiled state widths (`MADIFF_SCAN_INSTANCE`); a scan with N states runs the smallest
/// width ≥ N.
const WIDTHS: [usize; 5] = [4, 8, 16, 32, 64];

/// Sizes of one scan: batch, length, channels, states, direction.
#[derive(Clone, Copy)]
pub(crate) struct ScanDims {
    pub b: usize,
    pub l: usize,
    pub d: usize,
    pub n: usize,
    pub reverse: bool,
}

impl ScanDims {
    fn width(&self) -> Result<usize> {
        match WIDTHS.iter().find(|&&w| w >= self.n) {
            Some(&w) => Ok(w),
            None => bail!("selective_scan: the CUDA kernels support d_state ≤ 64, got {}", self.n),
        }
    }
    fn grid(&self) -> Result<LaunchConfig> {
        if self.b > 65_535 {
            bail!("selective_scan: the CUDA kernels support batches ≤ 65535, got {}", self.b);
        }
        Ok(LaunchConfig {
            grid_dim: (self.blocks() as u32, self.b as u32, 1),
            block_dim: (THREADS as u32, 1, 1),
            shared_mem_bytes: 0,
        })
    }
    fn blocks(&self) -> usize {
        self.d.div_ceil(THREADS)
    }
    fn ints(&self) -> Result<[i32; 4]> {
        Ok([int(self.l, "scan")?, int(self.d, "scan")?, int(self.n, "scan")?, self.reverse as i32])
    }
}

/// y (B, L, D) of the scan over xc (B, L, D), dtbc (B, L, D + 2N), params (D, N + 2).
#[allow(clippy::too_many_arguments)]
pub(crate) fn forward(
    dm: ScanDims,
    s1: &CudaStorage,
    l1: &Layout,
    s2: &CudaStorage,
    l2: &Layout,
    s3: &CudaStorage,
    l3: &Layout,
) -> Result<(CudaStorage, Shape)> {
    let (x, dbc, p) = (view(s1, l1, "scan x")?, view(s2, l2, "scan dtbc")?, view(s3, l3, "scan params")?);
    let dev = &s1.device;
    let mut y = zeros(dev, dm.b * dm.l * dm.d)?;
    let kernel = format!("madiff_scan_fwd_n{}", dm.width()?);
    let [l, d, n, rev] = dm.ints()?;
    // SAFETY: madiff_scan_fwd_nNS(x, dbc, params, y, L, D, N, rev) with N ≤ NS; x and y hold
    // B·L·D values, dbc B·L·(D + 2N), params D·(N + 2); the grid is (⌈D/128⌉, B).
    launch!(dev, SCAN, &kernel, dm.grid()?, [&x, &dbc, &p, &mut y, &l, &d, &n, &rev]);
    Ok((storage(y, dev), Shape::from((dm.b, dm.l, dm.d))))
}

/// Gradients of xc, dtbc and params from the output gradient.
pub(crate) fn backward(
    dm: ScanDims,
    xc: &Tensor,
    dtbc: &Tensor,
    params: &Tensor,
    grad: &Tensor,
) -> Result<(Tensor, Tensor, Tensor)> {
    let w = dm.d + 2 * dm.n;
    let kernel = format!("madiff_scan_bwd_n{}", dm.width()?);
    let cfg = dm.grid()?;
    with_cuda(xc, "scan x", |x, dev| {
        with_cuda(dtbc, "scan dtbc", |dbc, _| {
            with_cuda(params, "scan params", |p, _| {
                with_cuda(grad, "scan grad", |gy, _| {
                    let (bn, ln, dn, nn) = (dm.b, dm.l, dm.d, dm.n);
                    let nblk = dm.blocks();
                    let mut gx = zeros(dev, bn * ln * dn)?;
                    let mut gdbc = zeros(dev, bn * ln * w)?;
                    let mut gbc_part = zeros(dev, bn * nblk * ln * 2 * nn)?;
                    let mut gp_part = zeros(dev, bn * dn * (nn + 2))?;
                    let mut gp = zeros(dev, dn * (nn + 2))?;
                    let [l, d, n, rev] = dm.ints()?;
                    let (b, blk) = (int(bn, "scan")?, int(nblk, "scan")?);
                    // SAFETY: madiff_scan_bwd_nNS(x, dbc, params, gy, gx, gdbc, gbc_part,
                    // gp_part, L, D, N, rev) on the (⌈D/128⌉, B) grid; buffers sized as
                    // allocated above (gbc_part B·nblk·L·2N, gp_part B·D·(N + 2)).
                    launch!(
                        dev,
                        SCAN,
                        &kernel,
                        cfg,
                        [x, dbc, p, gy, &mut gx, &mut gdbc, &mut gbc_part, &mut gp_part, &l, &d, &n, &rev]
                    );
                    // SAFETY: madiff_scan_bwd_bc(gbc_part, gdbc, B, L, D, N, nblk) writes the
                    // B·L·2N B/C columns of gdbc.
                    launch!(
                        dev,
                        SCAN,
                        "madiff_scan_bwd_bc",
                        elementwise(bn * ln * 2 * nn),
                        [&gbc_part, &mut gdbc, &b, &l, &d, &n, &blk]
                    );
                    // SAFETY: madiff_scan_bwd_params(gp_part, gp, B, D, N) writes D·(N + 2) values.
                    launch!(
                        dev,
                        SCAN,
                        "madiff_scan_bwd_params",
                        elementwise(dn * (nn + 2)),
                        [&gp_part, &mut gp, &b, &d, &n]
                    );
                    Ok((
                        tensor(gx, dev, (bn, ln, dn)),
                        tensor(gdbc, dev, (bn, ln, w)),
                        tensor(gp, dev, (dn, nn + 2)),
                    ))
                })
            })
        })
    })
}
