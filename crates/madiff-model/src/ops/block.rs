//! A whole Mamba block with concatenated egomotion as one graph node (CPU, f32):
//! h ← h + Mixer(RMSNorm([h, μ]))[..H], the causal scan branch only.
//!
//! Built from the separate fused kernels, the block is about fifteen graph nodes, and candle's
//! backward allocates a zero tensor and adds into it for every input of every node: the
//! activation gradients of a block are written, zeroed and summed several times over. Here the
//! forward runs the same kernels on slices (RMSNorm, in_proj, conv + SiLU, x_proj, dt_proj, the
//! scan, the gate, out_proj, the residual) and keeps what its backward needs; the backward is
//! written out by hand, every product with the operands and strides candle's matmul would use
//! on the same tensors. Results equal the separate kernels' bit for bit.
//!
//! The node's inputs are h and μ only. The weights' gradients are handed to
//! [`crate::autograd::backward`], which adds them to the gradient store; under a plain
//! `Tensor::backward`, which would drop them, the node's backward is an error saying so.

use super::conv::Conv;
use super::gate::{gate_rows, gate_rows_backward};
use super::kernel::{with_data, Unfilled};
use super::linear::{gemm_strided, Operand};
use super::norm::{rms_rows, rms_rows_backward};
use super::scan::{scan_rows, scan_rows_backward, Dims};
use candle_core::{bail, CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::sync::Mutex;

/// Rows per parallel task of the block's row-wise copies (rayon's splitting per row costs more
/// than copying one).
const ROWS_PER_TASK: usize = 32;

/// The weights of one Mamba block, as the block holds them (PyTorch shapes).
#[derive(Debug, Clone)]
pub struct BlockWeights {
    /// RMSNorm weight (d_model).
    pub norm: Tensor,
    /// in_proj (2·d_inner, d_model).
    pub in_proj: Tensor,
    /// Depthwise conv weight (d_inner, 1, d_conv).
    pub conv_w: Tensor,
    /// Conv bias (d_inner).
    pub conv_b: Tensor,
    /// x_proj (dt_rank + 2·d_state, d_inner).
    pub x_proj: Tensor,
    /// dt_proj weight (d_inner, dt_rank).
    pub dt_w: Tensor,
    /// dt_proj bias (d_inner).
    pub dt_b: Tensor,
    /// A_log (d_inner, d_state).
    pub a_log: Tensor,
    /// The skip weights D (d_inner).
    pub d: Tensor,
    /// out_proj (d_model, d_inner); only its first H rows are used.
    pub out_proj: Tensor,
    /// RMSNorm epsilon.
    pub eps: f32,
}

/// Sizes of one block call.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    b: usize,
    l: usize,
    /// Width of h.
    h: usize,
    /// Width of μ.
    m: usize,
    di: usize,
    rank: usize,
    n: usize,
    k: usize,
}

impl Sizes {
    fn rows(&self) -> usize {
        self.b * self.l
    }
    fn dm(&self) -> usize {
        self.h + self.m
    }
    fn xw(&self) -> usize {
        self.rank + 2 * self.n
    }
    fn dbc(&self) -> usize {
        self.di + 2 * self.n
    }
}

/// What the forward keeps for the backward.
struct Saved {
    nrm: Vec<f32>,
    xz: Vec<f32>,
    xc: Vec<f32>,
    dt_in: Vec<f32>,
    dtbc: Vec<f32>,
    params: Vec<f32>,
    y: Vec<f32>,
    gated: Vec<f32>,
}

