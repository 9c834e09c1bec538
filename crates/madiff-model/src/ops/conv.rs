//! Causal depthwise Conv1d (left padding d_conv − 1) fused with its bias and SiLU.

use super::kernel::{
    add_product, as_uninit, reduce_partials, silu_grad, silu_in_place, slice, with_data, SharedMut,
};
use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// `xc[b,l,d] = SiLU(bias[d] + Σ_k w[d,k]·x[b, l − (K−1) + k, d])`, with x the first D channels of
/// `xz` (B, L, 2D) — the in_proj output, whose second half (the gate z) is not read.
///
/// `weight` is the official (D, 1, K) Conv1d weight, `bias` is (D). With `reverse` the
/// convolution is anti-causal (x[l + (K−1) − k]), equal to flip → causal conv → flip.
pub fn causal_conv1d_silu(xz: &Tensor, weight: &Tensor, bias: &Tensor, reverse: bool) -> Result<Tensor> {
    let (b, l, w2) = xz.dims3()?;
    let (d, one, k) = weight.dims3()?;
    if one != 1 || w2 != 2 * d || bias.dims() != [d] {
        bail!(
            "causal_conv1d_silu: xz {:?}, weight {:?}, bias {:?} do not fit together",
            xz.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    let op = Conv { b, l, d, k, reverse };
    xz.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)
}

/// The causal (or anti-causal) depthwise convolution with SiLU of [`causal_conv1d_silu`], for
/// B sequences of L positions and D channels with K taps.
pub(crate) struct Conv {
    b: usize,
    l: usize,
    d: usize,
    k: usize,
    reverse: bool,
}

impl Conv {
    /// The causal convolution of `b` sequences of `l` positions, `d` channels and `k` taps.
    pub(crate) fn causal(b: usize, l: usize, d: usize, k: usize) -> Self {
        Self { b, l, d, k, reverse: false }
    }

    #[cfg(feature = "cuda")]
    fn cuda_dims(&self) -> super::cuda::conv::ConvDims {
        super::cuda::conv::ConvDims { b: self.b, l: self.l, d: self.d, k: self.k, reverse: self.reverse }
    }

    /// Source position of tap `j` for output position `l`, if inside the sequence.
    #[inline(always)]
    fn src(&self, l: usize, j: usize) -> Option<usize> {
        let off = self.k - 1 - j;
        if self.reverse {
            (l + off < self.l).then_some(l + off)
        } else {
            l.checked_sub(off)
        }
    }

    /// The (D, K) weight as (K, D) taps, so a tap runs across contiguous channels.
    fn taps(&self, w: &[f32]) -> Vec<f32> {
        let mut t = vec![0f32; self.k * self.d];
        for d in 0..self.d {
            for j in 0..self.k {
                t[j * self.d + d] = w[d * self.k + j];
            }
        }
        t
    }

    /// Pre-activation of row (b, l) into `out` (length D), from the [`Conv::taps`] of the weight.
    fn pre(&self, xz: &[f32], taps: &[f32], bias: &[f32], b: usize, l: usize, out: &mut [f32]) {
        let row = |j| self.src(l, j).map(|s| &xz[(b * self.l + s) * 2 * self.d..][..self.d]);
        self.pre_from(row, taps, bias, out);
    }

    /// Pre-activation into `out` from the input row each tap j reads (none: zero padding).
    #[inline(always)]
    fn pre_from<'a>(
        &self,
        row: impl Fn(usize) -> Option<&'a [f32]>,
        taps: &[f32],
        bias: &[f32],
        out: &mut [f32],
    ) {
        out.copy_from_slice(bias);
        for j in 0..self.k {
            if let Some(xr) = row(j) {
                add_product(out, &taps[j * self.d..][..self.d], xr);
            }
        }
    }

    /// SiLU(conv(x) + bias) for every row, from xz (B, L, 2D), the weight (D, 1, K) and bias.
    pub(crate) fn forward_rows(&self, xz: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
        let taps = self.taps(w);
        let mut y = vec![0f32; self.b * self.l * self.d];
        y.par_chunks_mut(self.d).enumerate().with_min_len(16).for_each(|(row, out)| {
            self.pre(xz, &taps, bias, row / self.l, row % self.l, out);
            silu_in_place(out);
        });
        y
    }

    /// The backward of [`Conv::forward_rows`] from the output gradient `g`: writes ∂x into the
    /// first half of every row of `gxz` (B, L, 2D), leaving its gate half as it is, and returns
    /// the weight and bias gradients, summed over batch items in order.
    pub(crate) fn backward_rows(
        &self,
        x: &[f32],
        w: &[f32],
        bs: &[f32],
        g: &[f32],
        gxz: &mut [MaybeUninit<f32>],
    ) -> (Vec<f32>, Vec<f32>) {
        let (bn, ln, dn, kn) = (self.b, self.l, self.d, self.k);
        assert_eq!(gxz.len(), bn * ln * 2 * dn, "conv backward: gxz of the wrong size");
        let mut gpart = vec![0f32; bn * dn * (kn + 1)];
        let gxp = SharedMut(gxz.as_mut_ptr().cast());
        let taps = self.taps(w);
        // Per batch item: the tap gradients laid out (K, D), then the bias gradient (D).
        gpart.par_chunks_mut(dn * (kn + 1)).enumerate().for_each(|(b, gp)| {
            let mut pre = vec![0f32; dn];
            // Each batch item owns its rows of gxz: scatter taps into them.
            let mut gx = vec![0f32; ln * dn];
            for l in 0..ln {
                self.pre(x, &taps, bs, b, l, &mut pre);
                let gr = &g[(b * ln + l) * dn..][..dn];
                for ((p, &gv), gb) in pre.iter_mut().zip(gr).zip(&mut gp[kn * dn..][..dn]) {
                    *p = gv * silu_grad(*p);
                    *gb += *p;
                }
                for j in 0..kn {
                    if let Some(s) = self.src(l, j) {
                        let xr = &x[(b * ln + s) * 2 * dn..][..dn];
                        let gxr = &mut gx[s * dn..(s + 1) * dn];
                        let (gpj, tj) = (&mut gp[j * dn..][..dn], &taps[j * dn..][..dn]);
                        let ins = pre.iter().zip(xr).zip(tj);
                        for ((gpv, gxv), ((&p, &xv), &t)) in gpj.iter_mut().zip(gxr.iter_mut()).zip(ins) {
                            *gpv += p * xv;
                            *gxv += p * t;
                        }
                    }
                }
            }
            for l in 0..ln {
                // SAFETY: rows of batch item b belong to this task; the first D values of each.
                unsafe {
                    std::ptr::copy_nonoverlapping(gx[l * dn..].as_ptr(), gxp.at((b * ln + l) * 2 * dn), dn)
                };
            }
        });
        let gp = reduce_partials(&gpart, dn * (kn + 1));
        let mut gw = vec![0f32; dn * kn];
        let mut gb = vec![0f32; dn];
        for d in 0..dn {
            for j in 0..kn {
                gw[d * kn + j] = gp[j * dn + d];
            }
            gb[d] = gp[kn * dn + d];
        }
        (gw, gb)
    }
}

