//! MobileNetV2's 3×3 depthwise convolution (padding 1, stride 1 or 2, a bias per channel),
//! forward and backward.
//!
//! On the CPU it is one graph node: a direct loop over the host's values (a channel plane per
//! task) forward, and one backward that returns the gradients of the input, the taps and the
//! bias. Elsewhere it is nine shifted multiply-adds of candle ops, which candle differentiates.

use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// The depthwise convolution of a (B, C, H, W) `x` with (C, 1, 3, 3) taps `w` and a (C) `bias`:
/// (B, C, ⌈H/s⌉, ⌈W/s⌉). Differentiable in all three on every device.
pub fn depthwise3(x: &Tensor, w: &Tensor, bias: &Tensor, stride: usize) -> Result<Tensor> {
    if stride != 1 && stride != 2 {
        bail!("depthwise3: stride {stride}, expected 1 or 2");
    }
    let (b, c, h, wd) = x.dims4()?;
    if w.dims() != [c, 1, 3, 3] || bias.dims() != [c] {
        bail!("depthwise3: taps {:?} and bias {:?} for {c} channels", w.dims(), bias.dims());
    }
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return depthwise3_ops(x, w, bias, stride);
    }
    let op = Depthwise3 { b, c, h, w: wd, stride };
    x.contiguous()?.apply_op3(&w.contiguous()?, &bias.contiguous()?, op)
}

/// [`depthwise3`] from candle ops: nine shifted views of the padded input, each scaled by its
/// per-channel tap (the reference the CPU node is checked against, and the path off the CPU).
pub fn depthwise3_ops(x: &Tensor, w: &Tensor, bias: &Tensor, stride: usize) -> Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (ho, wo) = (h.div_ceil(stride), wd.div_ceil(stride));
    // Pad by one, and to a multiple of the stride so that stride-2 taps can be picked by reshaping.
    let padded = x.pad_with_zeros(2, 1, 1 + ho * stride - h)?.pad_with_zeros(3, 1, 1 + wo * stride - wd)?;
    let taps = w.reshape((c, 9))?;
    let mut acc = bias.reshape((1, c, 1, 1))?.broadcast_as((b, c, ho, wo))?.contiguous()?;
    for ky in 0..3 {
        for kx in 0..3 {
            let view = padded.narrow(2, ky, ho * stride)?.narrow(3, kx, wo * stride)?;
            let view = if stride == 1 {
                view
            } else {
                view.reshape((b, c, ho, stride, wo, stride))?
                    .narrow(3, 0, 1)?
                    .narrow(5, 0, 1)?
                    .reshape((b, c, ho, wo))?
            };
            let tap = taps.narrow(1, ky * 3 + kx, 1)?.reshape((1, c, 1, 1))?;
            acc = (acc + view.broadcast_mul(&tap)?)?;
        }
    }
    Ok(acc)
}

/// The CPU node: sizes of its (B, C, H, W) input and the stride.
struct Depthwise3 {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    stride: usize,
}

impl Depthwise3 {
    fn out_size(&self) -> (usize, usize) {
        (self.h.div_ceil(self.stride), self.w.div_ceil(self.stride))
    }

    /// Calls `f(output index, input index, tap)` for every in-image (output pixel, tap) pair of
    /// one plane, indices relative to the plane.
    #[inline(always)]
    fn pairs(&self, mut f: impl FnMut(usize, usize, usize)) {
        let (ho, wo) = self.out_size();
        let (h, w, s) = (self.h, self.w, self.stride);
        for oy in 0..ho {
            for ky in 0..3 {
                let iy = (oy * s + ky) as isize - 1;
                if iy < 0 || iy as usize >= h {
                    continue;
                }
                for kx in 0..3 {
                    for ox in 0..wo {
                        let ix = (ox * s + kx) as isize - 1;
                        if ix >= 0 && (ix as usize) < w {
                            f(oy * wo + ox, iy as usize * w + ix as usize, ky * 3 + kx);
                        }
                    }
                }
            }
        }
    }
}

