//! The selective scan of Mamba (S6) with MADiff's motion-driven inputs, fused with softplus(Δ).
//!
//! Per batch item b, channel d and state n (Eq. mamba_ori / mdss1 of the paper):
//! Δ_l = softplus(dt_l + dt_bias), h_l = exp(Δ_l·A)⊙h_{l−1} + Δ_l·B_l·x_l,
//! y_l = C_l·h_l + D·x_l, with A = −exp(A_log). The state lives in a per-task buffer; the
//! backward pass recomputes it one (batch item, channel chunk) task at a time, keeping that
//! task's states and decays (L × N × 64 values, in cache), so no B×L×D×N tensor is allocated.

use super::kernel::{
    exp, multiversion, reduce_partials, sigmoid, slice, softplus_into, with_data, SharedMut, Unfilled,
};
use super::PrefixRuns;
use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod adjoint;
mod fused;

/// Channels per parallel task: small enough that a task's state history stays in cache.
const CHUNK: usize = 64;

/// The arithmetic of an inference scan ([`selective_scan_carry`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ScanArith {
    /// The training kernel's operations in its order: equal to [`selective_scan`] bit for bit.
    #[default]
    Exact,
    /// Fused multiply-adds on 16-channel AVX-512 vectors, four groups side by side, and
    /// exp(Δ·A) as 2^(Δ·A·log₂e) on `vscalefps`: about twice as fast, with relative differences
    /// of the order of 1e-7 per update. It needs AVX-512F, N = 16 and D a multiple of 16; other
    /// scans run the exact kernel.
    Fused,
}

/// Runs the fused selective scan.
///
/// * `xc`: (B, L, D) convolved, activated input x.
/// * `dtbc`: (B, L, D + 2N) laid out as `[dt (D) | B (N) | C (N)]`, dt before the bias and softplus.
/// * `params`: (D, N + 2) laid out as `[A_log (N) | D | dt_bias]`.
///
/// Returns y (B, L, D). `reverse` scans from the last position to the first (anti-causal branch
/// of the bidirectional ablation).
pub fn selective_scan(xc: &Tensor, dtbc: &Tensor, params: &Tensor, reverse: bool) -> Result<Tensor> {
    let (b, l, d) = xc.dims3()?;
    let (b2, l2, w) = dtbc.dims3()?;
    let (d2, p) = params.dims2()?;
    if b2 != b || l2 != l || d2 != d || p < 3 || w != d + 2 * (p - 2) {
        bail!(
            "selective_scan: shapes xc {:?}, dtbc {:?}, params {:?} do not fit together",
            xc.dims(),
            dtbc.dims(),
            params.dims()
        );
    }
    let op = Scan { dims: Dims { b, l, d, n: p - 2 }, reverse };
    xc.contiguous()?.apply_op3(&dtbc.contiguous()?, &params.contiguous()?, op)
}

/// The causal selective scan of [`selective_scan`] (forward direction only) from given states,
/// also returning the state after the last position: inference only, no gradient.
///
/// `init` holds (B₀, N, D) start states and batch item b starts from state b mod B₀ (a
/// sample-major tiling of B₀ clips); without it the states start at zero, as in
/// [`selective_scan`]. Scanning positions 0..p and then p..L from the returned states gives the
/// same y as scanning 0..L at once. Returns y (B, L, D) and the final states (B, N, D).
pub fn selective_scan_carry(
    xc: &Tensor,
    dtbc: &Tensor,
    params: &Tensor,
    init: Option<&Tensor>,
    arith: ScanArith,
) -> Result<(Tensor, Tensor)> {
    let (b, l, d) = xc.dims3()?;
    let (d2, p) = params.dims2()?;
    if dtbc.dims() != [b, l, d + 2 * p.saturating_sub(2)] || d2 != d || p < 3 {
        bail!(
            "selective_scan_carry: shapes xc {:?}, dtbc {:?}, params {:?} do not fit together",
            xc.dims(),
            dtbc.dims(),
            params.dims()
        );
    }
    let dm = Dims { b, l, d, n: p - 2 };
    if let Some(s) = init {
        let items = s.dim(0)?;
        if s.rank() != 3 || s.dims()[1..] != [dm.n, d] || items == 0 || b % items != 0 {
            bail!("selective_scan_carry: start states {:?} for {b} items of ({}, {d})", s.dims(), dm.n);
        }
    }
    let (y, fin) = with_data(xc, "scan x", |x| {
        with_data(dtbc, "scan dtbc", |dbc| {
            with_data(params, "scan params", |pv| {
                if arith == ScanArith::Fused && fused::available(d, dm.n) {
                    let run = |init: Option<(&[f32], usize)>| -> Result<(Vec<f32>, Vec<f32>)> {
                        let mut fin = Unfilled::new(b * dm.n * d);
                        let fin_at = fin.ptr();
                        let seqs: Vec<fused::Sequence> = (0..b)
                            .map(|i| fused::Sequence {
                                first: i * l,
                                len: l,
                                init: init.map(|(s, items)| &s[(i % items) * dm.n * d..][..dm.n * d]),
                                fin: Some(SharedMut(fin_at.at(i * dm.n * d))),
                            })
                            .collect();
                        let fp = FusedParams::new(pv, dm);
                        let cols = |offset| fused::Columns::new(dbc, dm.w(), offset);
                        let mut y = FusedOutput::new(b * l, d);
                        y.run(&fp.streams(x, d, cols(0), cols(d), None), d, &seqs)?;
                        let y = y.finish()?;
                        // SAFETY: every item's sequence wrote its final states.
                        Ok((y, unsafe { fin.assume_written() }))
                    };
                    return match init {
                        Some(s) => with_data(s, "scan start states", |sv| run(Some((sv, s.dim(0)?)))),
                        None => run(None),
                    };
                }
                let run = |init: Option<(&[f32], usize)>| {
                    let lay = Layouts::new(pv, dm);
                    let inp = lay.inputs(x, dbc);
                    let (mut y, mut fin) = (Unfilled::new(b * l * d), Unfilled::new(b * dm.n * d));
                    let carry = Carry { init, fin: Some(fin.ptr()) };
                    let yp = y.ptr();
                    (0..b * dm.chunks())
                        .into_par_iter()
                        .for_each(|t| fwd_dispatch(&inp, dm, false, Task::new(dm, t), yp, carry));
                    // SAFETY: the tasks cover every (batch item, channel chunk); each writes all
                    // of its positions and its final states.
                    unsafe { (y.assume_written(), fin.assume_written()) }
                };
                match init {
                    Some(s) => with_data(s, "scan start states", |sv| Ok(run(Some((sv, s.dim(0)?))))),
                    None => Ok(run(None)),
                }
            })
        })
    })?;
    let dev = xc.device();
    Ok((Tensor::from_vec(y, (b, l, d), dev)?, Tensor::from_vec(fin, (b, dm.n, d), dev)?))
}

