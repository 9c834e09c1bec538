//! One adjoint row of the exact scan's backward in AVX-512 registers, with the sixteen lanes of
//! its ∂C and ∂B terms kept in registers instead of written out and summed again.
//!
//! The arithmetic is that of `adjoint_row` followed by `lanes16` on its two term vectors, lane
//! by lane and in the same order (separate products and sums, no fused multiply-add): the
//! results are the same bits.

use std::arch::x86_64::*;

/// The inputs of one row: ĥ, the per-channel sums it updates, and the step's values, all of
/// `len` channels.
pub(super) struct Row<'a> {
    /// The adjoint state ĥ of the row (updated).
    pub gh: &'a mut [f32],
    /// Σ_l q·Δ (updated).
    pub gqd: &'a mut [f32],
    /// ∂Δ of the step (updated).
    pub gdelta: &'a mut [f32],
    /// Σ_k ĥ·B_k of the step (updated).
    pub ghb: &'a mut [f32],
    /// The output gradient gy of the step.
    pub gy: &'a [f32],
    /// The state h after the step.
    pub hc: &'a [f32],
    /// The state before the step.
    pub hp: &'a [f32],
    /// The step's decay exp(ΔA).
    pub ab: &'a [f32],
    /// Δ of the step.
    pub delta: &'a [f32],
    /// Δ·x of the step.
    pub dx: &'a [f32],
    /// A of the row.
    pub a: &'a [f32],
}

/// Whether this CPU runs [`row`].
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// The adjoint row `r` with B_k = `bk`, C_k = `ck`; the lanes of ∂C_k's and ∂B_k's terms into
/// `lc` and `lb` (sixteen values each, channel i into lane i mod 16, in channel order).
///
/// # Safety
/// AVX-512F ([`available`]).
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn row(r: Row, (bk, ck): (f32, f32), lc: &mut [f32], lb: &mut [f32]) {
    let m = r.gh.len();
    let ok = [r.gqd.len(), r.gdelta.len(), r.ghb.len(), r.gy.len(), r.hc.len(), r.hp.len()]
        .into_iter()
        .chain([r.ab.len(), r.delta.len(), r.dx.len(), r.a.len()])
        .all(|l| l >= m);
    assert!(ok && lc.len() >= 16 && lb.len() >= 16, "adjoint row: short inputs");
    let (vb, vc) = (_mm512_set1_ps(bk), _mm512_set1_ps(ck));
    let (mut tc, mut tb) = (_mm512_setzero_ps(), _mm512_setzero_ps());
    let mut i = 0;
    while i < m {
        // A full block of sixteen channels, or the last few under a mask (other lanes keep
        // their sums and memory is neither read nor written there).
        let mask: __mmask16 = if m - i >= 16 { 0xffff } else { (1u16 << (m - i)) - 1 };
        let ld = |p: *const f32| _mm512_maskz_loadu_ps(mask, p.add(i));
        let gy = ld(r.gy.as_ptr());
        let g = _mm512_add_ps(ld(r.gh.as_ptr()), _mm512_mul_ps(gy, vc));
        tc = _mm512_mask_add_ps(tc, mask, tc, _mm512_mul_ps(gy, ld(r.hc.as_ptr())));
        let ab = ld(r.ab.as_ptr());
        let q = _mm512_mul_ps(_mm512_mul_ps(g, ld(r.hp.as_ptr())), ab);
        let gdelta = _mm512_add_ps(ld(r.gdelta.as_ptr()), _mm512_mul_ps(q, ld(r.a.as_ptr())));
        _mm512_mask_storeu_ps(r.gdelta.as_mut_ptr().add(i), mask, gdelta);
        let gqd = _mm512_add_ps(ld(r.gqd.as_ptr()), _mm512_mul_ps(q, ld(r.delta.as_ptr())));
        _mm512_mask_storeu_ps(r.gqd.as_mut_ptr().add(i), mask, gqd);
        tb = _mm512_mask_add_ps(tb, mask, tb, _mm512_mul_ps(g, ld(r.dx.as_ptr())));
        let ghb = _mm512_add_ps(ld(r.ghb.as_ptr()), _mm512_mul_ps(g, vb));
        _mm512_mask_storeu_ps(r.ghb.as_mut_ptr().add(i), mask, ghb);
        _mm512_mask_storeu_ps(r.gh.as_mut_ptr().add(i), mask, _mm512_mul_ps(g, ab));
        i += 16;
    }
    _mm512_storeu_ps(lc.as_mut_ptr(), tc);
    _mm512_storeu_ps(lb.as_mut_ptr(), tb);
}
