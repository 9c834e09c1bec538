//! RMSNorm followed by a bias-free linear layer, for inputs u = [h, μ] whose second half μ is
//! fixed while h changes (inference only, no gradient).
//!
//! RMSNorm scales a token by one scalar s = rsqrt(mean(u²) + eps), so
//! W·(w ⊙ u)·s = s·(W_h (w_h ⊙ h) + W_μ (w_μ ⊙ μ)) with W = [W_h | W_μ] and w = [w_h | w_μ].
//! The μ product and Σμ² are computed once ([`fixed_half_proj`]); every later call
//! ([`norm_proj_with_fixed`]) computes Σh², the token's scale and the h product only. The result
//! equals `linear(rms_norm(u))` up to the order of the floating-point sums.

use super::amx::PackedBf16;
use super::kernel::{scale_by, scaled_into, with_data, Unfilled};
use super::linear::{gemm_nt_with, Transposed};
use candle_core::{bail, Result, Tensor};
use rayon::prelude::*;

/// The fixed half's share of RMSNorm → linear, one row per token of μ.
#[derive(Debug, Clone)]
pub struct FixedHalf {
    /// W_μ (w_μ ⊙ μ): (tokens, out).
    proj: Tensor,
    /// Σ μ² per token: (tokens).
    sq: Tensor,
    /// Width of μ.
    width: usize,
}

impl FixedHalf {
    /// Tokens of μ this was computed for.
    pub fn tokens(&self) -> usize {
        self.sq.dim(0).unwrap_or(0)
    }
}

/// How the product of one half of RMSNorm → linear runs.
#[derive(Debug, Clone)]
pub enum Proj<'a> {
    /// In f32, reading the given view of the linear weight's transpose (the half's in columns)
    /// where there is one: the same values as without.
    F32(Option<Transposed>),
    /// In bf16 on AMX tiles, with the half's columns of the linear weight packed, (out, width).
    Bf16(&'a PackedBf16),
}

impl<'a> Proj<'a> {
    /// The bf16 packing, if any, checked against the half's (out, width).
    fn bf16(&self, out: usize, width: usize) -> Result<Option<&'a PackedBf16>> {
        match self {
            &Proj::Bf16(p) if (p.out(), p.depth()) != (out, width) => {
                bail!("norm_proj: a bf16 weight ({}, {}) for a half of ({out}, {width})", p.out(), p.depth())
            }
            &Proj::Bf16(p) => {
                super::amx::require_bf16()?;
                Ok(Some(p))
            }
            Proj::F32(_) => Ok(None),
        }
    }

    /// The transposed view, if any, checked against the half's (out, width).
    fn transposed(&self, out: usize, width: usize) -> Result<Option<&Transposed>> {
        match self {
            Proj::F32(Some(t)) if t.dims() != (out, width) => {
                bail!("norm_proj: a transposed weight {:?} for a half of ({out}, {width})", t.dims())
            }
            Proj::F32(t) => Ok(t.as_ref()),
            Proj::Bf16(_) => Ok(None),
        }
    }
}

/// Checks a norm weight (d) against a linear weight (out, d) and returns (out, d).
fn weight_dims(norm_w: &Tensor, weight: &Tensor) -> Result<(usize, usize)> {
    let (out, d) = weight.dims2()?;
    if norm_w.dims() != [d] {
        bail!(
            "norm_proj: norm weight {:?} does not fit the linear weight {:?}",
            norm_w.dims(),
            weight.dims()
        );
    }
    Ok((out, d))
}

