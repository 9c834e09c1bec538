//! A Mamba block with concatenated egomotion run on a sampling batch whose motion half and
//! past frames are shared (inference only, fused CPU kernels, forward scan).
//!
//! The batch is `samples` sample-major copies of `clips` clips of `len` frames. Its motion half
//! μ is the same for every copy and every denoising step, so the μ share of RMSNorm → in_proj
//! is computed once per clip and block ([`MambaBlock::fixed_half`]). Its first `prefix` frames
//! are equal in every copy of a clip, and a causal block maps equal prefixes to equal outputs, so
//! they are computed once per clip; every copy's remaining frames continue from that prefix's
//! convolution inputs and scan states. The latent stream is held as rows ([`SharedRows`]): the
//! clips' prefix frames, then every copy's remaining frames.

use super::{MambaBlock, MambaMixer, ScanBranch};
use crate::ops::{self, FixedHalf, PackedBf16};
use candle_core::{bail, Result, Tensor};
use std::sync::Arc;

/// The row layout of a shared sampling batch: `clips · prefix` prefix rows (clip, frame), then
/// `samples · clips · (len − prefix)` rows (copy k·clips + clip, frame − prefix).
#[derive(Debug, Clone)]
pub struct SharedRows {
    clips: usize,
    samples: usize,
    len: usize,
    prefix: usize,
    /// For every row, its token (clip·len + frame) of the per-clip motion half.
    src: Vec<usize>,
}

impl SharedRows {
    /// The layout of `samples` copies of `clips` clips of `len` frames sharing their first
    /// `prefix` frames; errors unless there is at least one copy, one clip and one unshared frame.
    pub fn new(clips: usize, samples: usize, len: usize, prefix: usize) -> Result<Self> {
        if clips == 0 || samples == 0 || prefix >= len {
            bail!("shared rows: {samples} copies of {clips} clips of {len} frames sharing {prefix}");
        }
        let past = (0..clips).flat_map(|c| (0..prefix).map(move |f| c * len + f));
        let rest = (0..samples * clips).flat_map(|i| (prefix..len).map(move |f| (i % clips) * len + f));
        Ok(Self { clips, samples, len, prefix, src: past.chain(rest).collect() })
    }

    /// Frames shared by every copy of a clip.
    pub fn prefix(&self) -> usize {
        self.prefix
    }

    /// Rows of the layout.
    pub fn rows(&self) -> usize {
        self.src.len()
    }

    fn past_rows(&self) -> usize {
        self.clips * self.prefix
    }

    /// The layout as the kernels take it.
    fn runs(&self) -> ops::PrefixRuns {
        ops::PrefixRuns { clips: self.clips, prefix: self.prefix, items: self.items(), rest: self.rest_len() }
    }

    fn items(&self) -> usize {
        self.samples * self.clips
    }

    fn rest_len(&self) -> usize {
        self.len - self.prefix
    }

    /// The rows of a full batch x (samples·clips, len, C): the prefix from the first copy, the
    /// rest from every copy. Returns (rows, C).
    pub fn gather(&self, x: &Tensor) -> Result<Tensor> {
        let (items, len, c) = x.dims3()?;
        if items != self.items() || len != self.len {
            bail!("shared rows: batch {:?} for {} items of {} frames", x.dims(), self.items(), self.len);
        }
        let rest = x.narrow(1, self.prefix, self.rest_len())?.reshape((items * self.rest_len(), c))?;
        if self.prefix == 0 {
            return Ok(rest);
        }
        let past = x.narrow(0, 0, self.clips)?.narrow(1, 0, self.prefix)?.reshape((self.past_rows(), c))?;
        Tensor::cat(&[&past, &rest], 0)
    }

    /// The full batch (samples·clips, len, C) of rows (rows, C), every copy with its clip's prefix.
    pub fn scatter(&self, rows: &Tensor) -> Result<Tensor> {
        let (past, rest) = self.split(rows)?;
        match past {
            None => Ok(rest),
            Some(p) => Tensor::cat(&[&Tensor::cat(&vec![&p; self.samples], 0)?, &rest], 1),
        }
    }

