//! Plain tensor-op versions of the fused kernels: slow, obviously correct, differentiable by
//! candle's own autograd. Tests compare the fused kernels (values and gradients) against these.

use candle_core::{Result, Tensor, D};

/// RMSNorm from elementary ops.
pub fn rms_norm(x: &Tensor, w: &Tensor, eps: f64) -> Result<Tensor> {
    let r = (x.sqr()?.mean_keepdim(D::Minus1)? + eps)?.sqrt()?.recip()?;
    x.broadcast_mul(&r)?.broadcast_mul(w)
}

/// LayerNorm from elementary ops (biased variance).
pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f64) -> Result<Tensor> {
    let mu = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mu)?;
    let r = (xc.sqr()?.mean_keepdim(D::Minus1)? + eps)?.sqrt()?.recip()?;
    xc.broadcast_mul(&r)?.broadcast_mul(w)?.broadcast_add(b)
}

/// SiLU from elementary ops.
pub fn silu(x: &Tensor) -> Result<Tensor> {
    x.silu()
}

/// softplus(x) = log(1 + eˣ) (no threshold: the oracle's inputs are moderate).
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    (x.exp()? + 1.0)?.log()
}

/// Causal (or with `reverse` anti-causal) depthwise conv + bias + SiLU on the first half of xz.
pub fn causal_conv1d_silu(xz: &Tensor, weight: &Tensor, bias: &Tensor, reverse: bool) -> Result<Tensor> {
    let (_, l, w2) = xz.dims3()?;
    let (d, _, k) = weight.dims3()?;
    let x = xz.narrow(2, 0, w2 / 2)?;
    let padded = if reverse { x.pad_with_zeros(1, 0, k - 1)? } else { x.pad_with_zeros(1, k - 1, 0)? };
    let mut acc = bias.reshape((1, 1, d))?.broadcast_as(x.shape())?.contiguous()?;
    for j in 0..k {
        let start = if reverse { k - 1 - j } else { j };
        let tap = weight.narrow(2, j, 1)?.reshape((1, 1, d))?;
        acc = (acc + padded.narrow(1, start, l)?.broadcast_mul(&tap)?)?;
    }
    silu(&acc)
}

/// The selective scan by a sequential loop of tensor ops (materialises exp(Δ·A): test sizes only).
pub fn selective_scan(xc: &Tensor, dtbc: &Tensor, params: &Tensor, reverse: bool) -> Result<Tensor> {
    let (b, l, d) = xc.dims3()?;
    let n = params.dim(1)? - 2;
    let a = params.narrow(1, 0, n)?.exp()?.neg()?; // (D, N)
    let dskip = params.narrow(1, n, 1)?.squeeze(1)?;
    let bias = params.narrow(1, n + 1, 1)?.squeeze(1)?;
    let delta = softplus(&dtbc.narrow(2, 0, d)?.broadcast_add(&bias)?)?; // (B, L, D)
    let bm = dtbc.narrow(2, d, n)?;
    let cm = dtbc.narrow(2, d + n, n)?;
    let mut h = Tensor::zeros((b, d, n), xc.dtype(), xc.device())?;
    let mut ys = vec![None; l];
    for step in 0..l {
        let t = if reverse { l - 1 - step } else { step };
        let dl = delta.narrow(1, t, 1)?.squeeze(1)?; // (B, D)
        let xl = xc.narrow(1, t, 1)?.squeeze(1)?;
        let abar = dl.unsqueeze(2)?.broadcast_mul(&a.unsqueeze(0)?)?.exp()?;
        let bx = dl.mul(&xl)?.unsqueeze(2)?.broadcast_mul(&bm.narrow(1, t, 1)?)?; // (B, D, N)
        h = (abar.mul(&h)? + bx)?;
        let y = h.broadcast_mul(&cm.narrow(1, t, 1)?)?.sum(2)?; // (B, D)
        ys[t] = Some((y + xl.broadcast_mul(&dskip)?)?);
    }
    let ys: Vec<Tensor> = ys.into_iter().map(|y| y.expect("every position scanned")).collect();
    Tensor::stack(&ys, 1)
}

/// y ⊙ SiLU(z) with z the second half of xz.
pub fn silu_gate(y: &Tensor, xz: &Tensor) -> Result<Tensor> {
    let d = y.dim(2)?;
    y.mul(&silu(&xz.narrow(2, d, d)?)?)
}

/// 3×3 neighbourhoods with zero padding from pad, narrow and cat: (B, H, W, C) → (B, H, W, 9C).
pub fn im2col3(x: &Tensor) -> Result<Tensor> {
    let (_, h, w, _) = x.dims4()?;
    let p = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?;
    let mut cols = Vec::with_capacity(9);
    for dy in 0..3 {
        for dx in 0..3 {
            cols.push(p.narrow(1, dy, h)?.narrow(2, dx, w)?);
        }
    }
    Tensor::cat(&cols, 3)
}