/// The f32 values of a contiguous CPU tensor's storage.
fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => bail!("depthwise3 {what}: not contiguous"),
        _ => bail!("depthwise3 {what}: expected f32"),
    }
}

impl CustomOp3 for Depthwise3 {
    fn name(&self) -> &'static str {
        "madiff-depthwise3"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (xs, ws, bs) = (slice(sx, lx, "input")?, slice(sw, lw, "taps")?, slice(sb, lb, "bias")?);
        let (ho, wo) = self.out_size();
        let (c, plane) = (self.c, self.h * self.w);
        let mut out = vec![0f32; self.b * c * ho * wo];
        out.par_chunks_mut(ho * wo).enumerate().for_each(|(p, o)| {
            let ch = p % c;
            let src = &xs[p * plane..(p + 1) * plane];
            let k = &ws[ch * 9..ch * 9 + 9];
            o.iter_mut().for_each(|v| *v = bs[ch]);
            self.pairs(|oi, ii, t| o[oi] += k[t] * src[ii]);
        });
        Ok((CpuStorage::F32(out), Shape::from((self.b, c, ho, wo))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (ho, wo) = self.out_size();
        let (c, plane) = (self.c, self.h * self.w);
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let ws = w.flatten_all()?.to_vec1::<f32>()?;
        let g = grad.flatten_all()?.to_vec1::<f32>()?;
        let mut gx = vec![0f32; self.b * c * plane];
        // Per plane: its input gradient in place, and its share of the channel's tap and bias
        // gradients (summed over the batch below).
        let partial: Vec<[f32; 10]> = gx
            .par_chunks_mut(plane)
            .enumerate()
            .map(|(p, gxp)| {
                let ch = p % c;
                let src = &xs[p * plane..(p + 1) * plane];
                let gp = &g[p * ho * wo..(p + 1) * ho * wo];
                let k = &ws[ch * 9..ch * 9 + 9];
                let mut acc = [0f32; 10];
                self.pairs(|oi, ii, t| {
                    gxp[ii] += k[t] * gp[oi];
                    acc[t] += gp[oi] * src[ii];
                });
                acc[9] = gp.iter().sum();
                acc
            })
            .collect();
        let (mut gw, mut gb) = (vec![0f32; c * 9], vec![0f32; c]);
        for (p, acc) in partial.iter().enumerate() {
            let ch = p % c;
            gw[ch * 9..ch * 9 + 9].iter_mut().zip(&acc[..9]).for_each(|(a, v)| *a += v);
            gb[ch] += acc[9];
        }
        Ok((
            Some(Tensor::from_vec(gx, x.shape(), x.device())?),
            Some(Tensor::from_vec(gw, w.shape(), w.device())?),
            Some(Tensor::from_vec(gb, bias.shape(), bias.device())?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i + seed) * 7919 % 997) as f32 / 997.0 - 0.5) * 2.0).collect()
    }

