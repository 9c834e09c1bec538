//! The Mamba mixer and its pre-norm residual block (paper Eq. mdss1-3).

use crate::config::{ModelConfig, ScanDirection};
use crate::error::Result;
use crate::linear::Linear;
use crate::ops::{self, reference};
use crate::params::{Init, Kernels, Scope, WeightCache};
use candle_core::Tensor;
use rand::Rng;
use std::sync::Arc;

mod prefix;
mod shared;
pub use prefix::{CacheStats, PrefixCache};
pub use shared::{BlockBf16, BranchBf16, SharedRows};

/// One scan branch: causal conv → x_proj → Δ/B/C → selective scan (forward or reversed).
#[derive(Debug, Clone)]
struct ScanBranch {
    conv_w: Tensor,
    conv_b: Tensor,
    x_proj: Linear,
    /// dt_proj's weight (D_inner, dt_rank); its bias is the scan's `dt_b`.
    dt_proj: Linear,
    dt_b: Tensor,
    a_log: Tensor,
    d: Tensor,
    dt_rank: usize,
    d_state: usize,
    reverse: bool,
}

impl ScanBranch {
    /// Parameters named `conv1d{sfx}`, `x_proj{sfx}`, `dt_proj{sfx}`, `A{sfx}_log`, `D{sfx}`
    /// (`sfx` is empty for the forward branch and `_b` for the backward one, Vim's naming).
    fn new(cfg: &ModelConfig, s: &Scope, sfx: &str, reverse: bool) -> Result<Self> {
        let (di, n, r, k) = (cfg.d_inner(), cfg.d_state, cfg.dt_rank(), cfg.d_conv);
        let conv = s.pp(format!("conv1d{sfx}"));
        let cb = 1.0 / (k as f32).sqrt();
        let conv_w = conv.param("weight", &[di, 1, k], Init::Uniform(cb))?;
        let conv_b = conv.param("bias", &[di], Init::Uniform(cb))?;
        let x_proj = Linear::new(&s.pp(format!("x_proj{sfx}")), di, r + 2 * n, false)?;
        let dt = s.pp(format!("dt_proj{sfx}"));
        let dt_w = dt.param("weight", &[di, r], Init::Uniform((r as f32).powf(-0.5)))?;
        // dt log-uniform in [1e-3, 1e-1], floored at 1e-4, stored as inverse softplus.
        let bias: Vec<f32> = s.store().with_rng(|rng| {
            (0..di)
                .map(|_| {
                    let u: f64 = rng.random();
                    let dt = (u * (0.1f64.ln() - 0.001f64.ln()) + 0.001f64.ln()).exp().max(1e-4);
                    (dt + (-(-dt).exp_m1()).ln()) as f32
                })
                .collect()
        });
        let dt_b = dt.param("bias", &[di], Init::Values(bias))?;
        // S4D-real: A = −(1, 2, …, N) for every channel.
        let a: Vec<f32> = (0..di).flat_map(|_| (1..=n).map(|v| (v as f32).ln())).collect();
        let a_log = s.param(&format!("A{sfx}_log"), &[di, n], Init::Values(a))?;
        let d = s.param(&format!("D{sfx}"), &[di], Init::Const(1.0))?;
        let dt_proj = Linear::from_params(dt_w, None);
        Ok(Self { conv_w, conv_b, x_proj, dt_proj, dt_b, a_log, d, dt_rank: r, d_state: n, reverse })
    }

    /// y (B, L, D_inner) from the in_proj output xz (B, L, 2·D_inner).
    fn forward(&self, xz: &Tensor, kernels: Kernels) -> candle_core::Result<Tensor> {
        let xc = match kernels {
            Kernels::Fused | Kernels::PerOp => {
                ops::causal_conv1d_silu(xz, &self.conv_w, &self.conv_b, self.reverse)?
            }
            Kernels::Reference => {
                reference::causal_conv1d_silu(xz, &self.conv_w, &self.conv_b, self.reverse)?
            }
        };
        let xdbl = self.x_proj.forward(&xc)?;
        let dt_in = xdbl.narrow(2, 0, self.dt_rank)?.contiguous()?;
        let dt = self.dt_proj.forward(&dt_in)?;
        let dtbc = Tensor::cat(&[&dt, &xdbl.narrow(2, self.dt_rank, 2 * self.d_state)?], 2)?;
        let params = Tensor::cat(&[&self.a_log, &self.d.unsqueeze(1)?, &self.dt_b.unsqueeze(1)?], 1)?;
        match kernels {
            Kernels::Fused | Kernels::PerOp => ops::selective_scan(&xc, &dtbc, &params, self.reverse),
            Kernels::Reference => reference::selective_scan(&xc, &dtbc, &params, self.reverse),
        }
    }
}

/// MambaMixer: in_proj → conv/scan branch(es) → y ⊙ SiLU(z) → out_proj.
#[derive(Debug, Clone)]
pub struct MambaMixer {
    in_proj: Linear,
    out_proj: Linear,
    branches: Vec<ScanBranch>,
    kernels: Kernels,
}