/// Precomputes the fixed half μ (…, d_μ), the last d_μ channels of the input of RMSNorm with
/// weight `norm_w` (d) followed by the linear layer `weight` (out, d); the μ product W_μ (the
/// last d_μ columns of `weight`) runs as `proj` says.
pub fn fixed_half_proj(mu: &Tensor, norm_w: &Tensor, weight: &Tensor, proj: Proj<'_>) -> Result<FixedHalf> {
    let (out, d) = weight_dims(norm_w, weight)?;
    let dm = mu.dim(candle_core::D::Minus1)?;
    if dm == 0 || dm >= d {
        bail!("norm_proj: fixed half of width {dm} for an input of width {d}");
    }
    let (dh, rows) = (d - dm, mu.elem_count() / dm);
    let (bf16, wt) = (proj.bf16(out, dm)?, proj.transposed(out, dm)?);
    let (proj, sq) = with_data(mu, "norm_proj mu", |m| {
        with_data(norm_w, "norm_proj norm weight", |nw| {
            with_data(weight, "norm_proj weight", |w| {
                let mut scaled = vec![0f32; rows * dm];
                let mut sq = vec![0f32; rows];
                scaled.par_chunks_mut(dm).zip(m.par_chunks(dm)).zip(sq.par_iter_mut()).for_each(
                    |((s, mr), q)| {
                        *q = mr.iter().map(|v| v * v).sum();
                        for i in 0..dm {
                            s[i] = mr[i] * nw[dh + i];
                        }
                    },
                );
                if let Some(wp) = bf16 {
                    let proj = super::amx::linear_bf16_rows(&scaled, rows, wp, None);
                    return Ok((proj, sq));
                }
                let mut proj = Unfilled::new(rows * out);
                // SAFETY: `proj` has room for rows·out values; `scaled` holds rows rows of dm values
                // and the weight out rows of d values, of which columns dh.. are read.
                let proj = unsafe {
                    gemm_nt_with(
                        rows,
                        out,
                        dm,
                        proj.ptr().0,
                        false,
                        (scaled.as_ptr(), dm),
                        (w.as_ptr().add(dh), d),
                        wt,
                    );
                    proj.assume_written()
                };
                Ok((proj, sq))
            })
        })
    })?;
    let dev = mu.device();
    Ok(FixedHalf {
        proj: Tensor::from_vec(proj, (rows, out), dev)?,
        sq: Tensor::from_vec(sq, rows, dev)?,
        width: dm,
    })
}

