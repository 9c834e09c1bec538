//! The forward scan's fused-arithmetic kernel for inference ([`super::ScanArith::Fused`]):
//! AVX-512, 16-channel groups side by side with their 16 states each, every update a fused
//! multiply-add and exp(Δ·A) computed as 2^(Δ·A·log₂e) with a degree-5 polynomial and
//! `vscalefps` (no range clamp, no integer bit work). It reads its inputs where they lie (Δ,
//! B and C as columns of wider rows) and can apply the mixer's gate y ⊙ SiLU(z) as it writes.

use super::Dims;
use crate::ops::kernel::{multiversion, softplus_into, SharedMut};

/// States per channel this kernel holds.
pub(super) const STATES: usize = 16;
/// Channels per vector.
const LANES: usize = 16;
/// Channels per task (four groups side by side, so that their updates overlap).
const TASK_CHANNELS: usize = 4 * LANES;

/// Whether the fused kernel runs scans of `d` channels and `n` states on this CPU: AVX-512F and DQ,
/// n = 16 and d a multiple of 16.
pub(crate) fn available(d: usize, n: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        n == STATES
            && d % LANES == 0
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (d, n);
        false
    }
}

/// A column range of a row-major matrix: row r's values start at `r·stride + offset`.
#[derive(Clone, Copy)]
pub(crate) struct Columns<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) stride: usize,
    pub(crate) offset: usize,
}

impl<'a> Columns<'a> {
    /// Columns `offset..` of rows of `stride` values.
    pub(crate) fn new(data: &'a [f32], stride: usize, offset: usize) -> Self {
        Self { data, stride, offset }
    }

    /// Whether `rows` rows of `width` columns lie inside the data.
    fn holds(&self, rows: usize, width: usize) -> bool {
        rows == 0
            || (self.offset + width <= self.stride
                && (rows - 1) * self.stride + self.offset + width <= self.data.len())
    }

    #[inline(always)]
    unsafe fn at(&self, row: usize, col: usize) -> *const f32 {
        self.data.as_ptr().add(row * self.stride + self.offset + col)
    }
}

/// What a fused scan reads: x (rows, D), Δ before bias and softplus (rows, D), B and C
/// (rows, 2N) as columns of their rows, the per-channel parameters, and optionally the gate z
/// (rows, D) to write y ⊙ SiLU(z) instead of y.
pub(crate) struct Streams<'a> {
    pub(crate) x: Columns<'a>,
    pub(crate) dt: Columns<'a>,
    pub(crate) bc: Columns<'a>,
    pub(crate) gate: Option<Columns<'a>>,
    /// A·log₂(e), (N, D).
    pub(crate) a2: &'a [f32],
    /// dt_bias, (D).
    pub(crate) bias: &'a [f32],
    /// D, (D).
    pub(crate) skip: &'a [f32],
}

/// One sequence of a fused scan: `len` rows from `first`, starting from the states at
/// `init` ((N, D) values, zeros without) and, with `fin`, writing its last states there.
#[derive(Clone, Copy)]
pub(crate) struct Sequence<'a> {
    pub(crate) first: usize,
    pub(crate) len: usize,
    pub(crate) init: Option<&'a [f32]>,
    pub(crate) fin: Option<SharedMut>,
}

/// A·log₂(e) transposed to (N, D) from `[A_log | D | dt_bias]` (D, N + 2).
pub(super) fn decay_log2(params: &[f32], dm: Dims) -> Vec<f32> {
    let mut a = vec![0f32; dm.n * dm.d];
    for (n, row) in a.chunks_mut(dm.d.max(1)).enumerate() {
        for (d, v) in row.iter_mut().enumerate() {
            *v = params[d * (dm.n + 2) + n];
        }
    }
    neg_exp_log2(&mut a);
    a
}

#[inline(always)]
fn neg_exp_log2_generic(v: &mut [f32]) {
    for v in v.iter_mut() {
        *v = -crate::ops::kernel::exp(*v) * std::f32::consts::LOG2_E;
    }
}

multiversion!(
    /// v = −exp(v)·log₂(e): A·log₂(e) from A_log.
    fn neg_exp_log2 = neg_exp_log2_generic(v: &mut [f32])
);