/// The per-channel parameters of `[A_log | D | dt_bias]` laid out for the fused kernel.
struct FusedParams {
    a2: Vec<f32>,
    bias: Vec<f32>,
    skip: Vec<f32>,
}

impl FusedParams {
    fn new(params: &[f32], dm: Dims) -> Self {
        Self { a2: fused::decay_log2(params, dm), bias: dt_bias(params, dm), skip: skip_weights(params, dm) }
    }

    /// The kernel's view of x (rows, D), Δ, B/C and the optional gate z.
    fn streams<'a>(
        &'a self,
        x: &'a [f32],
        d: usize,
        dt: fused::Columns<'a>,
        bc: fused::Columns<'a>,
        gate: Option<fused::Columns<'a>>,
    ) -> fused::Streams<'a> {
        let (a2, bias, skip) = (&self.a2[..], &self.bias[..], &self.skip[..]);
        fused::Streams { x: fused::Columns::new(x, d, 0), dt, bc, gate, a2, bias, skip }
    }
}

/// A fused scan's output buffer, filled by phases of sequences ([`fused::scan`]) that together
/// cover every row once.
struct FusedOutput {
    y: Unfilled,
    rows: usize,
    covered: usize,
}

impl FusedOutput {
    fn new(rows: usize, d: usize) -> Self {
        Self { y: Unfilled::new(rows * d), rows, covered: 0 }
    }

    /// Runs the sequences `seqs` (after the phases before, so they may start from states those
    /// wrote). The caller lays every phase's sequences over rows no other sequence has.
    fn run(&mut self, s: &fused::Streams, d: usize, seqs: &[fused::Sequence]) -> Result<()> {
        fused::scan(s, d, seqs, self.y.ptr(), self.rows).map_err(candle_core::Error::msg)?;
        self.covered += seqs.iter().map(|q| q.len).sum::<usize>();
        Ok(())
    }

    fn finish(self) -> Result<Vec<f32>> {
        if self.covered != self.rows {
            bail!("fused scan: sequences of {} rows for {} rows", self.covered, self.rows);
        }
        // SAFETY: the sequences lie over distinct rows (the callers' layouts) and their lengths
        // sum to the rows, so every row was written, each with all D channels.
        Ok(unsafe { self.y.assume_written() })
    }
}