    /// Rows (rows, C) as the prefix (clips, prefix, C), if any, and the rest
    /// (samples·clips, len − prefix, C).
    fn split(&self, rows: &Tensor) -> Result<(Option<Tensor>, Tensor)> {
        let (r, c) = rows.dims2()?;
        if r != self.rows() {
            bail!("shared rows: {r} rows for a layout of {}", self.rows());
        }
        let (pr, rest_len) = (self.past_rows(), self.rest_len());
        let rest = rows.narrow(0, pr, r - pr)?.reshape((self.items(), rest_len, c))?;
        let past = match self.prefix {
            0 => None,
            p => Some(rows.narrow(0, 0, pr)?.reshape((self.clips, p, c))?),
        };
        Ok((past, rest))
    }

    /// The rows of a prefix and a rest as [`SharedRows::split`] gives them.
    fn join(&self, past: Option<&Tensor>, rest: &Tensor) -> Result<Tensor> {
        let c = rest.dim(2)?;
        let rest = rest.reshape((self.items() * self.rest_len(), c))?;
        match past {
            None => Ok(rest),
            Some(p) => Tensor::cat(&[&p.reshape((self.past_rows(), c))?, &rest], 0),
        }
    }
}

impl ScanBranch {
    /// x_proj's output xdbl (…, dt_rank + 2N) and Δ = dt_proj(xdbl[..dt_rank]) (…, D_inner)
    /// from the convolved input xc (…, D_inner); both in bf16 with `fast`.
    fn projections(&self, xc: &Tensor, fast: Option<&BranchBf16>) -> Result<(Tensor, Tensor)> {
        let last = xc.rank() - 1;
        let xdbl = match fast {
            Some(w) => ops::linear_bf16(xc, &w.x_proj, None)?,
            None => self.x_proj.forward(xc)?,
        };
        let dt_in = xdbl.narrow(last, 0, self.dt_rank)?.contiguous()?;
        let dt = match fast {
            Some(w) => ops::linear_bf16(&dt_in, &w.dt_proj, None)?,
            None => self.dt_proj.forward(&dt_in)?,
        };
        Ok((xdbl, dt))
    }

    /// The scan's Δ/B/C input dtbc `[dt (D_inner) | B (N) | C (N)]` from the convolved input xc
    /// (…, D_inner): x_proj, then dt_proj on its first dt_rank columns; both in bf16 with `fast`.
    pub(super) fn dtbc(&self, xc: &Tensor, fast: Option<&BranchBf16>) -> Result<Tensor> {
        let last = xc.rank() - 1;
        let (xdbl, dt) = self.projections(xc, fast)?;
        Tensor::cat(&[&dt, &xdbl.narrow(last, self.dt_rank, 2 * self.d_state)?], last)
    }

    /// `[A_log | D | dt_bias]` (D_inner, N + 2), the scan kernels' parameter layout.
    pub(super) fn scan_params(&self) -> Result<Tensor> {
        Tensor::cat(&[&self.a_log, &self.d.unsqueeze(1)?, &self.dt_b.unsqueeze(1)?], 1)
    }

    /// The convolved input xc (rows, D_inner) of shared rows from the in_proj output xz
    /// (rows, 2·D_inner): the prefixes from their start, the rest after their clip's prefix.
    fn conv_shared(&self, xz: &Tensor, rows: &SharedRows) -> Result<Tensor> {
        if self.reverse {
            bail!("shared rows need a causal scan");
        }
        ops::causal_conv1d_silu_prefix_rows(xz, &self.conv_w, &self.conv_b, rows.runs())
    }

    /// y (rows, D_inner) of a causal branch from the in_proj output xz (rows, 2·D_inner); with
    /// `fast` its projections in bf16 and its scan in fused arithmetic ([`ops::ScanArith`]).
    fn forward_shared(&self, xz: &Tensor, rows: &SharedRows, fast: Option<&BranchBf16>) -> Result<Tensor> {
        let arith = arith(fast);
        let xc = self.conv_shared(xz, rows)?;
        let (xc_past, xc_rest) = rows.split(&xc)?;
        let dtbc = self.dtbc(&xc, fast)?;
        let (dtbc_past, dtbc_rest) = rows.split(&dtbc)?;
        let params = self.scan_params()?;
        let (y_past, state) = match (&xc_past, &dtbc_past) {
            (Some(x), Some(d)) => {
                let (y, s) = ops::selective_scan_carry(x, d, &params, None, arith)?;
                (Some(y), Some(s))
            }
            _ => (None, None),
        };
        let (y_rest, _) = ops::selective_scan_carry(&xc_rest, &dtbc_rest, &params, state.as_ref(), arith)?;
        rows.join(y_past.as_ref(), &y_rest)
    }