/// linear(rms_norm([h, μ])) for rows `h` (R, d_h) whose fixed half is token `src[r]` of `fixed`:
/// `out[r] = s_r·(W_h (w_h ⊙ h_r) + fixed.proj[src[r]])` with `s_r = rsqrt((Σh_r² + Σμ²)/d + eps)`.
/// Returns (R, out). The h product W_h (the first d_h columns of `weight`) runs as `proj` says.
pub fn norm_proj_with_fixed(
    h: &Tensor,
    fixed: &FixedHalf,
    src: &[usize],
    norm_w: &Tensor,
    weight: &Tensor,
    eps: f64,
    proj: Proj<'_>,
) -> Result<Tensor> {
    let (out, d) = weight_dims(norm_w, weight)?;
    let (rows, dh) = h.dims2()?;
    let tokens = fixed.tokens();
    if dh + fixed.width != d
        || fixed.proj.dims() != [tokens, out]
        || src.len() != rows
        || src.iter().any(|&s| s >= tokens)
    {
        bail!(
            "norm_proj: rows {:?} with {} source indices into {tokens} fixed tokens do not fit the weight {:?}",
            h.dims(),
            src.len(),
            weight.dims()
        );
    }
    let (bf16, wt) = (proj.bf16(out, dh)?, proj.transposed(out, dh)?);
    let eps = eps as f32;
    let y = with_data(h, "norm_proj h", |hv| {
        with_data(&fixed.proj, "norm_proj fixed", |pv| {
            with_data(&fixed.sq, "norm_proj fixed squares", |qv| {
                with_data(norm_w, "norm_proj norm weight", |nw| {
                    with_data(weight, "norm_proj weight", |w| {
                        let mut scaled = vec![0f32; rows * dh];
                        // Room for the bf16 product's padded rows, so that it sums onto y in place.
                        let mut y = Unfilled::with_room(rows * out, rows.next_multiple_of(32) * out);
                        let yp = y.ptr();
                        // Per row: the scale s, the scaled h half and s times the fixed product.
                        scaled
                            .par_chunks_mut(dh)
                            .zip(hv.par_chunks(dh))
                            .zip(src.par_iter())
                            .enumerate()
                            .for_each(|(r, ((a, hr), &j))| {
                                let sh: f32 = hr.iter().map(|v| v * v).sum();
                                let s = 1.0 / ((sh + qv[j]) / d as f32 + eps).sqrt();
                                scale_by(a, hr, s, &nw[..dh]);
                                // SAFETY: row r's out values of the buffer's room, written by
                                // this task only.
                                let yr = unsafe { yp.uninit_row(r * out, out) };
                                scaled_into(yr, &pv[j * out..(j + 1) * out], s);
                            });
                        // SAFETY: every row wrote its out values.
                        let mut y = unsafe { y.assume_written() };
                        if let Some(p) = bf16 {
                            return Ok(super::amx::linear_bf16_rows(&scaled, rows, p, Some(y)));
                        }
                        // SAFETY: `y` holds rows·out initialised values, `scaled` rows rows of dh
                        // values and the weight out rows of d values, of which columns ..dh are read.
                        unsafe {
                            gemm_nt_with(
                                rows,
                                out,
                                dh,
                                y.as_mut_ptr(),
                                true,
                                (scaled.as_ptr(), dh),
                                (w.as_ptr(), d),
                                wt,
                            )
                        };
                        Ok(y)
                    })
                })
            })
        })
    })?;
    Tensor::from_vec(y, (rows, out), h.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::{linear, rms_norm};
    use crate::testing::{max_abs_diff, randn};
    use candle_core::Device;

    /// A projection of 48 outputs from 24 latent and 40 fixed channels over rows that use 6
    /// tokens in a shuffled order, some twice: the pieces and the whole-input result.
    struct Case {
        w: Tensor,
        nw: Tensor,
        mu: Tensor,
        src: [usize; 9],
        h: Tensor,
        want: Tensor,
        scale: f32,
    }

    const DH: usize = 24;
    const DM: usize = 40;

    fn case() -> Case {
        let (out, tokens) = (48, 6);
        let (w, nw) = (randn(&[out, DH + DM], 1), randn(&[DH + DM], 2).affine(0.3, 1.0).unwrap());
        let mu = (randn(&[tokens, DM], 3) * 2.0).unwrap();
        let src = [3, 0, 5, 5, 1, 2, 4, 0, 3];
        let h = randn(&[src.len(), DH], 4);
        let idx = Tensor::new(&src.map(|v| v as u32), &Device::Cpu).unwrap();
        let u = Tensor::cat(&[&h, &mu.index_select(&idx, 0).unwrap()], 1).unwrap();
        let want = linear(&rms_norm(&u, &nw, 1e-5).unwrap(), &w, None).unwrap();
        let scale = want.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        Case { w, nw, mu, src, h, want, scale }
    }

    #[test]
    fn equals_norm_then_linear_on_the_whole_input() {
        let Case { w, nw, mu, src, h, want, scale } = case();
        let fixed = fixed_half_proj(&mu, &nw, &w, Proj::F32(None)).unwrap();
        let got = norm_proj_with_fixed(&h, &fixed, &src, &nw, &w, 1e-5, Proj::F32(None)).unwrap();
        let err = max_abs_diff(&got, &want);
        assert!(scale > 1.0 && err <= 2e-6 * scale, "max error {err} at scale {scale}");
    }

    #[test]
    #[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
    fn bf16_halves_stay_within_bf16_rounding_of_norm_then_linear() {
        if !crate::ops::bf16_available() {
            // Run with --ignored on a CPU without AMX.
            println!("skipped: no AMX bf16 on this CPU, the bf16 projection did not run");
            return;
        }
        let Case { w, nw, mu, src, h, want, scale } = case();
        // Both halves in bf16: errors of the order of 2⁻⁸ of the products.
        let pack =
            |a: usize, n: usize| PackedBf16::new(&w.narrow(1, a, n).unwrap().contiguous().unwrap()).unwrap();
        let (wh, wm) = (pack(0, DH), pack(DH, DM));
        let fixed = fixed_half_proj(&mu, &nw, &w, Proj::Bf16(&wm)).unwrap();
        let got = norm_proj_with_fixed(&h, &fixed, &src, &nw, &w, 1e-5, Proj::Bf16(&wh)).unwrap();
        let err = max_abs_diff(&got, &want);
        assert!(err > 0.0 && err <= 1e-2 * scale, "bf16: max error {err} at scale {scale}");
        assert!(fixed_half_proj(&mu, &nw, &w, Proj::Bf16(&wh)).is_err(), "the latent half's packing");
    }

    #[test]
    fn bad_shapes_are_errors() {
        let (w, nw) = (randn(&[8, 6], 1), randn(&[6], 2));
        assert!(fixed_half_proj(&randn(&[3, 6], 3), &nw, &w, Proj::F32(None)).is_err());
        let fixed = fixed_half_proj(&randn(&[3, 2], 3), &nw, &w, Proj::F32(None)).unwrap();
        assert!(norm_proj_with_fixed(&randn(&[2, 4], 4), &fixed, &[0, 3], &nw, &w, 1e-5, Proj::F32(None))
            .is_err());
        assert!(
            norm_proj_with_fixed(&randn(&[2, 4], 4), &fixed, &[0], &nw, &w, 1e-5, Proj::F32(None)).is_err()
        );
        assert!(
            norm_proj_with_fixed(&randn(&[2, 4], 4), &fixed, &[0, 2], &nw, &w, 1e-5, Proj::F32(None)).is_ok()
        );
    }
}