/// Scans every sequence of `seqs` over `d` channels, in parallel over (sequence, 64-channel
/// chunk), writing y (or the gated y) at the sequences' rows of `y` (rows of `d` values).
/// Errors (before writing anything) where a sequence's rows or states lie outside the data or
/// the kernel is not [`available`].
pub(crate) fn scan(
    s: &Streams,
    d: usize,
    seqs: &[Sequence],
    y: SharedMut,
    y_rows: usize,
) -> Result<(), String> {
    use rayon::prelude::*;
    let n = STATES;
    if !available(d, s.a2.len() / d.max(1)) || s.a2.len() != n * d || s.bias.len() != d || s.skip.len() != d {
        return Err(format!("fused scan: {d} channels with {} decays", s.a2.len()));
    }
    for q in seqs {
        let end = q.first + q.len;
        let cols = [Some((s.x, d)), Some((s.dt, d)), Some((s.bc, 2 * n)), s.gate.map(|g| (g, d))];
        if end > y_rows || cols.iter().flatten().any(|(c, w)| !c.holds(end, *w)) {
            return Err(format!("fused scan: rows {}..{end} outside the inputs", q.first));
        }
        if q.init.is_some_and(|i| i.len() < n * d) {
            return Err("fused scan: start states shorter than (N, D)".into());
        }
    }
    let chunks = d.div_ceil(TASK_CHANNELS);
    (0..seqs.len() * chunks).into_par_iter().for_each(|t| {
        let (q, c) = (&seqs[t / chunks], t % chunks);
        let (d0, d1) = (c * TASK_CHANNELS, ((c + 1) * TASK_CHANNELS).min(d));
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `available` checked AVX-512F and DQ; the rows, states and channels were checked to
        // lie inside the data above; each task writes its own rows × channels of y and of the
        // final states.
        unsafe {
            match (d1 - d0) / LANES {
                1 => x86::groups::<1>(s, d, q, d0, y),
                2 => x86::groups::<2>(s, d, q, d0, y),
                3 => x86::groups::<3>(s, d, q, d0, y),
                _ => x86::groups::<4>(s, d, q, d0, y),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (q, d0, d1, y);
    });
    Ok(())
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use std::arch::x86_64::*;

    /// 2^r ≈ 1 + Σ C[i−1]·r^i on [0, 1), a degree-5 fit of the relative error (below 1.7e-7
    /// in f32 arithmetic).
    const C: [f32; 5] = [0.693_151_3, 0.240_164_44, 0.055_799_913, 0.009_017_029, 0.001_867_130_5];

    /// 2^t for every lane: r = t − ⌊t⌋ in one `vreduceps`, 2^r by the polynomial, and the
    /// product scaled by 2^⌊t⌋ with `vscalefps` (which floors its exponent operand itself;
    /// it underflows to 0 for very negative t and overflows to ∞).
    #[inline(always)]
    unsafe fn exp2(t: __m512, c: &[__m512; 5]) -> __m512 {
        let r = _mm512_reduce_ps::<{ _MM_FROUND_TO_NEG_INF }>(t);
        let mut p = c[4];
        p = _mm512_fmadd_ps(p, r, c[3]);
        p = _mm512_fmadd_ps(p, r, c[2]);
        p = _mm512_fmadd_ps(p, r, c[1]);
        p = _mm512_fmadd_ps(p, r, c[0]);
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0));
        _mm512_scalef_ps(p, t)
    }

    /// SiLU(z) = z / (1 + e^(−z)) for every lane.
    #[inline(always)]
    unsafe fn silu(z: __m512, c: &[__m512; 5]) -> __m512 {
        let e = exp2(_mm512_mul_ps(z, _mm512_set1_ps(-std::f32::consts::LOG2_E)), c);
        _mm512_div_ps(z, _mm512_add_ps(_mm512_set1_ps(1.0), e))
    }

    /// The scan of sequence `q` over channels g..g+16·G: G groups of 16 channels side by side,
    /// so that their independent updates overlap in the pipeline.
    ///
    /// # Safety
    /// AVX-512F; the sequence's rows of every stream, its states and the channels must lie
    /// inside the data ([`super::scan`] checks them).
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(super) unsafe fn groups<const G: usize>(s: &Streams, d: usize, q: &Sequence, g: usize, y: SharedMut) {
        let n = STATES;
        let c = C.map(|v| _mm512_set1_ps(v));
        let mut h = [[_mm512_setzero_ps(); G]; STATES];
        if let Some(init) = q.init {
            for (k, hk) in h.iter_mut().enumerate() {
                for (j, v) in hk.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(init.as_ptr().add(k * d + g + j * LANES));
                }
            }
        }
        let mut skip = [_mm512_setzero_ps(); G];
        for (j, v) in skip.iter_mut().enumerate() {
            *v = _mm512_loadu_ps(s.skip.as_ptr().add(g + j * LANES));
        }
        let a2p = s.a2.as_ptr().add(g);
        let width = G * LANES;
        let mut delta = [0f32; TASK_CHANNELS];
        let delta = &mut delta[..width];
        for row in q.first..q.first + q.len {
            let dt = std::slice::from_raw_parts(s.dt.at(row, g), width);
            softplus_into(dt, &s.bias[g..g + width], delta);
            let xp = s.x.at(row, g);
            let mut dl = [_mm512_setzero_ps(); G];
            let mut dx = [_mm512_setzero_ps(); G];
            let mut acc = [_mm512_setzero_ps(); G];
            for j in 0..G {
                dl[j] = _mm512_loadu_ps(delta.as_ptr().add(j * LANES));
                let x = _mm512_loadu_ps(xp.add(j * LANES));
                dx[j] = _mm512_mul_ps(dl[j], x);
                acc[j] = _mm512_mul_ps(skip[j], x);
            }
            let bc = s.bc.at(row, 0);
            for k in 0..STATES {
                let (bk, ck) = (_mm512_set1_ps(*bc.add(k)), _mm512_set1_ps(*bc.add(n + k)));
                for j in 0..G {
                    let a = _mm512_loadu_ps(a2p.add(k * d + j * LANES));
                    let decay = exp2(_mm512_mul_ps(dl[j], a), &c);
                    h[k][j] = _mm512_fmadd_ps(decay, h[k][j], _mm512_mul_ps(dx[j], bk));
                    acc[j] = _mm512_fmadd_ps(ck, h[k][j], acc[j]);
                }
            }
            for (j, a) in acc.iter().enumerate() {
                let out = match &s.gate {
                    Some(z) => _mm512_mul_ps(*a, silu(_mm512_loadu_ps(z.at(row, g + j * LANES)), &c)),
                    None => *a,
                };
                _mm512_storeu_ps(y.at(row * d + g + j * LANES), out);
            }
        }
        if let Some(f) = q.fin {
            for (k, hk) in h.iter().enumerate() {
                for (j, v) in hk.iter().enumerate() {
                    _mm512_storeu_ps(f.at(k * d + g + j * LANES), *v);
                }
            }
        }
    }
}
