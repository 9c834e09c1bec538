//! 3×3 neighbourhoods of a channels-last image batch with zero padding (the im2col of a 3×3,
//! stride-1 convolution), in one pass forward and one pass backward.
//!
//! Built from candle ops (pad, nine narrows, a concatenation) the same map copies the input a
//! dozen times each way and dominated a small CNN's step; here a 3×3 convolution is this op
//! followed by a fused linear layer.

use super::kernel::{slice, with_data};
use candle_core::{bail, CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// (B, H, W, C) → (B, H, W, 9C): row (b, i, j) holds the C channels of pixel (i + dy, j + dx)
/// for dy, dx in −1, 0, 1 (row-major: dy outer), zeros outside the image.
pub fn im2col3(x: &Tensor) -> Result<Tensor> {
    if x.rank() != 4 {
        bail!("im2col3: expected (B, H, W, C), got {:?}", x.dims());
    }
    if !x.device().is_cpu() {
        return super::reference::im2col3(x);
    }
    let (b, h, w, c) = x.dims4()?;
    x.contiguous()?.apply_op1(Im2col { b, h, w, c })
}

struct Im2col {
    b: usize,
    h: usize,
    w: usize,
    c: usize,
}

impl Im2col {
    /// Calls `f(out_offset, in_offset)` for every in-image (pixel, neighbour) pair of image row
    /// `i` of image `n`, offsets in floats relative to the image row's output and the image.
    #[inline(always)]
    fn neighbours(&self, i: usize, mut f: impl FnMut(usize, usize)) {
        let (h, w, c) = (self.h, self.w, self.c);
        for j in 0..w {
            for (k, (dy, dx)) in (-1i64..=1).flat_map(|dy| (-1i64..=1).map(move |dx| (dy, dx))).enumerate() {
                let (y, x) = (i as i64 + dy, j as i64 + dx);
                if y < 0 || x < 0 || y >= h as i64 || x >= w as i64 {
                    continue;
                }
                f((j * 9 + k) * c, (y as usize * w + x as usize) * c);
            }
        }
    }
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "madiff-im2col3"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "im2col3 x")?;
        let (h, w, c) = (self.h, self.w, self.c);
        let mut out = vec![0f32; self.b * h * w * 9 * c];
        out.par_chunks_mut(w * 9 * c).enumerate().for_each(|(row, o)| {
            let (n, i) = (row / h, row % h);
            let img = &x[n * h * w * c..][..h * w * c];
            self.neighbours(i, |oo, io| o[oo..oo + c].copy_from_slice(&img[io..io + c]));
        });
        Ok((CpuStorage::F32(out), Shape::from((self.b, h, w, 9 * c))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (h, w, c) = (self.h, self.w, self.c);
        let gx = with_data(grad, "im2col3 grad", |g| {
            let mut gx = vec![0f32; self.b * h * w * c];
            // One task per image: every output row of an image scatters into that image only.
            gx.par_chunks_mut(h * w * c).enumerate().for_each(|(n, gi)| {
                for i in 0..h {
                    let o = &g[(n * h + i) * w * 9 * c..][..w * 9 * c];
                    self.neighbours(i, |oo, io| {
                        for (a, v) in gi[io..io + c].iter_mut().zip(&o[oo..oo + c]) {
                            *a += v;
                        }
                    });
                }
            });
            Ok(gx)
        })?;
        Ok(Some(Tensor::from_vec(gx, x.shape(), x.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn matches_the_reference_forward_and_backward() {
        let dev = Device::Cpu;
        let vals: Vec<f32> = (0..2 * 5 * 7 * 3).map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0).collect();
        let x = Var::from_tensor(&Tensor::from_vec(vals, (2, 5, 7, 3), &dev).unwrap()).unwrap();
        let weights: Vec<f32> = (0..2 * 5 * 7 * 27).map(|i| ((i * 13 % 17) as f32 - 8.0) / 5.0).collect();
        let wt = Tensor::from_vec(weights, (2, 5, 7, 27), &dev).unwrap();
        let fused = im2col3(x.as_tensor()).unwrap();
        let plain = super::super::reference::im2col3(x.as_tensor()).unwrap();
        let diff = (&fused - &plain).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0);
        let gf = (fused * &wt).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &wt).unwrap().sum_all().unwrap().backward().unwrap();
        let (gf, gp) = (gf.get(x.as_tensor()).unwrap(), gp.get(x.as_tensor()).unwrap());
        let diff = (gf - gp).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-5, "gradient differs by {diff}");
    }
}