    /// The gated output y ⊙ SiLU(z) (rows, D_inner) of the mixer's only branch, its projections in
    /// bf16 and its scan fused with the gate in one pass over the shared rows
    /// ([`ops::selective_scan_prefix_gated`]); `None` where the fused kernel does not run here.
    fn gated_fused(&self, xz: &Tensor, rows: &SharedRows, fast: &BranchBf16) -> Result<Option<Tensor>> {
        let xc = self.conv_shared(xz, rows)?;
        let (xdbl, dt) = self.projections(&xc, Some(fast))?;
        ops::selective_scan_prefix_gated(&xc, &dt, &xdbl, &self.scan_params()?, xz, rows.runs())
    }
}

/// The scan arithmetic that goes with a branch's bf16 weights: fused with them, exact without.
pub(super) fn arith(fast: Option<&BranchBf16>) -> ops::ScanArith {
    match fast {
        Some(_) => ops::ScanArith::Fused,
        None => ops::ScanArith::Exact,
    }
}

impl MambaMixer {
    /// h + the first H output channels from the in_proj output xz (rows, 2·D_inner), for the
    /// block input's latent rows h (rows, H); with `bf16` the block's fast inference (bf16
    /// products summing onto h in the tiles, fused scan arithmetic).
    fn forward_shared(
        &self,
        xz: &Tensor,
        rows: &SharedRows,
        h: &Tensor,
        bf16: Option<&BlockBf16>,
    ) -> Result<Tensor> {
        let out_rows = h.dim(1)?;
        // One branch in fast inference: its scan writes the gated output itself.
        if let ([only], Some(w)) = (&self.branches[..], bf16) {
            if let Some(g) = only.gated_fused(xz, rows, &w.branches[0])? {
                return ops::linear_bf16(&g, &w.out_head, Some(h));
            }
        }
        let fast = |i: usize| bf16.map(|w| &w.branches[i]);
        let mut y = self.branches[0].forward_shared(xz, rows, fast(0))?;
        for (i, b) in self.branches.iter().enumerate().skip(1) {
            y = (y + b.forward_shared(xz, rows, fast(i))?)?;
        }
        let gated = ops::silu_gate(&y.unsqueeze(0)?, &xz.unsqueeze(0)?)?.squeeze(0)?;
        match bf16 {
            Some(w) => ops::linear_bf16(&gated, &w.out_head, Some(h)),
            None => h + self.out_proj.forward_first(&gated, out_rows)?,
        }
    }
}

/// A block's products packed for bf16 on AMX tiles ([`MambaBlock::bf16_weights`]): the fast
/// inference of [`crate::diffusion::Precision::Bf16`], which also runs the scans in fused
/// arithmetic ([`ops::ScanArith::Fused`]).
#[derive(Debug, Clone)]
pub struct BlockBf16 {
    /// The latent columns W_h of in_proj (2·D_inner, H).
    pub(super) in_latent: PackedBf16,
    /// The motion columns W_μ of in_proj (2·D_inner, H_μ).
    pub(super) in_motion: PackedBf16,
    /// The latent rows of out_proj (H, D_inner).
    pub(super) out_head: PackedBf16,
    /// Every scan branch's x_proj and dt_proj.
    pub(super) branches: Vec<BranchBf16>,
}

/// A scan branch's x_proj (dt_rank + 2N, D_inner) and dt_proj (D_inner, dt_rank) packed for
/// bf16 products.
#[derive(Debug, Clone)]
pub struct BranchBf16 {
    x_proj: PackedBf16,
    dt_proj: PackedBf16,
}

impl MambaBlock {
    /// Both halves of in_proj, the latent rows of out_proj and every branch's projections
    /// packed for bf16 products, for latents of width `hidden`. Kept for the next call where no
    /// weight is trainable, and packed again where the width or a sample of the weights' values
    /// changed (weights loaded in place).
    pub fn bf16_weights(&self, hidden: usize) -> Result<Arc<BlockBf16>> {
        let pack = || -> Result<Arc<BlockBf16>> {
            let (inp, out) = (self.mixer.in_proj.weight(), self.mixer.out_proj.weight());
            let branches = self
                .mixer
                .branches
                .iter()
                .map(|b| {
                    Ok(BranchBf16 {
                        x_proj: PackedBf16::new(b.x_proj.weight())?,
                        dt_proj: PackedBf16::new(b.dt_proj.weight())?,
                    })
                })
                .collect::<Result<_>>()?;
            Ok(Arc::new(BlockBf16 {
                in_latent: PackedBf16::new(&inp.narrow(1, 0, hidden)?.contiguous()?)?,
                in_motion: PackedBf16::new(&inp.narrow(1, hidden, inp.dim(1)? - hidden)?.contiguous()?)?,
                out_head: PackedBf16::new(&out.narrow(0, 0, hidden)?.contiguous()?)?,
                branches,
            }))
        };
        self.bf16_packed.get_or(&self.tensors(), hidden, pack)
    }