/// h + Mixer(RMSNorm([h, μ]))[..H] for h (B, L, H) and μ (B, L, M), with `w` the block's
/// weights (d_model = H + M), as one graph node whose backward gives ∂h and ∂μ and hands the
/// weights' gradients to [`crate::autograd::backward`]. CPU f32 tensors only.
pub fn concat_block(h: &Tensor, mu: &Tensor, w: &BlockWeights) -> Result<Tensor> {
    let (b, l, hw) = h.dims3()?;
    let (b2, l2, m) = mu.dims3()?;
    let (two_di, dm) = w.in_proj.dims2()?;
    let (di, one, k) = w.conv_w.dims3()?;
    let (xw, di2) = w.x_proj.dims2()?;
    let (di3, rank) = w.dt_w.dims2()?;
    let (di4, n) = w.a_log.dims2()?;
    let (dm2, di5) = w.out_proj.dims2()?;
    let fits = b2 == b
        && l2 == l
        && dm == hw + m
        && two_di == 2 * di
        && one == 1
        && di2 == di
        && di3 == di
        && di4 == di
        && di5 == di
        && dm2 == dm
        && xw == rank + 2 * n
        && w.norm.dims() == [dm]
        && w.conv_b.dims() == [di]
        && w.dt_b.dims() == [di]
        && w.d.dims() == [di];
    if !fits {
        bail!(
            "concat_block: h {:?}, μ {:?} and the block's weights do not fit together",
            h.dims(),
            mu.dims()
        );
    }
    let all = [h, mu, &w.norm, &w.in_proj, &w.conv_w, &w.conv_b, &w.x_proj, &w.dt_w, &w.dt_b, &w.a_log, &w.d];
    if all.iter().chain([&&w.out_proj]).any(|t| !t.device().is_cpu() || t.dtype() != DType::F32) {
        bail!("concat_block: runs on f32 CPU tensors only");
    }
    let record = h.track_op() || mu.track_op();
    let op = ConcatBlock {
        w: w.clone(),
        s: Sizes { b, l, h: hw, m, di, rank, n, k },
        record,
        saved: Mutex::new(None),
    };
    h.contiguous()?.apply_op2(&mu.contiguous()?, op)
}

struct ConcatBlock {
    w: BlockWeights,
    s: Sizes,
    /// Whether the forward keeps its intermediates (the graph will be differentiated).
    record: bool,
    saved: Mutex<Option<Saved>>,
}

/// Copies the rows of `h` (width H) and `mu` (width M) side by side into rows of H + M.
fn join_rows(h: &[f32], mu: &[f32], hw: usize, m: usize) -> Vec<f32> {
    let mut u = Unfilled::new(h.len() / hw.max(1) * (hw + m));
    let p = u.ptr();
    let rows = h.len() / hw.max(1);
    (0..rows).into_par_iter().with_min_len(ROWS_PER_TASK).for_each(|r| {
        // SAFETY: row r of u is written by this task only, H + M values.
        unsafe {
            std::ptr::copy_nonoverlapping(h.as_ptr().add(r * hw), p.at(r * (hw + m)), hw);
            std::ptr::copy_nonoverlapping(mu.as_ptr().add(r * m), p.at(r * (hw + m) + hw), m);
        }
    });
    // SAFETY: every row was written whole.
    unsafe { u.assume_written() }
}

/// Columns `c0..c0 + width` of the rows (of `stride` values) of `src`, as a contiguous matrix.
fn columns(src: &[f32], stride: usize, c0: usize, width: usize) -> Vec<f32> {
    let rows = src.len() / stride.max(1);
    let mut out = vec![0f32; rows * width];
    out.par_chunks_mut(width.max(1))
        .enumerate()
        .with_min_len(ROWS_PER_TASK)
        .for_each(|(r, o)| o.copy_from_slice(&src[r * stride + c0..][..width]));
    out
}

/// dst (m × n) = a·b for row-major or transposed operands, in a new buffer.
fn product(m: usize, n: usize, k: usize, a: Operand, b: Operand) -> Vec<f32> {
    if k == 0 {
        return vec![0f32; m * n];
    }
    let mut out = Unfilled::new(m * n);
    // SAFETY: the operands cover m × k and k × n elements at their strides (the callers pass
    // buffers of those shapes); the product writes all m·n values.
    unsafe {
        gemm_strided(m, n, k, out.ptr().0, false, a, b);
        out.assume_written()
    }
}

/// x (rows × k) · Wᵀ for W (n × k) row-major: the product of the crate's linear layer.
fn linear_rows(x: &[f32], w: &[f32], rows: usize, n: usize, k: usize) -> Vec<f32> {
    product(rows, n, k, Operand::rows(x.as_ptr(), k), Operand::cols(w.as_ptr(), k))
}