/// The causal selective scan of shared sampling rows laid out as `runs` say, with the mixer's
/// gate applied: y ⊙ SiLU(z) (rows, D), in the fused arithmetic ([`ScanArith::Fused`]).
///
/// * `xc`: (rows, D) convolved input; `dt`: (rows, D) Δ before bias and softplus;
/// * `xdbl`: x_proj's output (rows, dt_rank + 2N), whose last 2N columns are B and C;
/// * `params`: (D, N + 2) `[A_log | D | dt_bias]`; `xz`: in_proj's output (rows, 2D), whose
///   columns D.. are the gate z.
///
/// Returns `None` where the fused kernel does not run these sizes on this CPU; the caller then
/// takes the separate kernels.
pub fn selective_scan_prefix_gated(
    xc: &Tensor,
    dt: &Tensor,
    xdbl: &Tensor,
    params: &Tensor,
    xz: &Tensor,
    runs: PrefixRuns,
) -> Result<Option<Tensor>> {
    let (rows, d) = xc.dims2()?;
    let (d2, p) = params.dims2()?;
    let n = p.saturating_sub(2);
    let (xr, xw) = xdbl.dims2()?;
    let PrefixRuns { clips, prefix, items, rest } = runs;
    if dt.dims() != [rows, d]
        || xz.dims() != [rows, 2 * d]
        || xr != rows
        || d2 != d
        || xw < 2 * n
        || !runs.valid(rows)
    {
        bail!(
            "selective_scan_prefix_gated: xc {:?}, dt {:?}, xdbl {:?}, params {:?}, xz {:?} for {runs:?}",
            xc.dims(),
            dt.dims(),
            xdbl.dims(),
            params.dims(),
            xz.dims()
        );
    }
    if !fused::available(d, n) {
        return Ok(None);
    }
    let dm = Dims { b: items, l: rest, d, n };
    let prefixes = match prefix {
        0 => 0,
        _ => clips,
    };
    let y = with_data(xc, "scan x", |x| {
        with_data(dt, "scan dt", |dtv| {
            with_data(xdbl, "scan B/C", |bc| {
                with_data(xz, "scan gate", |z| {
                    with_data(params, "scan params", |pv| {
                        let fp = FusedParams::new(pv, dm);
                        let streams = fp.streams(
                            x,
                            d,
                            fused::Columns::new(dtv, d, 0),
                            fused::Columns::new(bc, xw, xw - 2 * n),
                            Some(fused::Columns::new(z, 2 * d, d)),
                        );
                        let mut y = FusedOutput::new(rows, d);
                        // The prefixes first, keeping their last states; then the continuations
                        // from them.
                        let mut states = vec![0f32; prefixes * n * d];
                        let sp = SharedMut(states.as_mut_ptr());
                        let past: Vec<fused::Sequence> = (0..prefixes)
                            .map(|c| fused::Sequence {
                                first: c * prefix,
                                len: prefix,
                                init: None,
                                fin: Some(SharedMut(sp.at(c * n * d))),
                            })
                            .collect();
                        y.run(&streams, d, &past)?;
                        let st = &states;
                        let cont: Vec<fused::Sequence> = (0..items)
                            .map(|i| fused::Sequence {
                                first: prefixes * prefix + i * rest,
                                len: rest,
                                init: (prefixes > 0).then(|| &st[(i % clips) * n * d..][..n * d]),
                                fin: None,
                            })
                            .collect();
                        y.run(&streams, d, &cont)?;
                        y.finish()
                    })
                })
            })
        })
    })?;
    Ok(Some(Tensor::from_vec(y, (rows, d), xc.device())?))
}

/// The sizes of a scan: batch items, positions, channels and states.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Dims {
    pub(crate) b: usize,
    pub(crate) l: usize,
    pub(crate) d: usize,
    pub(crate) n: usize,
}

impl Dims {
    fn w(&self) -> usize {
        self.d + 2 * self.n
    }
    fn chunks(&self) -> usize {
        self.d.div_ceil(CHUNK)
    }
    fn pos(&self, step: usize, reverse: bool) -> usize {
        if reverse {
            self.l - 1 - step
        } else {
            step
        }
    }
}

struct Scan {
    dims: Dims,
    reverse: bool,
}

impl Scan {
    #[cfg(feature = "cuda")]
    fn cuda_dims(&self) -> super::cuda::scan::ScanDims {
        let dm = self.dims;
        super::cuda::scan::ScanDims { b: dm.b, l: dm.l, d: dm.d, n: dm.n, reverse: self.reverse }
    }
}

/// A = −exp(A_log), transposed to (N, D) so the kernels vectorise across channels.
fn decay_t(params: &[f32], dm: Dims) -> Vec<f32> {
    let mut a = vec![0f32; dm.n * dm.d];
    a.par_chunks_mut(dm.d.max(1)).enumerate().for_each(|(n, row)| {
        for (d, v) in row.iter_mut().enumerate() {
            *v = -params[d * (dm.n + 2) + n].exp();
        }
    });
    a
}

/// dt_bias as a contiguous (D) vector.
fn dt_bias(params: &[f32], dm: Dims) -> Vec<f32> {
    (0..dm.d).map(|d| params[d * (dm.n + 2) + dm.n + 1]).collect()
}

/// The skip weights D as a contiguous (D) vector.
fn skip_weights(params: &[f32], dm: Dims) -> Vec<f32> {
    (0..dm.d).map(|d| params[d * (dm.n + 2) + dm.n]).collect()
}

/// The per-channel parameters laid out for the kernels.
struct Layouts {
    a_t: Vec<f32>,
    bias: Vec<f32>,
    skip: Vec<f32>,
}

impl Layouts {
    /// A transposed ([`decay_t`]), dt_bias and the skip weights D, each contiguous.
    fn new(params: &[f32], dm: Dims) -> Self {
        Self { a_t: decay_t(params, dm), bias: dt_bias(params, dm), skip: skip_weights(params, dm) }
    }

    /// The kernels' view of x, dtbc and params.
    fn inputs<'a>(&'a self, x: &'a [f32], dbc: &'a [f32]) -> Inputs<'a> {
        Inputs { x, dbc, a_t: &self.a_t, bias: &self.bias, skip: &self.skip }
    }
}

struct Inputs<'a> {
    x: &'a [f32],
    dbc: &'a [f32],
    /// A = −exp(A_log), (N, D).
    a_t: &'a [f32],
    /// dt_bias, (D).
    bias: &'a [f32],
    /// D, (D).
    skip: &'a [f32],
}