    /// The share of the motion half μ (clips, len, H_μ) in RMSNorm → in_proj, where μ is the last
    /// H_μ channels of the block's input [h, μ]; in bf16 with `bf16`.
    pub fn fixed_half(&self, mu: &Tensor, bf16: Option<&BlockBf16>) -> Result<FixedHalf> {
        let w = self.mixer.in_proj.weight();
        let (d, dm) = (w.dim(1)?, mu.dim(candle_core::D::Minus1)?);
        let proj = self.in_proj_half(d.saturating_sub(dm), dm, bf16.map(|b| &b.in_motion))?;
        ops::fixed_half_proj(mu, &self.norm, w, proj)
    }

    /// How RMSNorm → in_proj runs for the half of in_proj's in columns `first..first + n`: in
    /// bf16 with its `packed` columns, else in f32 through the view of in_proj's kept transpose
    /// ([`crate::linear::Linear::transposed`]) where one is kept. A range outside the weight
    /// gets no view; the product reports the misfit.
    pub(super) fn in_proj_half<'a>(
        &self,
        first: usize,
        n: usize,
        packed: Option<&'a PackedBf16>,
    ) -> Result<ops::Proj<'a>> {
        if let Some(p) = packed {
            return Ok(ops::Proj::Bf16(p));
        }
        let view = self.mixer.in_proj.transposed()?.and_then(|t| t.inputs(first, n).ok());
        Ok(ops::Proj::F32(view))
    }

    /// h + Mixer(RMSNorm([h, μ]))[..H] for latent rows h (rows, H) laid out as `rows`, with μ's
    /// share `fixed` ([`MambaBlock::fixed_half`] of the clips' motion half); with `bf16`
    /// ([`MambaBlock::bf16_weights`]) the products run in bf16 and the scans in fused arithmetic.
    pub fn apply_shared(
        &self,
        h: &Tensor,
        fixed: &FixedHalf,
        rows: &SharedRows,
        bf16: Option<&BlockBf16>,
    ) -> Result<Tensor> {
        if fixed.tokens() != rows.clips * rows.len {
            bail!(
                "shared rows: a motion half of {} tokens for {} clips of {} frames",
                fixed.tokens(),
                rows.clips,
                rows.len
            );
        }
        let xz = ops::norm_proj_with_fixed(
            h,
            fixed,
            &rows.src,
            &self.norm,
            self.mixer.in_proj.weight(),
            self.eps,
            self.in_proj_half(0, h.dim(1)?, bf16.map(|b| &b.in_latent))?,
        )?;
        self.mixer.forward_shared(&xz, rows, h, bf16)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use crate::params::ParamStore;
    use crate::testing::{max_abs_diff, randn};
    use candle_core::Device;

    #[test]
    fn gather_then_scatter_restores_a_batch_with_shared_prefixes() {
        let (clips, samples, len, prefix) = (2, 3, 5, 2);
        let rows = SharedRows::new(clips, samples, len, prefix).unwrap();
        assert_eq!(rows.rows(), clips * prefix + samples * clips * (len - prefix));
        let first = Tensor::cat(&vec![&randn(&[clips, len, 4], 1); samples], 0).unwrap();
        let rest = randn(&[samples * clips, len - prefix, 4], 2);
        let x = Tensor::cat(&[&first.narrow(1, 0, prefix).unwrap(), &rest], 1).unwrap();
        let back = rows.scatter(&rows.gather(&x).unwrap()).unwrap();
        assert_eq!(
            back.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            x.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        assert!(SharedRows::new(clips, samples, len, len).is_err());
        assert!(rows.gather(&randn(&[clips, len, 4], 3)).is_err());
    }

    #[test]
    fn bf16_packings_are_kept_until_the_weights_change() {
        let cfg = ModelConfig { hidden: 16, dt_rank: Some(3), ..ModelConfig::small() };
        let store = ParamStore::new(&Device::Cpu, 7, false);
        let blk = MambaBlock::new(&cfg, &store.root().pp("b")).unwrap();
        let a = blk.bf16_weights(16).unwrap();
        assert!(Arc::ptr_eq(&a, &blk.bf16_weights(16).unwrap()), "packed again for the same weights");
        assert!(Arc::ptr_eq(&a, &blk.clone().bf16_weights(16).unwrap()), "a clone packed again");
        assert!(!Arc::ptr_eq(&a, &blk.bf16_weights(8).unwrap()), "another width reused the packing");
        // Weights loaded in place into the store the block was built from.
        let (name, var) = store.vars().into_iter().find(|(n, _)| n.ends_with("out_proj.weight")).unwrap();
        var.set(&(var.as_tensor() * 2.0).unwrap()).unwrap();
        let b = blk.bf16_weights(16).unwrap();
        assert!(!Arc::ptr_eq(&a, &b), "{name} changed but its stale packing was reused");
        assert!(Arc::ptr_eq(&b, &blk.bf16_weights(16).unwrap()));
        // Trainable weights are packed on every call.
        let train = ParamStore::new(&Device::Cpu, 7, true);
        let blk = MambaBlock::new(&cfg, &train.root().pp("b")).unwrap();
        assert!(!Arc::ptr_eq(&blk.bf16_weights(16).unwrap(), &blk.bf16_weights(16).unwrap()));
    }

    /// A shared block against the plain block over prefixes of 0, 1 and 4 frames: in f32 to
    /// within f32 rounding, and with `bf16` also its bf16 products to within bf16 rounding.
    fn shared_block_matches_the_plain_block(bf16: bool) {
        let cfg = ModelConfig { hidden: 16, dt_rank: Some(3), ..ModelConfig::small() };
        let store = ParamStore::new(&Device::Cpu, 7, false);
        let blk = MambaBlock::new(&cfg, &store.root().pp("b")).unwrap();
        let (clips, samples, len, h) = (2, 3, 7, cfg.hidden);
        let mu = randn(&[clips, len, h], 4);
        let first = Tensor::cat(&vec![&randn(&[clips, len, h], 5); samples], 0).unwrap();
        for prefix in [0, 1, 4] {
            let rows = SharedRows::new(clips, samples, len, prefix).unwrap();
            let rest = randn(&[samples * clips, len - prefix, h], 6 + prefix as u64);
            let x = match prefix {
                0 => rest,
                p => Tensor::cat(&[&first.narrow(1, 0, p).unwrap(), &rest], 1).unwrap(),
            };
            let mu_k = Tensor::cat(&vec![&mu; samples], 0).unwrap();
            let want = (&x + blk.mix_head(&Tensor::cat(&[&x, &mu_k], 2).unwrap(), Some(h)).unwrap()).unwrap();
            let fixed = blk.fixed_half(&mu, None).unwrap();
            let got = rows
                .scatter(&blk.apply_shared(&rows.gather(&x).unwrap(), &fixed, &rows, None).unwrap())
                .unwrap();
            let err = max_abs_diff(&got, &want);
            assert!(err < 1e-5, "prefix {prefix}: max error {err}");
            if bf16 {
                // bf16 products: errors of the order of 2⁻⁸ of the mixer's output.
                let w = blk.bf16_weights(h).unwrap();
                let got = rows
                    .scatter(&blk.apply_shared(&rows.gather(&x).unwrap(), &fixed, &rows, Some(&w)).unwrap())
                    .unwrap();
                let (d, mix) = (max_abs_diff(&got, &want), max_abs_diff(&want, &x));
                assert!(
                    d > 0.0 && d < 2e-2 * mix,
                    "prefix {prefix}: bf16 error {d} for a mixer output of {mix}"
                );
            }
        }
    }

    #[test]
    fn a_shared_block_equals_the_plain_block() {
        shared_block_matches_the_plain_block(false);
    }

    #[test]
    #[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
    fn a_shared_block_in_bf16_stays_near_the_plain_block() {
        if !ops::bf16_available() {
            // Run with --ignored on a CPU without AMX.
            println!("skipped: no AMX bf16 on this CPU, the bf16 products did not run");
            return;
        }
        shared_block_matches_the_plain_block(true);
    }
}
