//! y = x·Wᵀ (+ b) over the last dimension as one graph node.
//!
//! Through candle's ops a linear layer on (B, L, in) is reshape → matmul → broadcast-add →
//! reshape: four nodes, and candle's backward allocates zeros and adds for every node's input.
//! Here the forward is one gemm call on the original layout, and the backward three matrix
//! products, so a (B·L × 4096) activation gradient is touched once instead of four times.

use super::kernel::{slice, with_data, Unfilled};
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, D};
use rayon::prelude::*;
use std::sync::Arc;

/// A linear weight (out, in) also held transposed, as (in, out) rows: the gemm kernels read the
/// transpose in place where they would otherwise repack the weight on every call, with the same
/// arithmetic, so the products keep their values bit for bit. A view may cover a block of rows
/// and columns of the transpose.
#[derive(Debug, Clone)]
pub struct Transposed {
    data: Arc<Vec<f32>>,
    /// Offset of the view's first value.
    offset: usize,
    /// Row stride of the transpose (the full weight's out).
    ld: usize,
    /// Rows of the view (the weight's in columns it covers).
    depth: usize,
    /// Columns of the view (the weight's out rows it covers).
    out: usize,
}

impl Transposed {
    /// The transpose of a CPU f32 weight (out, in).
    pub fn new(weight: &Tensor) -> Result<Self> {
        let (out, depth) = weight.dims2()?;
        let data = with_data(weight, "transposed weight", |w| {
            let mut t = Unfilled::new(out * depth);
            let tp = t.ptr();
            // Blocks of 64 input columns per task: each task writes its own rows of the transpose.
            (0..depth.div_ceil(64)).into_par_iter().for_each(|blk| {
                let cols = blk * 64..(blk * 64 + 64).min(depth);
                for o in 0..out {
                    let row = &w[o * depth..(o + 1) * depth];
                    for c in cols.clone() {
                        // SAFETY: value (c, o) of the transpose, inside it and in this task's rows.
                        unsafe { tp.write(c * out + o, row[c]) };
                    }
                }
            });
            // SAFETY: the tasks' rows cover every row, each row every column.
            Ok(unsafe { t.assume_written() })
        })?;
        Ok(Self { data: Arc::new(data), offset: 0, ld: out, depth, out })
    }

    /// The view of the weight's in columns `first..first + n` (rows of the transpose).
    pub fn inputs(&self, first: usize, n: usize) -> Result<Self> {
        if first + n > self.depth {
            bail!("transposed weight: in columns {first}..{} of {}", first + n, self.depth);
        }
        Ok(Self { offset: self.offset + first * self.ld, depth: n, ..self.clone() })
    }

    /// The view of the weight's first `n` out rows (columns of the transpose).
    pub fn first_outputs(&self, n: usize) -> Result<Self> {
        if n > self.out {
            bail!("transposed weight: {n} out rows of {}", self.out);
        }
        Ok(Self { out: n, ..self.clone() })
    }

    /// (out, in) of the weight block the view covers.
    pub fn dims(&self) -> (usize, usize) {
        (self.out, self.depth)
    }

    /// The whole transpose the view is of.
    #[cfg(test)]
    pub(crate) fn data(&self) -> Arc<Vec<f32>> {
        self.data.clone()
    }

    /// The view's first value and its row stride.
    fn operand(&self) -> (*const f32, usize) {
        (self.data[self.offset..].as_ptr(), self.ld)
    }
}

/// Whether a product of `m` rows by a weight of `n` outputs over `k` inputs reads the weight's
/// transpose: where the gemm kernels then run the same arithmetic as on the weight itself,
/// reading it in place instead of packing it. That holds on their blocked path with whole
/// register columns of outputs, which excludes one-row products (matrix-vector kernels), very
/// small ones (a horizontal kernel) and depths of two or less.
pub(crate) fn reads_transposed(m: usize, n: usize, k: usize) -> bool {
    m >= 2 && n >= 16 && n % 16 == 0 && m * n > 16 * 16 && k > 2
}

/// x (…, in) · weight (out, in)ᵀ + bias (out), with the weight as PyTorch stores it.
pub fn linear(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    linear_with(x, weight, bias, None)
}