impl MambaMixer {
    /// Creates the `mixer.*` parameters (plus the `_b` branch for a bidirectional scan).
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let (dm, di) = (cfg.d_model(), cfg.d_inner());
        let in_proj = Linear::new(&s.pp("in_proj"), dm, 2 * di, false)?;
        let mut branches = vec![ScanBranch::new(cfg, s, "", false)?];
        if cfg.scan == ScanDirection::Bidirectional {
            branches.push(ScanBranch::new(cfg, s, "_b", true)?);
        }
        let out_proj = Linear::new(&s.pp("out_proj"), di, dm, false)?;
        Ok(Self { in_proj, out_proj, branches, kernels: s.kernels() })
    }

    /// (B, L, d_model) → (B, L, d_model).
    pub fn forward(&self, u: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_head(u, None)
    }

    /// Like [`MambaMixer::forward`], but computes only the first `rows` output channels (the
    /// rest of out_proj is skipped): MADiff discards the motion half of every block's output.
    pub fn forward_head(&self, u: &Tensor, rows: Option<usize>) -> candle_core::Result<Tensor> {
        let xz = self.in_proj.forward(u)?;
        let mut y = self.branches[0].forward(&xz, self.kernels)?;
        for b in &self.branches[1..] {
            y = (y + b.forward(&xz, self.kernels)?)?;
        }
        let gated = match self.kernels {
            Kernels::Fused | Kernels::PerOp => ops::silu_gate(&y, &xz)?,
            Kernels::Reference => reference::silu_gate(&y, &xz)?,
        };
        match rows {
            Some(r) => self.out_proj.forward_first(&gated, r),
            None => self.out_proj.forward(&gated),
        }
    }
}

/// Pre-norm residual block: u + Mixer(RMSNorm(u)).
#[derive(Debug, Clone)]
pub struct MambaBlock {
    norm: Tensor,
    mixer: MambaMixer,
    eps: f64,
    kernels: Kernels,
    /// The bf16 packing of the weights for the last latent width asked
    /// ([`MambaBlock::bf16_weights`]), shared by clones.
    bf16_packed: WeightCache<usize, Arc<BlockBf16>>,
}

impl MambaBlock {
    /// Creates `norm.weight` and `mixer.*` under `s` (a `mamba_encoder.layers.<i>` scope).
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let norm = s.pp("norm").param("weight", &[cfg.d_model()], Init::Const(1.0))?;
        Ok(Self {
            norm,
            mixer: MambaMixer::new(cfg, &s.pp("mixer"))?,
            eps: cfg.rms_eps,
            kernels: s.kernels(),
            bf16_packed: WeightCache::new(1),
        })
    }

    /// Mixer(RMSNorm(u)) without the residual.
    pub fn mix(&self, u: &Tensor) -> candle_core::Result<Tensor> {
        self.mix_head(u, None)
    }

    /// The first `rows` channels of Mixer(RMSNorm(u)) (all with `None`).
    pub fn mix_head(&self, u: &Tensor, rows: Option<usize>) -> candle_core::Result<Tensor> {
        let n = match self.kernels {
            Kernels::Fused | Kernels::PerOp => ops::rms_norm(u, &self.norm, self.eps)?,
            Kernels::Reference => reference::rms_norm(u, &self.norm, self.eps)?,
        };
        self.mixer.forward_head(&n, rows)
    }

    /// Whether the block can run on shared rows ([`MambaBlock::apply_shared`]): fused kernels and
    /// causal scans only (no anti-causal branch of the bidirectional ablation).
    pub fn can_share(&self) -> bool {
        matches!(self.kernels, Kernels::Fused | Kernels::PerOp)
            && self.mixer.branches.iter().all(|b| !b.reverse)
    }

    /// u + Mixer(RMSNorm(u)).
    pub fn forward(&self, u: &Tensor) -> candle_core::Result<Tensor> {
        u + self.mix(u)?
    }

    /// h + Mixer(RMSNorm([h, μ]))[..H], the update of a block with concatenated egomotion: one
    /// graph node ([`ops::concat_block`]) where it can be, the separate kernels elsewhere. Both
    /// give the same values; the one node's weight gradients reach the gradient store through
    /// [`crate::autograd::backward`].
    pub fn apply_concat(&self, h: &Tensor, mu: &Tensor) -> candle_core::Result<Tensor> {
        if self.whole_node(h, mu) {
            return ops::concat_block(h, mu, &self.weights());
        }
        h + self.mix_head(&Tensor::cat(&[h, mu], 2)?, Some(h.dim(2)?))?
    }

    /// Whether [`MambaBlock::apply_concat`] runs as one node: fused kernels, one causal scan, f32
    /// on the CPU, and an input that records the graph (training: the node's gain is its
    /// backward, and only a recorded graph gets the weights' gradients handed over).
    fn whole_node(&self, h: &Tensor, mu: &Tensor) -> bool {
        self.kernels == Kernels::Fused
            && self.mixer.branches.len() == 1
            && !self.mixer.branches[0].reverse
            && h.device().is_cpu()
            && h.dtype() == candle_core::DType::F32
            && mu.dtype() == candle_core::DType::F32
            && (h.track_op() || mu.track_op())
    }

    /// The block's weights for [`ops::concat_block`] (the forward scan branch).
    fn weights(&self) -> ops::BlockWeights {
        let (m, br) = (&self.mixer, &self.mixer.branches[0]);
        ops::BlockWeights {
            norm: self.norm.clone(),
            in_proj: m.in_proj.weight().clone(),
            conv_w: br.conv_w.clone(),
            conv_b: br.conv_b.clone(),
            x_proj: br.x_proj.weight().clone(),
            dt_w: br.dt_proj.weight().clone(),
            dt_b: br.dt_b.clone(),
            a_log: br.a_log.clone(),
            d: br.d.clone(),
            out_proj: m.out_proj.weight().clone(),
            eps: self.eps as f32,
        }
    }
}
