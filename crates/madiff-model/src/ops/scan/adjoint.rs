//! One adjoint row of the exact scan's backward in AVX-512 or AVX2 registers, with the sixteen
//! lanes of its ∂C and ∂B terms kept in registers (one AVX-512 vector, or two AVX2 vectors of
//! eight) instead of written out and summed again.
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

/// The registers a CPU runs [`row`] in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Regs {
    /// One 16-lane AVX-512 vector per term; the rest under a mask.
    Avx512,
    /// Two 8-lane AVX2 vectors per term; the rest channel by channel.
    Avx2,
}

/// The widest registers this CPU runs [`row`] in, if any.
pub(super) fn available() -> Option<Regs> {
    if is_x86_feature_detected!("avx512f") {
        Some(Regs::Avx512)
    } else if is_x86_feature_detected!("avx2") {
        Some(Regs::Avx2)
    } else {
        None
    }
}

/// The adjoint row `r` with B_k = `bk`, C_k = `ck`, in registers `regs`; the lanes of ∂C_k's
/// and ∂B_k's terms into `lc` and `lb` (sixteen values each, channel i into lane i mod 16, in
/// channel order).
///
/// # Safety
/// A CPU that runs `regs` (one [`available`] returned, or a narrower one).
pub(super) unsafe fn row(regs: Regs, r: Row, bc: (f32, f32), lc: &mut [f32], lb: &mut [f32]) {
    let m = r.gh.len();
    let ok = [r.gqd.len(), r.gdelta.len(), r.ghb.len(), r.gy.len(), r.hc.len(), r.hp.len()]
        .into_iter()
        .chain([r.ab.len(), r.delta.len(), r.dx.len(), r.a.len()])
        .all(|l| l >= m);
    assert!(ok && lc.len() >= 16 && lb.len() >= 16, "adjoint row: short inputs");
    match regs {
        Regs::Avx512 => row512(r, bc, lc, lb),
        Regs::Avx2 => row256(r, bc, lc, lb),
    }
}

/// [`row`] in AVX-512 registers, on checked lengths.
#[target_feature(enable = "avx512f")]
unsafe fn row512(r: Row, (bk, ck): (f32, f32), lc: &mut [f32], lb: &mut [f32]) {
    let m = r.gh.len();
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

/// [`row`] in AVX2 registers, on checked lengths: blocks of sixteen channels as two vectors of
/// eight (lanes 0–7 and 8–15), then the rest channel by channel into its lanes.
#[target_feature(enable = "avx2")]
unsafe fn row256(r: Row, (bk, ck): (f32, f32), lc: &mut [f32], lb: &mut [f32]) {
    let m = r.gh.len();
    let (vb, vc) = (_mm256_set1_ps(bk), _mm256_set1_ps(ck));
    // [∂C lanes 0–7, 8–15, ∂B lanes 0–7, 8–15].
    let mut t = [_mm256_setzero_ps(); 4];
    let full = m - m % 16;
    let mut i = 0;
    while i < full {
        for half in 0..2 {
            let j = i + 8 * half;
            let ld = |p: *const f32| _mm256_loadu_ps(p.add(j));
            let gy = ld(r.gy.as_ptr());
            let g = _mm256_add_ps(ld(r.gh.as_ptr()), _mm256_mul_ps(gy, vc));
            t[half] = _mm256_add_ps(t[half], _mm256_mul_ps(gy, ld(r.hc.as_ptr())));
            let ab = ld(r.ab.as_ptr());
            let q = _mm256_mul_ps(_mm256_mul_ps(g, ld(r.hp.as_ptr())), ab);
            let gdelta = _mm256_add_ps(ld(r.gdelta.as_ptr()), _mm256_mul_ps(q, ld(r.a.as_ptr())));
            _mm256_storeu_ps(r.gdelta.as_mut_ptr().add(j), gdelta);
            let gqd = _mm256_add_ps(ld(r.gqd.as_ptr()), _mm256_mul_ps(q, ld(r.delta.as_ptr())));
            _mm256_storeu_ps(r.gqd.as_mut_ptr().add(j), gqd);
            t[2 + half] = _mm256_add_ps(t[2 + half], _mm256_mul_ps(g, ld(r.dx.as_ptr())));
            let ghb = _mm256_add_ps(ld(r.ghb.as_ptr()), _mm256_mul_ps(g, vb));
            _mm256_storeu_ps(r.ghb.as_mut_ptr().add(j), ghb);
            _mm256_storeu_ps(r.gh.as_mut_ptr().add(j), _mm256_mul_ps(g, ab));
        }
        i += 16;
    }
    let (lc, lb) = (&mut lc[..16], &mut lb[..16]);
    _mm256_storeu_ps(lc.as_mut_ptr(), t[0]);
    _mm256_storeu_ps(lc.as_mut_ptr().add(8), t[1]);
    _mm256_storeu_ps(lb.as_mut_ptr(), t[2]);
    _mm256_storeu_ps(lb.as_mut_ptr().add(8), t[3]);
    // The rest (fewer than sixteen channels): the portable row, channel full + j into lane j.
    let rest = m - full;
    let (mut tc, mut tb) = ([0f32; 16], [0f32; 16]);
    super::adjoint_row(
        &mut r.gh[full..m],
        &mut r.gqd[full..m],
        &mut r.gdelta[full..m],
        &mut r.ghb[full..m],
        (&mut tc[..rest], &mut tb[..rest]),
        (&r.gy[full..m], &r.hc[full..m], &r.hp[full..m], &r.ab[full..m]),
        (&r.delta[full..m], &r.dx[full..m], &r.a[full..m]),
        (bk, ck),
    );
    for j in 0..rest {
        lc[j] += tc[j];
        lb[j] += tb[j];
    }
}
