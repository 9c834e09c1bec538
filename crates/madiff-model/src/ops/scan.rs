//! The selective scan of Mamba (S6) with MADiff's motion-driven inputs, fused with softplus(Δ).
//!
//! Per batch item b, channel d and state n (Eq. mamba_ori / mdss1 of the paper):
//! Δ_l = softplus(dt_l + dt_bias), h_l = exp(Δ_l·A)⊙h_{l−1} + Δ_l·B_l·x_l,
//! y_l = C_l·h_l + D·x_l, with A = −exp(A_log). The state lives in a per-task buffer; the
//! backward pass recomputes it chunk by chunk, so no B×L×D×N tensor is ever allocated.

use super::kernel::{dot, exp, reduce_partials, sigmoid, slice, softplus, with_data, SharedMut};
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
pub fn selective_scan(
    xc: &Tensor,
    dtbc: &Tensor,
    params: &Tensor,
    reverse: bool,
) -> Result<Tensor> {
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
    let op = Scan {
        dims: Dims { b, l, d, n: p - 2 },
        reverse,
    };
    xc.contiguous()?
        .apply_op3(&dtbc.contiguous()?, &params.contiguous()?, op)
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

/// A = −exp(A_log), row-major (D, N).
fn decay(params: &[f32], dm: Dims) -> Vec<f32> {
    let mut a = vec![0f32; dm.d * dm.n];
    for d in 0..dm.d {
        for n in 0..dm.n {
            a[d * dm.n + n] = -params[d * (dm.n + 2) + n].exp();
        }
    }
    a
}

struct Inputs<'a> {
    x: &'a [f32],
    dbc: &'a [f32],
    params: &'a [f32],
    a: &'a [f32],
}

/// Forward of one (batch item, channel chunk) task; optionally records every state.
#[inline(always)]
fn forward_task(
    inp: &Inputs,
    dm: Dims,
    rev: bool,
    b: usize,
    c: usize,
    y: SharedMut,
    mut hist: Option<&mut [f32]>,
) {
    let (n, w) = (dm.n, dm.w());
    let d0 = c * CHUNK;
    let d1 = (d0 + CHUNK).min(dm.d);
    let mut h = vec![0f32; (d1 - d0) * n];
    for step in 0..dm.l {
        let l = dm.pos(step, rev);
        let row = b * dm.l + l;
        let xr = &inp.x[row * dm.d..(row + 1) * dm.d];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let (bl, cl) = (&dr[dm.d..dm.d + n], &dr[dm.d + n..w]);
        for d in d0..d1 {
            let pr = &inp.params[d * (n + 2)..(d + 1) * (n + 2)];
            let delta = softplus(dr[d] + pr[n + 1]);
            let x = xr[d];
            let dx = delta * x;
            let hs = &mut h[(d - d0) * n..(d - d0 + 1) * n];
            let a = &inp.a[d * n..(d + 1) * n];
            for ((h, &ak), &bk) in hs.iter_mut().zip(a).zip(bl) {
                *h = exp(delta * ak) * *h + dx * bk;
            }
            // Eqn (mdss2): y = C h + D x.
            let v = dot(hs, cl) + pr[n] * x;
            if !y.0.is_null() {
                unsafe { y.write(row * dm.d + d, v) };
            }
        }
        if let Some(hist) = hist.as_deref_mut() {
            hist[step * h.len()..(step + 1) * h.len()].copy_from_slice(&h);
        }
    }
}

struct Grads {
    gx: SharedMut,
    gdbc: SharedMut,
    /// Per task: (L, 2N) partial sums of the B and C gradients over the task's channels.
    gbc_part: SharedMut,
    /// Per batch item: (D, N + 2) partial sums of the parameter gradients.
    gp_part: SharedMut,
}