impl ConcatBlock {
    /// The block's forward on slices; returns the new h and what the backward needs.
    fn run(&self, h: &[f32], mu: &[f32], wt: &[&[f32]; 10]) -> (Vec<f32>, Saved) {
        let s = self.s;
        let [norm, in_proj, conv_w, conv_b, x_proj, dt_w, dt_b, a_log, d, out_proj] = *wt;
        let rows = s.rows();
        let u = join_rows(h, mu, s.h, s.m);
        let nrm = rms_rows(&u, norm, s.dm(), self.w.eps);
        drop(u);
        let xz = linear_rows(&nrm, in_proj, rows, 2 * s.di, s.dm());
        let xc = Conv::causal(s.b, s.l, s.di, s.k).forward_rows(&xz, conv_w, conv_b);
        let xdbl = linear_rows(&xc, x_proj, rows, s.xw(), s.di);
        let dt_in = columns(&xdbl, s.xw(), 0, s.rank);
        let dt = linear_rows(&dt_in, dt_w, rows, s.di, s.rank);
        let mut dtbc = vec![0f32; rows * s.dbc()];
        dtbc.par_chunks_mut(s.dbc()).enumerate().with_min_len(ROWS_PER_TASK).for_each(|(r, o)| {
            o[..s.di].copy_from_slice(&dt[r * s.di..][..s.di]);
            o[s.di..].copy_from_slice(&xdbl[r * s.xw() + s.rank..][..2 * s.n]);
        });
        let mut params = vec![0f32; s.di * (s.n + 2)];
        for (c, p) in params.chunks_mut(s.n + 2).enumerate() {
            p[..s.n].copy_from_slice(&a_log[c * s.n..][..s.n]);
            p[s.n] = d[c];
            p[s.n + 1] = dt_b[c];
        }
        let dims = Dims { b: s.b, l: s.l, d: s.di, n: s.n };
        let y = scan_rows(&xc, &dtbc, &params, dims, false);
        let gated = gate_rows(&y, &xz, s.di);
        let out = linear_rows(&gated, &out_proj[..s.h * s.di], rows, s.h, s.di);
        let mut hn = out;
        hn.par_chunks_mut(4096)
            .zip(h.par_chunks(4096))
            .for_each(|(o, hv)| o.iter_mut().zip(hv).for_each(|(o, &hv)| *o += hv));
        (hn, Saved { nrm, xz, xc, dt_in, dtbc, params, y, gated })
    }