/// The (batch item, channel chunk) a task owns, with row accessors.
#[derive(Clone, Copy)]
struct Task {
    b: usize,
    d0: usize,
    d1: usize,
}

impl Task {
    fn new(dm: Dims, t: usize) -> Self {
        let (b, c) = (t / dm.chunks(), t % dm.chunks());
        let d0 = c * CHUNK;
        Self { b, d0, d1: (d0 + CHUNK).min(dm.d) }
    }
    fn width(&self) -> usize {
        self.d1 - self.d0
    }
}

/// States carried into and out of a forward scan, laid out (batch item, N, D).
#[derive(Clone, Copy, Default)]
struct Carry<'a> {
    /// Start states of `.1` items; batch item b starts from state b mod `.1` (zeros if none).
    init: Option<(&'a [f32], usize)>,
    /// Where to write every batch item's state after its last position.
    fin: Option<SharedMut>,
}

/// Forward of one task. The state is laid out (N, chunk) so that every update runs across
/// channels: h[n][d] ← exp(Δ_d·A[n][d])·h[n][d] + Δ_d·x_d·B[n], y_d += C[n]·h[n][d].
#[inline(always)]
fn forward_task(inp: &Inputs, dm: Dims, rev: bool, task: Task, y: SharedMut, carry: Carry) {
    let (n, w, cw) = (dm.n, dm.w(), task.width());
    let (d0, d1) = (task.d0, task.d1);
    let mut h = vec![0f32; n * cw];
    if let Some((s, items)) = carry.init {
        let sb = task.b % items;
        for k in 0..n {
            h[k * cw..(k + 1) * cw].copy_from_slice(&s[(sb * n + k) * dm.d + d0..][..cw]);
        }
    }
    let mut delta = vec![0f32; cw];
    let mut dx = vec![0f32; cw];
    let mut acc = vec![0f32; cw];
    for step in 0..dm.l {
        let l = dm.pos(step, rev);
        let row = task.b * dm.l + l;
        let xr = &inp.x[row * dm.d + d0..row * dm.d + d1];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let (bl, cl) = (&dr[dm.d..dm.d + n], &dr[dm.d + n..w]);
        softplus_into(&dr[d0..d1], &inp.bias[d0..d1], &mut delta);
        let sk = &inp.skip[d0..d1];
        // Equal lengths up front, so that the loop runs without bounds checks (vectorised).
        {
            let (sk, xr, dl, dx, acc) = (&sk[..cw], &xr[..cw], &delta[..cw], &mut dx[..cw], &mut acc[..cw]);
            for i in 0..cw {
                dx[i] = dl[i] * xr[i];
                // Eqn (mdss2): the skip term D·x.
                acc[i] = sk[i] * xr[i];
            }
        }
        for k in 0..n {
            let ak = &inp.a_t[k * dm.d + d0..k * dm.d + d1];
            state_row(&mut h[k * cw..(k + 1) * cw], &mut acc, &delta, &dx, ak, bl[k], cl[k]);
        }
        for (i, v) in acc.iter().enumerate() {
            unsafe { y.write(row * dm.d + d0 + i, *v) };
        }
    }
    if let Some(f) = carry.fin {
        for k in 0..n {
            for i in 0..cw {
                unsafe { f.write((task.b * n + k) * dm.d + d0 + i, h[k * cw + i]) };
            }
        }
    }
}

/// One state row across channels. Eqn (mamba_ori1 / mdss1): h = Ā h + B̄ x with
/// Ā = exp(ΔA), B̄x = ΔBx; then y += C h. Separate `&mut` arguments let LLVM vectorise it.
#[inline(always)]
fn state_row(h: &mut [f32], acc: &mut [f32], delta: &[f32], dx: &[f32], a: &[f32], bk: f32, ck: f32) {
    for ((((h, acc), &dl), &dx), &a) in h.iter_mut().zip(acc.iter_mut()).zip(delta).zip(dx).zip(a) {
        *h = exp(dl * a) * *h + dx * bk;
        *acc += ck * *h;
    }
}

/// What the adjoint of one task needs per step: Δ and Δ·x (L, chunk), and the state h and the
/// decay exp(Δ·A) (L, N, chunk).
struct History {
    delta: Vec<f32>,
    dx: Vec<f32>,
    h: Vec<f32>,
    decay: Vec<f32>,
    /// The adjoint's sixteen lanes of every ∂B and ∂C term, (L, 2N, 16) ([`lanes16`], or the
    /// AVX-512 row that sums them in registers).
    lanes: Vec<f32>,
}

impl History {
    const fn new() -> Self {
        Self { delta: Vec::new(), dx: Vec::new(), h: Vec::new(), decay: Vec::new(), lanes: Vec::new() }
    }

    /// Sizes the buffers to `per_step` values of Δ and Δ·x and `states` of h and exp(ΔA),
    /// keeping what they hold (zero only where they grow).
    fn fit(&mut self, per_step: usize, states: usize) {
        self.delta.resize(per_step, 0.0);
        self.dx.resize(per_step, 0.0);
        self.h.resize(states, 0.0);
        self.decay.resize(states, 0.0);
    }
}