    #[test]
    fn forward_matches_a_direct_loop() {
        let dev = Device::Cpu;
        let (b, c, h, w) = (1, 2, 5, 6);
        let x: Vec<f32> = (0..b * c * h * w).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let k: Vec<f32> = (0..c * 9).map(|i| ((i * 5) % 7) as f32 * 0.25 - 0.5).collect();
        let xt = Tensor::from_vec(x.clone(), (b, c, h, w), &dev).unwrap();
        let kt = Tensor::from_vec(k.clone(), (c, 1, 3, 3), &dev).unwrap();
        let bias = Tensor::from_vec(vec![0.5f32, -1.0], c, &dev).unwrap();
        for (stride, fast) in [(1, false), (2, false), (1, true), (2, true)] {
            let y = if fast {
                depthwise3(&xt, &kt, &bias, stride)
            } else {
                depthwise3_ops(&xt, &kt, &bias, stride)
            }
            .unwrap();
            let (ho, wo) = (h.div_ceil(stride), w.div_ceil(stride));
            assert_eq!(y.dims(), [b, c, ho, wo]);
            let y = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for ch in 0..c {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut s = [0.5f32, -1.0][ch];
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) = ((oy * stride + ky) as i64 - 1, (ox * stride + kx) as i64 - 1);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    s +=
                                        k[ch * 9 + ky * 3 + kx] * x[(ch * h + iy as usize) * w + ix as usize];
                                }
                            }
                        }
                        let got = y[(ch * ho + oy) * wo + ox];
                        assert!((got - s).abs() < 1e-4, "stride {stride} c{ch} ({oy},{ox}): {got} vs {s}");
                    }
                }
            }
        }
    }

    /// The CPU node's gradients (input, taps, bias) equal candle's through the op reference,
    /// and a finite difference of the loss, for both strides and odd sizes.
    #[test]
    fn backward_matches_the_candle_op_reference_and_finite_differences() {
        let dev = Device::Cpu;
        for (stride, (b, c, h, w)) in [(1, (2, 3, 5, 7)), (2, (2, 3, 7, 12)), (2, (1, 2, 6, 5))] {
            let x = Var::from_vec(values(b * c * h * w, 1), (b, c, h, w), &dev).unwrap();
            let k = Var::from_vec(values(c * 9, 2), (c, 1, 3, 3), &dev).unwrap();
            let bias = Var::from_vec(values(c, 3), c, &dev).unwrap();
            let (ho, wo) = (h.div_ceil(stride), w.div_ceil(stride));
            let r = Tensor::from_vec(values(b * c * ho * wo, 4), (b, c, ho, wo), &dev).unwrap();
            let loss = |fast: bool, x: &Tensor, k: &Tensor, bias: &Tensor| {
                let y =
                    if fast { depthwise3(x, k, bias, stride) } else { depthwise3_ops(x, k, bias, stride) };
                // A nonlinear loss, so that the gradient depends on the output.
                y.unwrap().mul(&r).unwrap().sqr().unwrap().sum_all().unwrap()
            };
            let gf = loss(true, &x, &k, &bias).backward().unwrap();
            let gr = loss(false, &x, &k, &bias).backward().unwrap();
            for (name, v) in [("input", &x), ("taps", &k), ("bias", &bias)] {
                let a = gf.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let e = gr.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert!(a.iter().any(|v| *v != 0.0), "{name}: zero gradient");
                for (i, (a, e)) in a.iter().zip(&e).enumerate() {
                    assert!(
                        (a - e).abs() <= 1e-4 * (1.0 + e.abs()),
                        "stride {stride} {name}[{i}]: {a} vs {e}"
                    );
                }
                // Central differences at a few elements.
                let base = v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                for i in [0, base.len() / 2, base.len() - 1] {
                    let eps = 1e-2f32;
                    let at = |d: f32| {
                        let mut p = base.clone();
                        p[i] += d;
                        let t = Tensor::from_vec(p, v.shape(), &dev).unwrap();
                        let l = match name {
                            "input" => loss(true, &t, &k, &bias),
                            "taps" => loss(true, &x, &t, &bias),
                            _ => loss(true, &x, &k, &t),
                        };
                        l.to_scalar::<f32>().unwrap() as f64
                    };
                    let fd = (at(eps) - at(-eps)) / (2.0 * eps as f64);
                    assert!(
                        (fd - a[i] as f64).abs() <= 2e-2 * (1.0 + fd.abs()),
                        "stride {stride} {name}[{i}]: {} vs finite difference {fd}",
                        a[i]
                    );
                }
            }
        }
    }

    #[test]
    fn bad_shapes_and_strides_are_errors() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((1, 2, 4, 4), candle_core::DType::F32, &dev).unwrap();
        let k = Tensor::zeros((2, 1, 3, 3), candle_core::DType::F32, &dev).unwrap();
        let bias = Tensor::zeros(2, candle_core::DType::F32, &dev).unwrap();
        assert!(depthwise3(&x, &k, &bias, 3).is_err());
        assert!(depthwise3(&x, &k.narrow(0, 0, 1).unwrap(), &bias, 1).is_err());
    }
}