    /// ∂h, ∂μ and the weights' gradients (in [`BlockWeights`] order, PyTorch shapes' sizes).
    fn backward(&self, h: &[f32], mu: &[f32], g: &[f32], wt: &[&[f32]; 10], sv: &Saved) -> Grads {
        let s = self.s;
        let [norm, in_proj, conv_w, conv_b, x_proj, dt_w, _, _, _, out_proj] = *wt;
        let (rows, di, dm, xw) = (s.rows(), s.di, s.dm(), s.xw());
        // out_proj (first H rows): ∂W = gᵀ·gated, ∂gated = g·W[..H].
        let mut g_out_w =
            product(s.h, di, rows, Operand::cols(g.as_ptr(), s.h), Operand::rows(sv.gated.as_ptr(), di));
        g_out_w.resize(dm * di, 0.0);
        let g_gated =
            product(rows, di, s.h, Operand::rows(g.as_ptr(), s.h), Operand::rows(out_proj.as_ptr(), di));
        // The gate: ∂y, and ∂z into the second half of ∂xz.
        // Every value of ∂y and of the gate half of ∂xz is written here, and the conv below
        // writes the other half: neither is zero-filled first.
        let (mut gy, mut gxz) = (Unfilled::new(rows * di), Unfilled::new(rows * 2 * di));
        // SAFETY: the buffers hold rows·D and rows·2D values; only this call touches them.
        let (gy_out, gxz_out) =
            unsafe { (gy.ptr().uninit_row(0, rows * di), gxz.ptr().uninit_row(0, rows * 2 * di)) };
        gate_rows_backward(&sv.y, &sv.xz, &g_gated, di, gy_out, gxz_out);
        // SAFETY: ∂y was written whole.
        let gy = unsafe { gy.assume_written() };
        drop(g_gated);
        // The scan.
        let dims = Dims { b: s.b, l: s.l, d: di, n: s.n };
        let (mut g_xc, gdbc, gp) = scan_rows_backward(&sv.xc, &sv.dtbc, &sv.params, &gy, dims, false);
        drop(gy);
        // dt_proj: ∂dt_in = ∂dt·W_dt, ∂W_dt = ∂dtᵀ·dt_in.
        let g_dt = columns(&gdbc, s.dbc(), 0, di);
        let g_dt_in =
            product(rows, s.rank, di, Operand::rows(g_dt.as_ptr(), di), Operand::rows(dt_w.as_ptr(), s.rank));
        let g_dt_w = product(
            di,
            s.rank,
            rows,
            Operand::cols(g_dt.as_ptr(), di),
            Operand::rows(sv.dt_in.as_ptr(), s.rank),
        );
        drop(g_dt);
        // x_proj: ∂xdbl = [∂dt_in | ∂B | ∂C]; ∂xc += ∂xdbl·W_x, ∂W_x = ∂xdblᵀ·xc.
        let mut g_xdbl = vec![0f32; rows * xw];
        g_xdbl.par_chunks_mut(xw).enumerate().with_min_len(ROWS_PER_TASK).for_each(|(r, o)| {
            o[..s.rank].copy_from_slice(&g_dt_in[r * s.rank..][..s.rank]);
            o[s.rank..].copy_from_slice(&gdbc[r * s.dbc() + di..][..2 * s.n]);
        });
        drop((g_dt_in, gdbc));
        let g_xc2 =
            product(rows, di, xw, Operand::rows(g_xdbl.as_ptr(), xw), Operand::rows(x_proj.as_ptr(), di));
        let g_x_proj =
            product(xw, di, rows, Operand::cols(g_xdbl.as_ptr(), xw), Operand::rows(sv.xc.as_ptr(), di));
        g_xc.par_chunks_mut(4096)
            .zip(g_xc2.par_chunks(4096))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, &b)| *a += b));
        drop(g_xc2);
        // The conv: ∂x into the first half of ∂xz.
        // SAFETY: as above; the gate half written, the conv writes the x half of every row.
        let gxz_out = unsafe { gxz.ptr().uninit_row(0, rows * 2 * di) };
        let (g_conv_w, g_conv_b) =
            Conv::causal(s.b, s.l, di, s.k).backward_rows(&sv.xz, conv_w, conv_b, &g_xc, gxz_out);
        // SAFETY: both halves of every row are written.
        let gxz = unsafe { gxz.assume_written() };
        drop(g_xc);
        // in_proj: ∂nrm = ∂xz·W_in, ∂W_in = ∂xzᵀ·nrm.
        let g_nrm = product(
            rows,
            dm,
            2 * di,
            Operand::rows(gxz.as_ptr(), 2 * di),
            Operand::rows(in_proj.as_ptr(), dm),
        );
        let g_in = product(
            2 * di,
            dm,
            rows,
            Operand::cols(gxz.as_ptr(), 2 * di),
            Operand::rows(sv.nrm.as_ptr(), dm),
        );
        drop(gxz);
        // RMSNorm of u = [h, μ], then the residual.
        let u = join_rows(h, mu, s.h, s.m);
        let (g_u, g_norm) = rms_rows_backward(&u, norm, &g_nrm, dm, self.w.eps);
        drop((u, g_nrm));
        let mut gh = vec![0f32; rows * s.h];
        let mut gm = vec![0f32; rows * s.m];
        gh.par_chunks_mut(s.h)
            .zip(gm.par_chunks_mut(s.m.max(1)))
            .enumerate()
            .with_min_len(ROWS_PER_TASK)
            .for_each(|(r, (a, c))| {
                let ur = &g_u[r * dm..][..dm];
                for ((o, &gv), &uv) in a.iter_mut().zip(&g[r * s.h..][..s.h]).zip(&ur[..s.h]) {
                    *o = gv + uv;
                }
                c.copy_from_slice(&ur[s.h..]);
            });
        // The scan's parameters [A_log | D | dt_bias] per channel.
        let mut g_a = vec![0f32; di * s.n];
        let (mut g_d, mut g_dt_b) = (vec![0f32; di], vec![0f32; di]);
        for (c, p) in gp.chunks(s.n + 2).enumerate() {
            g_a[c * s.n..][..s.n].copy_from_slice(&p[..s.n]);
            g_d[c] = p[s.n];
            g_dt_b[c] = p[s.n + 1];
        }
        Grads {
            h: gh,
            mu: gm,
            weights: [g_norm, g_in, g_conv_w, g_conv_b, g_x_proj, g_dt_w, g_dt_b, g_a, g_d, g_out_w],
        }
    }

    /// The weights in [`BlockWeights`] order.
    fn weights(&self) -> [&Tensor; 10] {
        let w = &self.w;
        [&w.norm, &w.in_proj, &w.conv_w, &w.conv_b, &w.x_proj, &w.dt_w, &w.dt_b, &w.a_log, &w.d, &w.out_proj]
    }

    /// Runs `f` on the weights' data.
    fn with_weights<R>(&self, f: impl FnOnce(&[&[f32]; 10]) -> Result<R>) -> Result<R> {
        let ws = self.weights();
        let conts = ws.iter().map(|t| t.contiguous()).collect::<Result<Vec<_>>>()?;
        let guards: Vec<_> = conts.iter().map(|t| t.storage_and_layout()).collect();
        let mut data: Vec<&[f32]> = Vec::with_capacity(10);
        for (g, name) in guards.iter().zip(NAMES) {
            match &*g.0 {
                candle_core::Storage::Cpu(c) => data.push(super::kernel::slice(c, g.1, name)?),
                _ => bail!("concat_block: {name} is not on the CPU"),
            }
        }
        let arr: [&[f32]; 10] =
            data.try_into().map_err(|_| candle_core::Error::Msg("concat_block: weights".into()))?;
        f(&arr)
    }
}