thread_local! {
    /// Each thread's [`History`] buffers, reused from task to task (no allocation or zero-fill
    /// per task).
    static HISTORY: std::cell::RefCell<History> = const { std::cell::RefCell::new(History::new()) };
}

/// The forward recurrence of one task again, for the backward pass: the states without the
/// output y, keeping the [`History`].
#[inline(always)]
fn recompute_task(inp: &Inputs, dm: Dims, rev: bool, task: Task, hs: &mut History) {
    let (n, w, cw) = (dm.n, dm.w(), task.width());
    let (d0, d1, sw) = (task.d0, task.d1, n * cw);
    // Every value of the history is written below before it is read: the buffers are reused
    // from the thread's previous task as they are.
    hs.fit(dm.l * cw, dm.l * sw);
    let mut h = vec![0f32; sw];
    for step in 0..dm.l {
        let l = dm.pos(step, rev);
        let row = task.b * dm.l + l;
        let xr = &inp.x[row * dm.d + d0..row * dm.d + d1];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let delta = &mut hs.delta[step * cw..(step + 1) * cw];
        softplus_into(&dr[d0..d1], &inp.bias[d0..d1], delta);
        let dx = &mut hs.dx[step * cw..(step + 1) * cw];
        for ((o, &dl), &x) in dx.iter_mut().zip(delta.iter()).zip(xr) {
            *o = dl * x;
        }
        let (hrow, arow) = (&mut hs.h[step * sw..(step + 1) * sw], &mut hs.decay[step * sw..(step + 1) * sw]);
        for k in 0..n {
            let ak = &inp.a_t[k * dm.d + d0..k * dm.d + d1];
            let r = k * cw..(k + 1) * cw;
            let bk = dr[dm.d + k];
            let it = h[r.clone()].iter_mut().zip(&mut hrow[r.clone()]).zip(&mut arow[r]);
            for ((((h, ho), ao), &dl), (&dx, &a)) in it.zip(delta.iter()).zip(dx.iter().zip(ak)) {
                let ab = exp(dl * a);
                *h = ab * *h + dx * bk;
                *ho = *h;
                *ao = ab;
            }
        }
    }
}

/// One adjoint row across channels (see [`backward_task`]), with ĥ the adjoint state of row k:
/// ĥ += gy·C_k; ∂C_k += gy·h; q = ĥ·h_prev·exp(ΔA) = ∂L/∂(ΔA); ∂Δ += q·A; ∂A_log ∝ q·Δ;
/// ∂B_k += ĥ·Δx; Σ_k ĥ·B_k (for ∂x and ∂Δ); ĥ ← ĥ·exp(ΔA). The per-channel terms of ∂C_k and
/// ∂B_k go to `tc` and `tb`, summed by the caller.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn adjoint_row(
    gh: &mut [f32],
    gqd: &mut [f32],
    gdelta: &mut [f32],
    ghb: &mut [f32],
    (tc, tb): (&mut [f32], &mut [f32]),
    (gy, hc, hp, ab): (&[f32], &[f32], &[f32], &[f32]),
    (delta, dx, a): (&[f32], &[f32], &[f32]),
    (bk, ck): (f32, f32),
) {
    let m = gh.len();
    let (gqd, gdelta, ghb, tc, tb) =
        (&mut gqd[..m], &mut gdelta[..m], &mut ghb[..m], &mut tc[..m], &mut tb[..m]);
    let (gy, hc, hp, ab, delta, dx, a) =
        (&gy[..m], &hc[..m], &hp[..m], &ab[..m], &delta[..m], &dx[..m], &a[..m]);
    for i in 0..m {
        let g = gh[i] + gy[i] * ck;
        tc[i] = gy[i] * hc[i];
        let q = g * hp[i] * ab[i];
        gdelta[i] += q * a[i];
        gqd[i] += q * delta[i];
        tb[i] = g * dx[i];
        ghb[i] += g * bk;
        gh[i] = g * ab[i];
    }
}

/// The sixteen lane sums of `v` (element i into lane i mod 16, in order), into `lanes`; their
/// sum in lane order ([`lane_total`]) is the vector's sum. Kept apart so that a task can take
/// the lanes of many vectors first and add each up later, with independent additions in flight
/// instead of one chain of sixteen after every vector.
#[inline(always)]
fn lanes16(v: &[f32], lanes: &mut [f32]) {
    let lanes: &mut [f32; 16] = lanes.try_into().expect("sixteen lanes");
    *lanes = [0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        for j in 0..16 {
            lanes[j] += c[j];
        }
    }
    for (l, x) in lanes.iter_mut().zip(chunks.remainder()) {
        *l += x;
    }
}

/// The sum of sixteen lanes in lane order.
#[inline(always)]
fn lane_total(lanes: &[f32]) -> f32 {
    lanes.iter().sum()
}

struct Grads {
    gx: SharedMut,
    gdbc: SharedMut,
    /// Per task: (L, 2N) partial sums of the B and C gradients over the task's channels.
    gbc_part: SharedMut,
    /// Per batch item: (D, N + 2) partial sums of the parameter gradients.
    gp_part: SharedMut,
}