/// [`causal_conv1d_silu`] (causal direction) of the rows of a shared sampling batch laid out as
/// `runs` say, from its in_proj output xz (rows, 2D): every prefix from its start, every
/// continuation after its clip's prefix. Equal, row for row and bit for bit, to the causal
/// convolution of the prefixes and [`causal_conv1d_silu_after`] of the continuations; inference
/// only, no gradient. Returns (rows, D).
pub fn causal_conv1d_silu_prefix_rows(
    xz: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    runs: super::PrefixRuns,
) -> Result<Tensor> {
    let (rows, w2) = xz.dims2()?;
    let (d, one, k) = weight.dims3()?;
    if one != 1 || w2 != 2 * d || bias.dims() != [d] || !runs.valid(rows) {
        bail!(
            "causal_conv1d_silu_prefix_rows: xz {:?}, weight {:?}, bias {:?} for {runs:?}",
            xz.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    let conv = Conv { b: 1, l: rows, d, k, reverse: false };
    let y = with_data(xz, "conv xz", |x| {
        with_data(weight, "conv weight", |w| {
            with_data(bias, "conv bias", |bs| {
                let taps = conv.taps(w);
                let mut y = vec![0f32; rows * d];
                y.par_chunks_mut(d).enumerate().with_min_len(16).for_each(|(r, out)| {
                    let row = |j: usize| runs.before(r, k - 1 - j).map(|s| &x[s * 2 * d..][..d]);
                    conv.pre_from(row, &taps, bs, out);
                    silu_in_place(out);
                });
                Ok(y)
            })
        })
    })?;
    Tensor::from_vec(y, (rows, d), xz.device())
}

/// [`causal_conv1d_silu`] (causal direction) of a sequence that continues `hist` (B₀, H, 2D): the
/// H positions before xz's first, item b continuing history item b mod B₀ (a sample-major tiling
/// of B₀ clips). Equal to the convolution of the history and xz joined, without its first H
/// outputs; inference only, no gradient. Returns (B, L, D).
pub fn causal_conv1d_silu_after(
    xz: &Tensor,
    hist: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
) -> Result<Tensor> {
    let (b, l, w2) = xz.dims3()?;
    let (b0, h, hw) = hist.dims3()?;
    let (d, one, k) = weight.dims3()?;
    if one != 1 || w2 != 2 * d || hw != w2 || bias.dims() != [d] || b0 == 0 || b % b0 != 0 {
        bail!(
            "causal_conv1d_silu_after: xz {:?}, history {:?}, weight {:?}, bias {:?} do not fit together",
            xz.dims(),
            hist.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    let conv = Conv { b, l, d, k, reverse: false };
    let y = with_data(xz, "conv xz", |x| {
        with_data(hist, "conv history", |hv| {
            with_data(weight, "conv weight", |w| {
                with_data(bias, "conv bias", |bs| {
                    let taps = conv.taps(w);
                    let mut y = vec![0f32; b * l * d];
                    y.par_chunks_mut(d).enumerate().for_each(|(r, out)| {
                        let (bi, li) = (r / l, r % l);
                        let row = |j: usize| {
                            let off = k - 1 - j;
                            if li >= off {
                                Some(&x[(bi * l + li - off) * 2 * d..][..d])
                            } else if off - li <= h {
                                Some(&hv[((bi % b0) * h + h - (off - li)) * 2 * d..][..d])
                            } else {
                                None
                            }
                        };
                        conv.pre_from(row, &taps, bs, out);
                        silu_in_place(out);
                    });
                    Ok(y)
                })
            })
        })
    })?;
    Tensor::from_vec(y, (b, l, d), xz.device())
}

impl CustomOp3 for Conv {
    fn name(&self) -> &'static str {
        "madiff-causal-conv1d-silu"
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
        let (xz, w, bias) =
            (slice(s1, l1, "conv xz")?, slice(s2, l2, "conv weight")?, slice(s3, l3, "conv bias")?);
        Ok((CpuStorage::F32(self.forward_rows(xz, w, bias)), Shape::from((self.b, self.l, self.d))))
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
        super::cuda::conv::forward(self.cuda_dims(), s1, l1, s2, l2, s3, l3)
    }

    fn bwd(
        &self,
        xz: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        #[cfg(feature = "cuda")]
        if xz.device().is_cuda() {
            let (gxz, gw, gb) = super::cuda::conv::backward(self.cuda_dims(), xz, weight, bias, grad)?;
            return Ok((Some(gxz), Some(gw), Some(gb)));
        }
        let (bn, ln, dn, kn) = (self.b, self.l, self.d, self.k);
        let mut gxz = vec![0f32; bn * ln * 2 * dn];
        let (gw, gb) = with_data(xz, "conv xz", |x| {
            with_data(weight, "conv weight", |w| {
                with_data(bias, "conv bias", |bs| {
                    with_data(grad, "conv grad", |g| Ok(self.backward_rows(x, w, bs, g, as_uninit(&mut gxz))))
                })
            })
        })?;
        let dev = xz.device();
        Ok((
            Some(Tensor::from_vec(gxz, (bn, ln, 2 * dn), dev)?),
            Some(Tensor::from_vec(gw, (dn, 1, kn), dev)?),
            Some(Tensor::from_vec(gb, dn, dev)?),
        ))
    }
}