/// The weights' names in [`BlockWeights`] order, for errors.
const NAMES: [&str; 10] = [
    "norm.weight",
    "in_proj.weight",
    "conv1d.weight",
    "conv1d.bias",
    "x_proj.weight",
    "dt_proj.weight",
    "dt_proj.bias",
    "A_log",
    "D",
    "out_proj.weight",
];

struct Grads {
    h: Vec<f32>,
    mu: Vec<f32>,
    weights: [Vec<f32>; 10],
}

impl CustomOp2 for ConcatBlock {
    fn name(&self) -> &'static str {
        "madiff-mamba-block-concat"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (h, mu) = (super::kernel::slice(s1, l1, "block h")?, super::kernel::slice(s2, l2, "block μ")?);
        let (hn, saved) = self.with_weights(|wt| Ok(self.run(h, mu, wt)))?;
        if self.record {
            *self.saved.lock().unwrap_or_else(|e| e.into_inner()) = Some(saved);
        }
        Ok((CpuStorage::F32(hn), l1.shape().clone()))
    }

    fn bwd(
        &self,
        h: &Tensor,
        mu: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let Some(sv) = saved.as_ref() else {
            bail!("concat_block: backward of a forward that kept nothing (no input tracked gradients)");
        };
        let grads = with_data(h, "block h", |hv| {
            with_data(mu, "block μ", |mv| {
                with_data(grad, "block grad", |g| {
                    self.with_weights(|wt| Ok(self.backward(hv, mv, g, wt, sv)))
                })
            })
        })?;
        let dev = h.device();
        for (w, gw) in self.weights().into_iter().zip(grads.weights) {
            if w.is_variable() {
                crate::autograd::deliver(w, Tensor::from_vec(gw, w.shape(), dev)?)?;
            }
        }
        Ok((
            Some(Tensor::from_vec(grads.h, h.shape(), dev)?),
            Some(Tensor::from_vec(grads.mu, mu.shape(), dev)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use crate::config::ModelConfig;
    use crate::denoiser::HoiMamba;
    use crate::params::{Kernels, ParamStore};
    use crate::testing::randn;
    use candle_core::{Device, Tensor, Var};

    /// Output and every gradient (parameters, x_t and m) of sum(HOIMamba(x_t, t, m) · probe).
    fn output_and_grads(cfg: &ModelConfig, kernels: Kernels) -> Vec<(String, Vec<f32>)> {
        let store = ParamStore::new(&Device::Cpu, 5, true).with_kernels(kernels);
        let model = HoiMamba::new(cfg, &store.root().pp("model_denoise")).unwrap();
        let (b, l) = (3, 11);
        let x = Var::from_tensor(&randn(&[b, l, cfg.hidden], 1)).unwrap();
        let m = Var::from_tensor(&randn(&[b, l, cfg.hidden], 2)).unwrap();
        let out = model.forward(x.as_tensor(), &[3.0, 400.0, 999.0], m.as_tensor()).unwrap();
        let loss = out.mul(&randn(&[b, l, cfg.hidden], 3)).unwrap().sum_all().unwrap();
        let grads = crate::autograd::backward(&loss).unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut all = vec![("output".to_string(), flat(&out))];
        let inputs = [("x_t".to_string(), x), ("m".to_string(), m)];
        for (name, var) in store.vars().into_iter().chain(inputs) {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name}: no gradient"));
            all.push((name, flat(g)));
        }
        all
    }

    #[test]
    fn the_whole_block_node_equals_the_separate_kernels_bit_for_bit() {
        for cfg in [ModelConfig::small(), ModelConfig { n_layers: 3, d_state: 4, ..ModelConfig::small() }] {
            let (node, ops) =
                (output_and_grads(&cfg, Kernels::Fused), output_and_grads(&cfg, Kernels::PerOp));
            assert_eq!(node.len(), ops.len());
            assert!(node.iter().any(|(n, _)| n.ends_with("mixer.in_proj.weight")));
            for ((n, a), (_, b)) in node.iter().zip(&ops) {
                assert!(a.iter().any(|v| *v != 0.0), "{n}: all zero");
                let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
                assert_eq!(worst, 0.0, "{n}: differs by up to {worst}");
            }
        }
    }

    #[test]
    fn a_plain_backward_through_a_whole_block_node_is_an_error_not_a_silent_loss() {
        let cfg = ModelConfig::small();
        let store = ParamStore::new(&Device::Cpu, 5, true);
        let model = HoiMamba::new(&cfg, &store.root().pp("model_denoise")).unwrap();
        let x = Var::from_tensor(&randn(&[2, 5, cfg.hidden], 1)).unwrap();
        let out = model.forward(x.as_tensor(), &[1.0, 2.0], &randn(&[2, 5, cfg.hidden], 2)).unwrap();
        let err = out.sum_all().unwrap().backward().map(drop).unwrap_err().to_string();
        assert!(err.contains("autograd::backward"), "{err}");
        assert!(crate::autograd::backward(&out.sum_all().unwrap()).is_ok());
    }

    #[test]
    fn detached_inputs_with_trainable_weights_take_the_separate_kernels() {
        let cfg = ModelConfig::small();
        let store = ParamStore::new(&Device::Cpu, 5, true);
        let model = HoiMamba::new(&cfg, &store.root().pp("model_denoise")).unwrap();
        let blk = &model.blocks()[0];
        let h = randn(&[2, 4, cfg.hidden], 1);
        let mu = randn(&[2, 4, cfg.hidden], 2);
        // No input records the graph: the one node could not hand its weights' gradients over.
        let y = blk.apply_concat(&h, &mu).unwrap();
        let loss = y.sum_all().unwrap();
        let grads = crate::autograd::backward(&loss).unwrap();
        let w = store.get("model_denoise.mamba_encoder.layers.0.mixer.in_proj.weight").unwrap();
        assert!(grads.get(w.as_tensor()).is_some(), "in_proj received no gradient");
    }
}