/// Backward of one task: recompute the states, then run the adjoint recurrence in reverse,
/// vectorised across channels like the forward pass.
#[inline(always)]
fn backward_task(inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, task: Task, g: &Grads, hs: &mut History) {
    let (n, w, cw) = (dm.n, dm.w(), task.width());
    let (d0, d1) = (task.d0, task.d1);
    let sw = n * cw;
    recompute_task(inp, dm, rev, task, hs);
    let zeros = vec![0f32; sw];
    let mut gh = vec![0f32; sw];
    let mut gbc = vec![0f32; dm.l * 2 * n];
    // The lanes of every term vector of ∂B and ∂C, added up once the recurrence is done. Every
    // step sets all its lanes (`lanes16` or `adjoint::row` overwrite them) before they are read,
    // so the thread's buffer is reused as it is, without a zero-fill per task.
    hs.lanes.resize(dm.l * 2 * n * 16, 0.0);
    // Σ_l q·Δ per (N, chunk); times A at the end gives ∂A_log (∂A/∂A_log = A).
    let mut gqd = vec![0f32; sw];
    let (mut gd, mut gbias) = (vec![0f32; cw], vec![0f32; cw]);
    let (mut gdelta, mut ghb) = (vec![0f32; cw], vec![0f32; cw]);
    let (mut tc, mut tb) = (vec![0f32; cw], vec![0f32; cw]);
    let (mut gx_row, mut gdt_row) = (vec![0f32; cw], vec![0f32; cw]);
    // Rows in AVX-512 or AVX2 registers where the CPU has them (the same bits as the portable
    // rows).
    #[cfg(target_arch = "x86_64")]
    let wide = adjoint::available();
    for step in (0..dm.l).rev() {
        let l = dm.pos(step, rev);
        let row = task.b * dm.l + l;
        let xr = &inp.x[row * dm.d + d0..row * dm.d + d1];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let gyr = &gy[row * dm.d + d0..row * dm.d + d1];
        let (bl, cl) = (&dr[dm.d..dm.d + n], &dr[dm.d + n..w]);
        let hcur = &hs.h[step * sw..(step + 1) * sw];
        let hprev = if step > 0 { &hs.h[(step - 1) * sw..step * sw] } else { &zeros[..] };
        let decay = &hs.decay[step * sw..(step + 1) * sw];
        let (delta, dx) = (&hs.delta[step * cw..(step + 1) * cw], &hs.dx[step * cw..(step + 1) * cw]);
        gdelta.fill(0.0);
        ghb.fill(0.0);
        let (lb, lc) = hs.lanes[l * 2 * n * 16..(l + 1) * 2 * n * 16].split_at_mut(n * 16);
        for k in 0..n {
            let r = k * cw..(k + 1) * cw;
            let ak = &inp.a_t[k * dm.d + d0..k * dm.d + d1];
            #[cfg(target_arch = "x86_64")]
            if let Some(regs) = wide {
                let row = adjoint::Row {
                    gh: &mut gh[r.clone()],
                    gqd: &mut gqd[r.clone()],
                    gdelta: &mut gdelta,
                    ghb: &mut ghb,
                    gy: gyr,
                    hc: &hcur[r.clone()],
                    hp: &hprev[r.clone()],
                    ab: &decay[r],
                    delta,
                    dx,
                    a: ak,
                };
                let (lck, lbk) = (&mut lc[k * 16..(k + 1) * 16], &mut lb[k * 16..(k + 1) * 16]);
                // SAFETY: `available` found these registers on this CPU.
                unsafe { adjoint::row(regs, row, (bl[k], cl[k]), lck, lbk) };
                continue;
            }
            adjoint_row(
                &mut gh[r.clone()],
                &mut gqd[r.clone()],
                &mut gdelta,
                &mut ghb,
                (&mut tc, &mut tb),
                (gyr, &hcur[r.clone()], &hprev[r.clone()], &decay[r]),
                (delta, dx, ak),
                (bl[k], cl[k]),
            );
            lanes16(&tc, &mut lc[k * 16..(k + 1) * 16]);
            lanes16(&tb, &mut lb[k * 16..(k + 1) * 16]);
        }
        let (skip, bias, dtr) = (&inp.skip[d0..d1], &inp.bias[d0..d1], &dr[d0..d1]);
        channel_terms(
            (&mut gd, &mut gbias, &mut gx_row, &mut gdt_row),
            (&gdelta, &ghb, xr, gyr, delta),
            (skip, bias, dtr),
        );
        // SAFETY: row `row`, channels d0..d1 of ∂x and of ∂Δ belong to this task alone.
        unsafe {
            std::ptr::copy_nonoverlapping(gx_row.as_ptr(), g.gx.at(row * dm.d + d0), cw);
            std::ptr::copy_nonoverlapping(gdt_row.as_ptr(), g.gdbc.at(row * w + d0), cw);
        }
    }
    for (g, l) in gbc.iter_mut().zip(hs.lanes.chunks_exact(16)) {
        *g += lane_total(l);
    }
    let t = task.b * dm.chunks() + d0 / CHUNK;
    unsafe {
        for (j, v) in gbc.iter().enumerate() {
            g.gbc_part.write(t * gbc.len() + j, *v);
        }
        for i in 0..cw {
            let base = task.b * dm.d * (n + 2) + (d0 + i) * (n + 2);
            for k in 0..n {
                g.gp_part.write(base + k, gqd[k * cw + i] * inp.a_t[k * dm.d + d0 + i]);
            }
            g.gp_part.write(base + n, gd[i]);
            g.gp_part.write(base + n + 1, gbias[i]);
        }
    }
}

