//! y = x·Wᵀ (+ b) over the last dimension as one graph node.
//!
//! Through candle's ops a linear layer on (B, L, in) is reshape → matmul → broadcast-add →
//! reshape: four nodes, and candle's backward allocates zeros and adds for every node's input.
//! Here the forward is one gemm call on the original layout, and the backward three matrix
//! products, so a (B·L × 4096) activation gradient is touched once instead of four times.

use super::kernel::{slice, Unfilled};
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, D};

/// x (…, in) · weight (out, in)ᵀ + bias (out), with the weight as PyTorch stores it.
pub fn linear(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let (out, d_in) = weight.dims2()?;
    if x.dim(D::Minus1)? != d_in || bias.is_some_and(|b| b.dims() != [out]) {
        bail!(
            "linear: input {:?}, weight {:?}, bias {:?} do not fit",
            x.dims(),
            weight.dims(),
            bias.map(|b| b.dims().to_vec())
        );
    }
    #[cfg(feature = "cuda")]
    if x.device().is_cuda() {
        // On a GPU: one cuBLAS product over all rows and a broadcast add, differentiated by
        // candle's autograd.
        let mut dims = x.dims().to_vec();
        let y = x.reshape((x.elem_count() / d_in.max(1), d_in))?.matmul(&weight.t()?)?;
        let y = match bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        *dims.last_mut().expect("rank ≥ 1") = out;
        return y.reshape(dims);
    }
    let op = Gemm { rows: x.elem_count() / d_in.max(1), d_in, out };
    let (x, w) = (x.contiguous()?, weight.contiguous()?);
    match bias {
        Some(b) => x.apply_op3(&w, &b.contiguous()?, op),
        None => x.apply_op2(&w, op),
    }
}

/// dst (m × n, row stride n) = a·bᵀ, or dst + a·bᵀ with `accumulate`, on the crate's threads:
/// `a` is (m × k) and `b` is (n × k), each given as a pointer and its row stride (≥ k), so a
/// column block of a PyTorch weight is used in place.
///
/// # Safety
/// `dst` must hold m·n values (initialised if `accumulate`), `a` and `b` their m and n rows of
/// k values at the given strides, and no other thread may touch `dst` meanwhile.
pub(crate) unsafe fn gemm_nt(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    accumulate: bool,
    (a, lda): (*const f32, usize),
    (b, ldb): (*const f32, usize),
) {
    gemm_strided(m, n, k, dst, accumulate, Operand::rows(a, lda), Operand::cols(b, ldb));
}

/// A matrix operand of [`gemm_strided`] read in place: element (i, j) is at
/// `ptr + i·row_stride + j·col_stride`.
#[derive(Clone, Copy)]
pub(crate) struct Operand {
    ptr: *const f32,
    row_stride: isize,
    col_stride: isize,
}

impl Operand {
    /// A row-major matrix whose rows are `stride` values apart.
    pub(crate) fn rows(ptr: *const f32, stride: usize) -> Self {
        Self { ptr, row_stride: stride as isize, col_stride: 1 }
    }

    /// The transpose of a row-major matrix whose rows are `stride` values apart.
    pub(crate) fn cols(ptr: *const f32, stride: usize) -> Self {
        Self { ptr, row_stride: 1, col_stride: stride as isize }
    }
}

/// dst (m × n, row stride n) = a·b, or dst + a·b with `accumulate`, for a (m × k) and b (k × n)
/// read in place ([`Operand`]), on the crate's threads. With the operands' strides of a candle
/// matmul on the same tensors, the result is that matmul's, bit for bit.
///
/// # Safety
/// `dst` must hold m·n values (initialised if `accumulate`), the operands every element their
/// strides reach, and no other thread may touch `dst` meanwhile.
pub(crate) unsafe fn gemm_strided(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    accumulate: bool,
    a: Operand,
    b: Operand,
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        n as isize,
        accumulate,
        a.ptr,
        a.col_stride,
        a.row_stride,
        b.ptr,
        b.col_stride,
        b.row_stride,
        1.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::Rayon(rayon::current_num_threads()),
    );
}

#[derive(Clone, Copy)]
struct Gemm {
    rows: usize,
    d_in: usize,
    out: usize,
}

impl Gemm {
    fn forward(&self, x: &[f32], l: &Layout, w: &[f32], b: Option<&[f32]>) -> Result<(CpuStorage, Shape)> {
        let (m, n, k) = (self.rows, self.out, self.d_in);
        let mut y = Unfilled::new(m * n);
        let dst = y.ptr().0;
        // With a bias the output starts as the bias rows and the product is added to them;
        // without one the product overwrites every value (an empty product writes nothing).
        let read_dst = b.is_some() || k == 0;
        // SAFETY: `dst` has room for m·n values; each row copy and the fill stay inside it.
        unsafe {
            match b {
                Some(b) => (0..m).for_each(|r| std::ptr::copy_nonoverlapping(b.as_ptr(), dst.add(r * n), n)),
                None if k == 0 => std::ptr::write_bytes(dst, 0, m * n),
                None => {}
            }
        }
        // SAFETY: the slices hold m·k, n·k and m·n contiguous f32 values, as the strides say.
        unsafe { gemm_nt(m, n, k, dst, read_dst, (x.as_ptr(), k), (w.as_ptr(), k)) };
        // SAFETY: the bias rows or the fill wrote every value, or the product did (k > 0).
        let y = unsafe { y.assume_written() };
        let mut dims = l.shape().dims().to_vec();
        *dims.last_mut().expect("rank ≥ 1") = n;
        Ok((CpuStorage::F32(y), Shape::from(dims)))
    }

    /// (∂x, ∂W) and, with `bias`, ∂b (the column sums of the output gradient).
    fn backward(
        &self,
        x: &Tensor,
        w: &Tensor,
        grad: &Tensor,
        bias: bool,
    ) -> Result<(Tensor, Tensor, Option<Tensor>)> {
        let g = grad.reshape((self.rows, self.out))?;
        let x2 = x.reshape((self.rows, self.d_in))?;
        let gx = g.matmul(w)?.reshape(x.shape())?;
        let gw = g.t()?.matmul(&x2)?;
        let gb = if bias { Some(g.sum(0)?) } else { None };
        Ok((gx, gw, gb))
    }
}

impl CustomOp2 for Gemm {
    fn name(&self) -> &'static str {
        "madiff-linear"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.forward(slice(s1, l1, "linear x")?, l1, slice(s2, l2, "linear weight")?, None)
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, _) = self.backward(x, w, grad, false)?;
        Ok((Some(gx), Some(gw)))
    }
}

impl CustomOp3 for Gemm {
    fn name(&self) -> &'static str {
        "madiff-linear-bias"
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
        self.forward(
            slice(s1, l1, "linear x")?,
            l1,
            slice(s2, l2, "linear weight")?,
            Some(slice(s3, l3, "linear bias")?),
        )
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (gx, gw, gb) = self.backward(x, w, grad, true)?;
        Ok((Some(gx), Some(gw), gb))
    }
}