/// [`linear`] with, where given, the weight's transpose ([`Transposed`]) read in place of the
/// weight on the CPU: the same values, bit for bit.
pub fn linear_with(
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
    transposed: Option<&Transposed>,
) -> Result<Tensor> {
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
    if let Some(t) = transposed {
        if t.dims() != (out, d_in) {
            bail!("linear: a transposed weight {:?} for the weight {:?}", t.dims(), weight.dims());
        }
    }
    let op = Gemm { rows: x.elem_count() / d_in.max(1), d_in, out, transposed: transposed.cloned() };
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

/// [`gemm_nt`] with, where given, b's transpose (k × n, a [`Transposed`] view of b) read in
/// place of b where [`reads_transposed`] says it gives the same values.
///
/// # Safety
/// As [`gemm_nt`]; a given view must be b's transpose (checked: its dimensions).
pub(crate) unsafe fn gemm_nt_with(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    accumulate: bool,
    a: (*const f32, usize),
    b: (*const f32, usize),
    bt: Option<&Transposed>,
) {
    match bt {
        Some(t) if t.dims() == (n, k) && reads_transposed(m, n, k) => {
            let (p, ld) = t.operand();
            gemm_strided(m, n, k, dst, accumulate, Operand::rows(a.0, a.1), Operand::rows(p, ld))
        }
        _ => gemm_nt(m, n, k, dst, accumulate, a, b),
    }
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

#[derive(Clone)]
struct Gemm {
    rows: usize,
    d_in: usize,
    out: usize,
    transposed: Option<Transposed>,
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
        unsafe {
            gemm_nt_with(m, n, k, dst, read_dst, (x.as_ptr(), k), (w.as_ptr(), k), self.transposed.as_ref())
        };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::randn;
    use rand::{Rng, SeedableRng};

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// a (m × k) · b (n × k)ᵀ, onto `start` with `accumulate`, through gemm_nt_with.
    fn product(
        a: &[f32],
        (m, n, k): (usize, usize, usize),
        (b, ldb): (&[f32], usize),
        bt: Option<&Transposed>,
        start: Option<&[f32]>,
    ) -> Vec<f32> {
        let mut dst = start.map_or(vec![0.0; m * n], |s| s.to_vec());
        // SAFETY: dst holds m·n values, a m rows of k, b n rows of k at stride ldb.
        unsafe {
            gemm_nt_with(m, n, k, dst.as_mut_ptr(), start.is_some(), (a.as_ptr(), k), (b.as_ptr(), ldb), bt)
        };
        dst
    }

    #[test]
    fn the_transpose_holds_the_weight_by_columns() {
        let w = randn(&[5, 7], 1);
        let t = Transposed::new(&w).unwrap();
        assert_eq!(t.dims(), (5, 7));
        assert_eq!(*t.data, values(&w.t().unwrap().contiguous().unwrap()));
        assert_eq!(t.inputs(2, 3).unwrap().dims(), (5, 3));
        assert_eq!(t.first_outputs(4).unwrap().dims(), (4, 7));
        assert!(t.inputs(5, 3).is_err() && t.first_outputs(6).is_err());
    }

    #[test]
    fn products_through_the_transpose_keep_their_bits() {
        // Random shapes on both sides of the rule, whole weights and views of them (an in-column
        // block and the first out rows, as in_proj's halves and out_proj's head read them), with
        // and without accumulation.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut transposed = 0;
        for case in 0..60u64 {
            let m = [1, 2, 3, 17, 40, 97, 184][rng.random_range(0..7)];
            let n_full = [8, 16, 35, 48, 96, 128, 512][rng.random_range(0..7)];
            let n = if case % 3 == 0 { n_full / 2 } else { n_full };
            let (k_full, first) = ([2, 3, 24, 64, 300][rng.random_range(0..5)], rng.random_range(0..4));
            let k = k_full;
            let w = randn(&[n_full, first + k], 10 + case);
            let t = Transposed::new(&w).unwrap().inputs(first, k).unwrap().first_outputs(n).unwrap();
            let wv = values(&w);
            let a = values(&randn(&[m, k], 100 + case));
            let start = values(&randn(&[m, n], 200 + case));
            let b = (&wv[first..], first + k);
            for s in [None, Some(&start[..])] {
                let plain = product(&a, (m, n, k), b, None, s);
                let via = product(&a, (m, n, k), b, Some(&t), s);
                let same = plain.iter().zip(&via).all(|(p, q)| p.to_bits() == q.to_bits());
                assert!(same, "m {m}, n {n} of {n_full}, k {k} from {first}: values changed");
            }
            transposed += reads_transposed(m, n, k) as usize;
        }
        assert!(transposed >= 15, "only {transposed} cases read the transpose");
    }

    #[test]
    fn a_transpose_of_another_shape_is_an_error() {
        let (x, w) = (randn(&[4, 6], 1), randn(&[32, 6], 2));
        let other = Transposed::new(&randn(&[16, 6], 3)).unwrap();
        assert!(linear_with(&x, &w, None, Some(&other)).is_err());
        let t = Transposed::new(&w).unwrap();
        let b = randn(&[32], 4);
        assert_eq!(
            values(&linear_with(&x, &w, Some(&b), Some(&t)).unwrap()),
            values(&linear(&x, &w, Some(&b)).unwrap())
        );
    }
}