/// The per-channel terms of one step of [`backward_task`]: ∂Δ (through softplus) also collects
/// Σ_k ĥ_k·B_k·x from the input term Δ·B·x; ∂D += gy·x; ∂dt_bias += ∂dt; ∂x = gy·D + Σ_k ĥ_k·B_k·Δ.
#[inline(always)]
#[allow(clippy::type_complexity)]
fn channel_terms(
    (gd, gbias, gx, gdt): (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
    (gdelta, ghb, xr, gyr, delta): (&[f32], &[f32], &[f32], &[f32], &[f32]),
    (skip, bias, dtr): (&[f32], &[f32], &[f32]),
) {
    // σ(dt + bias) first, in a loop of its own (vectorised), into ∂dt's row.
    for ((o, &dt), &bs) in gdt.iter_mut().zip(dtr).zip(bias) {
        *o = sigmoid(dt + bs);
    }
    let outs = gd.iter_mut().zip(gbias.iter_mut()).zip(gx.iter_mut().zip(gdt.iter_mut()));
    let ins = gdelta.iter().zip(ghb).zip(xr.iter().zip(gyr)).zip(delta.iter().zip(skip));
    for (((gd, gbias), (gx, gdt)), (((&gdl, &ghb), (&x, &gy)), (&dl, &sk))) in outs.zip(ins) {
        let g = (gdl + ghb * x) * *gdt;
        *gd += gy * x;
        *gbias += g;
        *gx = gy * sk + ghb * dl;
        *gdt = g;
    }
}

multiversion!(fn fwd_dispatch = forward_task(inp: &Inputs, dm: Dims, rev: bool, task: Task, y: SharedMut, carry: Carry));
multiversion!(fn bwd_dispatch = backward_task(inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, task: Task, g: &Grads, hs: &mut History));

/// The fused selective scan of [`selective_scan`] on slices: y (B·L·D) from x (B·L·D), dtbc
/// (B·L·(D + 2N)) and params (D·(N + 2)).
pub(crate) fn scan_rows(x: &[f32], dbc: &[f32], params: &[f32], dm: Dims, reverse: bool) -> Vec<f32> {
    let lay = Layouts::new(params, dm);
    let inp = lay.inputs(x, dbc);
    let mut y = Unfilled::new(dm.b * dm.l * dm.d);
    let yp = y.ptr();
    (0..dm.b * dm.chunks())
        .into_par_iter()
        .for_each(|t| fwd_dispatch(&inp, dm, reverse, Task::new(dm, t), yp, Carry::default()));
    // SAFETY: the tasks cover every (batch item, channel chunk) and write each position.
    unsafe { y.assume_written() }
}

/// The backward of [`scan_rows`] from the output gradient `gy`: (∂x, ∂dtbc, ∂params), the
/// partial sums over channel chunks and batch items reduced in a fixed order.
pub(crate) fn scan_rows_backward(
    x: &[f32],
    dbc: &[f32],
    pr: &[f32],
    gy: &[f32],
    dm: Dims,
    reverse: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (n, w) = (dm.n, dm.w());
    // Every value of these buffers is written below: by the tasks, and the B/C columns of
    // `gdbc` by the reduction after them.
    let mut gx = Unfilled::new(dm.b * dm.l * dm.d);
    let mut gdbc = Unfilled::new(dm.b * dm.l * w);
    let tasks = dm.b * dm.chunks();
    let mut gbc_part = Unfilled::new(tasks * dm.l * 2 * n);
    let mut gp_part = Unfilled::new(dm.b * dm.d * (n + 2));
    let g = Grads { gx: gx.ptr(), gdbc: gdbc.ptr(), gbc_part: gbc_part.ptr(), gp_part: gp_part.ptr() };
    let lay = Layouts::new(pr, dm);
    let inp = lay.inputs(x, dbc);
    (0..tasks).into_par_iter().for_each(|t| {
        let task = Task::new(dm, t);
        HISTORY.with(|cell| match cell.try_borrow_mut() {
            Ok(mut hs) => bwd_dispatch(&inp, gy, dm, reverse, task, &g, &mut hs),
            // Re-entered on this thread (a task waiting inside another): buffers of its own.
            Err(_) => bwd_dispatch(&inp, gy, dm, reverse, task, &g, &mut History::new()),
        })
    });
    // SAFETY: see above; the tasks wrote gx, the Δ columns of gdbc and both partial buffers.
    let (gx, gbc_part, gp_part) =
        unsafe { (gx.assume_written(), gbc_part.assume_written(), gp_part.assume_written()) };
    let gdbc_ptr = gdbc.ptr();
    // B and C gradients: sum the channel chunks of each (b, l) in a fixed order.
    let per_b = dm.chunks() * dm.l * 2 * n;
    for b in 0..dm.b {
        let s = reduce_partials(&gbc_part[b * per_b..(b + 1) * per_b], dm.l * 2 * n);
        for l in 0..dm.l {
            let row = b * dm.l + l;
            for (j, v) in s[l * 2 * n..(l + 1) * 2 * n].iter().enumerate() {
                unsafe { gdbc_ptr.write(row * w + dm.d + j, *v) };
            }
        }
    }
    // SAFETY: the Δ columns came from the tasks, the B/C columns from the loop above.
    let gdbc = unsafe { gdbc.assume_written() };
    let gp = reduce_partials(&gp_part, dm.d * (n + 2));
    (gx, gdbc, gp)
}

impl CustomOp3 for Scan {
    fn name(&self) -> &'static str {
        "madiff-selective-scan"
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
        let dm = self.dims;
        let (x, dbc) = (slice(s1, l1, "scan x")?, slice(s2, l2, "scan dtbc")?);
        let y = scan_rows(x, dbc, slice(s3, l3, "scan params")?, dm, self.reverse);
        Ok((CpuStorage::F32(y), Shape::from((dm.b, dm.l, dm.d))))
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
        super::cuda::scan::forward(self.cuda_dims(), s1, l1, s2, l2, s3, l3)
    }

    fn bwd(
        &self,
        xc: &Tensor,
        dtbc: &Tensor,
        params: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        #[cfg(feature = "cuda")]
        if xc.device().is_cuda() {
            let (gx, gdbc, gp) = super::cuda::scan::backward(self.cuda_dims(), xc, dtbc, params, grad)?;
            return Ok((Some(gx), Some(gdbc), Some(gp)));
        }
        let dm = self.dims;
        let (gx, gdbc, gp) = with_data(xc, "scan x", |x| {
            with_data(dtbc, "scan dtbc", |dbc| {
                with_data(params, "scan params", |pr| {
                    with_data(grad, "scan grad", |gy| {
                        Ok(scan_rows_backward(x, dbc, pr, gy, dm, self.reverse))
                    })
                })
            })
        })?;
        let n = dm.n;
        let w = dm.w();
        let dev = xc.device();
        Ok((
            Some(Tensor::from_vec(gx, (dm.b, dm.l, dm.d), dev)?),
            Some(Tensor::from_vec(gdbc, (dm.b, dm.l, w), dev)?),
            Some(Tensor::from_vec(gp, (dm.d, n + 2), dev)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u64) -> Vec<f32> {
        crate::testing::randn(&[n], seed).to_vec1::<f32>().unwrap()
    }

    /// The adjoint rows in AVX-512 and AVX2 registers (those this CPU has) give the bits of the
    /// portable row and its lane sums, for full blocks of sixteen channels and for the rest.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn wide_adjoint_rows_match_the_portable_one_bit_for_bit() {
        let regs = match adjoint::available() {
            Some(adjoint::Regs::Avx512) => vec![adjoint::Regs::Avx512, adjoint::Regs::Avx2],
            Some(adjoint::Regs::Avx2) => vec![adjoint::Regs::Avx2],
            None => return,
        };
        for (m, regs) in
            [1, 5, 15, 16, 17, 31, 48, 64, 70].into_iter().flat_map(|m| regs.iter().map(move |&r| (m, r)))
        {
            let s = m as u64 * 20;
            let ins: Vec<Vec<f32>> = (0..7).map(|j| values(m, s + j)).collect();
            let (gy, hc, hp, ab, delta, dx, a) =
                (&ins[0], &ins[1], &ins[2], &ins[3], &ins[4], &ins[5], &ins[6]);
            let state: Vec<Vec<f32>> = (7..11).map(|j| values(m, s + j)).collect();
            let (bk, ck) = (0.37, -1.25);
            let mut p = state.clone();
            let (mut tc, mut tb) = (vec![0f32; m], vec![0f32; m]);
            let (mut lc, mut lb) = ([0f32; 16], [0f32; 16]);
            {
                let [gh, gqd, gdelta, ghb] = &mut p[..] else { unreachable!() };
                adjoint_row(
                    gh,
                    gqd,
                    gdelta,
                    ghb,
                    (&mut tc, &mut tb),
                    (gy, hc, hp, ab),
                    (delta, dx, a),
                    (bk, ck),
                );
            }
            lanes16(&tc, &mut lc);
            lanes16(&tb, &mut lb);
            let mut w = state.clone();
            let (mut wc, mut wb) = ([9f32; 16], [9f32; 16]);
            {
                let [gh, gqd, gdelta, ghb] = &mut w[..] else { unreachable!() };
                let row = adjoint::Row { gh, gqd, gdelta, ghb, gy, hc, hp, ab, delta, dx, a };
                // SAFETY: `available` found these registers or wider ones.
                unsafe { adjoint::row(regs, row, (bk, ck), &mut wc, &mut wb) };
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for (x, y) in p.iter().zip(&w) {
                assert_eq!(bits(x), bits(y), "{regs:?}, m = {m}");
            }
            assert_eq!(bits(&lc), bits(&wc), "{regs:?}: ∂C lanes, m = {m}");
            assert_eq!(bits(&lb), bits(&wb), "{regs:?}: ∂B lanes, m = {m}");
        }
    }
}