/// Backward of one task: recompute the states, then run the adjoint recurrence in reverse.
#[inline(always)]
fn backward_task(inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, b: usize, c: usize, g: &Grads) {
    let (n, w) = (dm.n, dm.w());
    let d0 = c * CHUNK;
    let d1 = (d0 + CHUNK).min(dm.d);
    let cw = (d1 - d0) * n;
    let mut hist = vec![0f32; dm.l * cw];
    forward_task(
        inp,
        dm,
        rev,
        b,
        c,
        SharedMut(std::ptr::null_mut()),
        Some(&mut hist),
    );
    let zeros = vec![0f32; cw];
    let mut gh = vec![0f32; cw];
    let mut gbc = vec![0f32; dm.l * 2 * n];
    let mut gp = vec![0f32; (d1 - d0) * (n + 2)];
    for step in (0..dm.l).rev() {
        let l = dm.pos(step, rev);
        let row = b * dm.l + l;
        let xr = &inp.x[row * dm.d..(row + 1) * dm.d];
        let dr = &inp.dbc[row * w..(row + 1) * w];
        let gyr = &gy[row * dm.d..(row + 1) * dm.d];
        let (bl, cl) = (&dr[dm.d..dm.d + n], &dr[dm.d + n..w]);
        let hcur = &hist[step * cw..(step + 1) * cw];
        let hprev = if step > 0 {
            &hist[(step - 1) * cw..step * cw]
        } else {
            &zeros[..]
        };
        let (gbl, gcl) = gbc[l * 2 * n..(l + 1) * 2 * n].split_at_mut(n);
        for d in d0..d1 {
            let i = d - d0;
            let pr = &inp.params[d * (n + 2)..(d + 1) * (n + 2)];
            let dt = dr[d] + pr[n + 1];
            let delta = softplus(dt);
            let x = xr[d];
            let gyv = gyr[d];
            let a = &inp.a[d * n..(d + 1) * n];
            let ghs = &mut gh[i * n..(i + 1) * n];
            let hc = &hcur[i * n..(i + 1) * n];
            let hp = &hprev[i * n..(i + 1) * n];
            let gpr = &mut gp[i * (n + 2)..(i + 1) * (n + 2)];
            let mut gdelta = 0f32;
            let mut gxs = 0f32;
            for k in 0..n {
                ghs[k] += gyv * cl[k];
                gcl[k] += gyv * hc[k];
                let ak = exp(delta * a[k]);
                let ga = ghs[k] * hp[k] * ak;
                gdelta += ga * a[k] + ghs[k] * bl[k] * x;
                gpr[k] += ga * delta * a[k]; // dA_log = dA·A
                gbl[k] += ghs[k] * delta * x;
                gxs += ghs[k] * bl[k];
                ghs[k] *= ak;
            }
            let gdt = gdelta * sigmoid(dt);
            gpr[n] += gyv * x;
            gpr[n + 1] += gdt;
            unsafe {
                g.gx.write(row * dm.d + d, gyv * pr[n] + gxs * delta);
                g.gdbc.write(row * w + d, gdt);
            }
        }
    }
    let task = b * dm.chunks() + c;
    unsafe {
        for (j, v) in gbc.iter().enumerate() {
            g.gbc_part.write(task * gbc.len() + j, *v);
        }
        for (j, v) in gp.iter().enumerate() {
            g.gp_part.write(b * dm.d * (n + 2) + d0 * (n + 2) + j, *v);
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
fn fwd_generic(inp: &Inputs, dm: Dims, rev: bool, b: usize, c: usize, y: SharedMut) {
    forward_task(inp, dm, rev, b, c, y, None)
}
multiversion!(fwd_dispatch, fwd_generic, (inp: &Inputs, dm: Dims, rev: bool, b: usize, c: usize, y: SharedMut));
multiversion!(bwd_dispatch, backward_task, (inp: &Inputs, gy: &[f32], dm: Dims, rev: bool, b: usize, c: usize, g: &Grads));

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
        let a = decay(params, dm);
        let inp = Inputs {
            x: slice(s1, l1, "scan x")?,
            dbc: slice(s2, l2, "scan dtbc")?,
            params,
            a: &a,
        };
        let mut y = vec![0f32; dm.b * dm.l * dm.d];
        let yp = SharedMut(y.as_mut_ptr());
        (0..dm.b * dm.chunks()).into_par_iter().for_each(|t| {
            fwd_dispatch(&inp, dm, self.reverse, t / dm.chunks(), t % dm.chunks(), yp)
        });
        Ok((CpuStorage::F32(y), Shape::from((dm.b, dm.l, dm.d))))
    }

    fn bwd(
        &self,
        xc: &Tensor,
        dtbc: &Tensor,
        params: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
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
                        let a = decay(pr, dm);
                        let inp = Inputs {
                            x,
                            dbc,
                            params: pr,
                            a: &a,
                        };
                        (0..tasks).into_par_iter().for_each(|t| {
                            bwd_dispatch(
                                &inp,
                                gy,
                                dm,
                                self.reverse,
                                t / dm.chunks(),
                                t % dm.chunks(),
                                &g,
                            )
                        });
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
