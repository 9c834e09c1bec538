//! The selective scan of Mamba (S6) with MADiff's motion-driven inputs, fused with softplus(Δ).
//!
//! Per batch item b, channel d and state n (Eq. mamba_ori / mdss1 of the paper):
//! Δ_l = softplus(dt_l + dt_bias), h_l = exp(Δ_l·A)⊙h_{l−1} + Δ_l·B_l·x_l,
//! y_l = C_l·h_l + D·x_l, with A = −exp(A_log). The state lives in a per-task buffer; the
//! backward pass recomputes it chunk by chunk, so no B×L×D×N tensor is ever allocated.

use super::kernel::{exp, reduce_partials, sigmoid, slice, softplus_into, with_data, SharedMut};
use candle_core::{bail, CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Channels per parallel task: small enough that a task's state history stays in cache.
const CHUNK: usize = 64;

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

#[derive(Clone, Copy, Debug)]
struct Dims {
    b: usize,
    l: usize,
    d: usize,
    n: usize,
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
    for d in 0..dm.d {
        for n in 0..dm.n {
            a[n * dm.d + d] = -params[d * (dm.n + 2) + n].exp();
        }
    }
    a
}

/// dt_bias as a contiguous (D) vector.
fn dt_bias(params: &[f32], dm: Dims) -> Vec<f32> {
    (0..dm.d).map(|d| params[d * (dm.n + 2) + dm.n + 1]).collect()
}

struct Inputs<'a> {
    x: &'a [f32],
    dbc: &'a [f32],
    params: &'a [f32],
    /// A = −exp(A_log), (N, D).
    a_t: &'a [f32],
    /// dt_bias, (D).
    bias: &'a [f32],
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

/// Forward of one task. The state is laid out (N, chunk) so that every update runs across
/// channels: h[n][d] ← exp(Δ_d·A[n][d])·h[n][d] + Δ_d·x_d·B[n], y_d += C[n]·h[n][d].
/// With `hist`, the state after every step is recorded (backward's recomputation).
#[inline(always)]
fn forward_task(inp: &Inputs, dm: Dims, rev: bool, task: Task, y: SharedMut, mut hist: Option<&mut [f32]>) {
    let (n, w, cw) = (dm.n, dm.w(), task.width());
    let (d0, d1) = (task.d0, task.d1);
    let mut h = vec![0f32; n * cw];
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
        for i in 0..cw {
            dx[i] = delta[i] * xr[i];
            // Eqn (mdss2): the skip term D·x.
            acc[i] = inp.params[(d0 + i) * (n + 2) + n] * xr[i];
        }
        for k in 0..n {
            let ak = &inp.a_t[k * dm.d + d0..k * dm.d + d1];
            state_row(&mut h[k * cw..(k + 1) * cw], &mut acc, &delta, &dx, ak, bl[k], cl[k]);
        }
        if !y.0.is_null() {
            for (i, v) in acc.iter().enumerate() {
                unsafe { y.write(row * dm.d + d0 + i, *v) };
            }
        }
        if let Some(hist) = hist.as_deref_mut() {
            hist[step * h.len()..(step + 1) * h.len()].copy_from_slice(&h);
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

/// One adjoint row across channels (see [`backward_task`]). The per-channel terms of ∂L/∂C[k]
/// and ∂L/∂B[k] go to `tc` and `tb`, summed by the caller.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn adjoint_row(
    gh: &mut [f32],
    ga_log: &mut [f32],
    gdelta: &mut [f32],
    gxs: &mut [f32],
    (tc, tb): (&mut [f32], &mut [f32]),
    (gy, hc, hp): (&[f32], &[f32], &[f32]),
    (delta, x, a): (&[f32], &[f32], &[f32]),
    (bk, ck): (f32, f32),
) {
    let out = gh
        .iter_mut()
        .zip(ga_log.iter_mut())
        .zip(gdelta.iter_mut())
        .zip(gxs.iter_mut())
        .zip(tc.iter_mut())
        .zip(tb.iter_mut());
    let inp = gy.iter().zip(hc).zip(hp).zip(delta).zip(x).zip(a);
    for ((((((gh, gal), gdl), gx), tc), tb), (((((&gy, &hc), &hp), &dl), &x), &a)) in out.zip(inp) {
        *gh += gy * ck;
        *tc = gy * hc;
        let ab = exp(dl * a);
        let ga = *gh * hp * ab; // ∂L/∂(ΔA)
        *gdl += ga * a + *gh * bk * x;
        *gal += ga * dl * a; // ∂A/∂A_log = A
        *tb = *gh * dl * x;
        *gx += *gh * bk;
        *gh *= ab;
    }
}

/// Sum with sixteen independent lanes (vectorises without reassociation flags).
#[inline(always)]
fn sum16(v: &[f32]) -> f32 {
    let mut lanes = [0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        for j in 0..16 {
            lanes[j] += c[j];
        }
    }
    for (l, x) in lanes.iter_mut().zip(chunks.remainder()) {
        *l += x;
    }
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
fn backward_task(inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, task: Task, g: &Grads) {
    let (n, w, cw) = (dm.n, dm.w(), task.width());
    let (d0, d1) = (task.d0, task.d1);
    let sw = n * cw;
    let mut hist = vec![0f32; dm.l * sw];
    forward_task(inp, dm, rev, task, SharedMut(std::ptr::null_mut()), Some(&mut hist));
    let zeros = vec![0f32; sw];
    let mut gh = vec![0f32; sw];
    let mut gbc = vec![0f32; dm.l * 2 * n];
    let mut ga_log = vec![0f32; sw]; // (N, chunk)
    let (mut gd, mut gbias) = (vec![0f32; cw], vec![0f32; cw]);
    let mut delta = vec![0f32; cw];
    let (mut gdelta, mut gxs) = (vec![0f32; cw], vec![0f32; cw]);
    let (mut tc, mut tb) = (vec![0f32; cw], vec![0f32; cw]);
    for step in (0..dm.l).rev() {
        let l = dm.pos(step, rev);
        let row = task.b * dm.l + l;
        let xr = &inp.x[row * dm.d + d0..row * dm.d + d1];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let gyr = &gy[row * dm.d + d0..row * dm.d + d1];
        let (bl, cl) = (&dr[dm.d..dm.d + n], &dr[dm.d + n..w]);
        let hcur = &hist[step * sw..(step + 1) * sw];
        let hprev = if step > 0 { &hist[(step - 1) * sw..step * sw] } else { &zeros[..] };
        softplus_into(&dr[d0..d1], &inp.bias[d0..d1], &mut delta);
        gdelta.fill(0.0);
        gxs.fill(0.0);
        let (gbl, gcl) = gbc[l * 2 * n..(l + 1) * 2 * n].split_at_mut(n);
        for k in 0..n {
            let r = k * cw..(k + 1) * cw;
            let ak = &inp.a_t[k * dm.d + d0..k * dm.d + d1];
            adjoint_row(
                &mut gh[r.clone()],
                &mut ga_log[r.clone()],
                &mut gdelta,
                &mut gxs,
                (&mut tc, &mut tb),
                (gyr, &hcur[r.clone()], &hprev[r]),
                (&delta, xr, ak),
                (bl[k], cl[k]),
            );
            gcl[k] += sum16(&tc);
            gbl[k] += sum16(&tb);
        }
        for i in 0..cw {
            let d = d0 + i;
            let gdt = gdelta[i] * sigmoid(dr[d] + inp.bias[d]);
            gd[i] += gyr[i] * xr[i];
            gbias[i] += gdt;
            unsafe {
                g.gx.write(row * dm.d + d, gyr[i] * inp.params[d * (n + 2) + n] + gxs[i] * delta[i]);
                g.gdbc.write(row * w + d, gdt);
            }
        }
    }
    let t = task.b * dm.chunks() + d0 / CHUNK;
    unsafe {
        for (j, v) in gbc.iter().enumerate() {
            g.gbc_part.write(t * gbc.len() + j, *v);
        }
        for i in 0..cw {
            let base = task.b * dm.d * (n + 2) + (d0 + i) * (n + 2);
            for k in 0..n {
                g.gp_part.write(base + k, ga_log[k * cw + i]);
            }
            g.gp_part.write(base + n, gd[i]);
            g.gp_part.write(base + n + 1, gbias[i]);
        }
    }
}

macro_rules! multiversion {
    ($name:ident, $generic:ident, ($($arg:ident : $ty:ty),*)) => {
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn wide($($arg: $ty),*) { $generic($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn mid($($arg: $ty),*) { $generic($($arg),*) }
                if is_x86_feature_detected!("avx512f") {
                    return unsafe { wide($($arg),*) };
                }
                if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                    return unsafe { mid($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}

#[inline(always)]
fn fwd_generic(inp: &Inputs, dm: Dims, rev: bool, task: Task, y: SharedMut) {
    forward_task(inp, dm, rev, task, y, None)
}
multiversion!(fwd_dispatch, fwd_generic, (inp: &Inputs, dm: Dims, rev: bool, task: Task, y: SharedMut));
multiversion!(bwd_dispatch, backward_task, (inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, task: Task, g: &Grads));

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
        let params = slice(s3, l3, "scan params")?;
        let (a, bias) = (decay_t(params, dm), dt_bias(params, dm));
        let inp = Inputs {
            x: slice(s1, l1, "scan x")?,
            dbc: slice(s2, l2, "scan dtbc")?,
            params,
            a_t: &a,
            bias: &bias,
        };
        let mut y = vec![0f32; dm.b * dm.l * dm.d];
        let yp = SharedMut(y.as_mut_ptr());
        (0..dm.b * dm.chunks())
            .into_par_iter()
            .for_each(|t| fwd_dispatch(&inp, dm, self.reverse, Task::new(dm, t), yp));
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
        let (n, w) = (dm.n, dm.w());
        let mut gx = vec![0f32; dm.b * dm.l * dm.d];
        let mut gdbc = vec![0f32; dm.b * dm.l * w];
        let tasks = dm.b * dm.chunks();
        let mut gbc_part = vec![0f32; tasks * dm.l * 2 * n];
        let mut gp_part = vec![0f32; dm.b * dm.d * (n + 2)];
        let g = Grads {
            gx: SharedMut(gx.as_mut_ptr()),
            gdbc: SharedMut(gdbc.as_mut_ptr()),
            gbc_part: SharedMut(gbc_part.as_mut_ptr()),
            gp_part: SharedMut(gp_part.as_mut_ptr()),
        };
        with_data(xc, "scan x", |x| {
            with_data(dtbc, "scan dtbc", |dbc| {
                with_data(params, "scan params", |pr| {
                    with_data(grad, "scan grad", |gy| {
                        let (a, bias) = (decay_t(pr, dm), dt_bias(pr, dm));
                        let inp = Inputs { x, dbc, params: pr, a_t: &a, bias: &bias };
                        (0..tasks)
                            .into_par_iter()
                            .for_each(|t| bwd_dispatch(&inp, gy, dm, self.reverse, Task::new(dm, t), &g));
                        Ok(())
                    })
                })
            })
        })?;
        // B and C gradients: sum the channel chunks of each (b, l) in a fixed order.
        let per_b = dm.chunks() * dm.l * 2 * n;
        for b in 0..dm.b {
            let s = reduce_partials(&gbc_part[b * per_b..(b + 1) * per_b], dm.l * 2 * n);
            for l in 0..dm.l {
                let row = b * dm.l + l;
                gdbc[row * w + dm.d..(row + 1) * w].copy_from_slice(&s[l * 2 * n..(l + 1) * 2 * n]);
            }
        }
        let gp = reduce_partials(&gp_part, dm.d * (n + 2));
        let dev = xc.device();
        Ok((
            Some(Tensor::from_vec(gx, (dm.b, dm.l, dm.d), dev)?),
            Some(Tensor::from_vec(gdbc, (dm.b, dm.l, w), dev)?),
            Some(Tensor::from_vec(gp, (dm.d, n + 2), dev)?),
        ))
    }
}
