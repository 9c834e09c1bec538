//! Shared helpers of the fused kernels: slice access, a vectorisable exp, disjoint parallel writes.

use candle_core::{bail, CpuStorage, Layout, Result, Storage, Tensor};

/// The f32 data of a contiguous CPU storage.
pub(crate) fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(d) => d,
        _ => bail!("{what}: expected an f32 tensor"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!("{what}: expected a contiguous tensor"),
    }
}

/// Runs `f` on the f32 data of `t` (made contiguous first), on the CPU.
pub(crate) fn with_data<R>(t: &Tensor, what: &str, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    let (st, l) = t.storage_and_layout();
    match &*st {
        Storage::Cpu(c) => f(slice(c, l, what)?),
        _ => bail!("{what}: fused kernels run on the CPU only"),
    }
}

/// A raw pointer that tasks writing disjoint ranges may share.
#[derive(Clone, Copy)]
pub(crate) struct SharedMut(pub *mut f32);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// Writes `v` at `i`. Callers guarantee that no two tasks write the same index.
    #[inline(always)]
    pub(crate) unsafe fn write(self, i: usize, v: f32) {
        *self.0.add(i) = v;
    }

    /// Elements `i..i + n` as not yet written values, for a task that fills its own range.
    ///
    /// # Safety
    /// The range must lie inside the buffer, and no other task may touch it meanwhile.
    #[inline(always)]
    pub(crate) unsafe fn uninit_row<'a>(self, i: usize, n: usize) -> &'a mut [std::mem::MaybeUninit<f32>] {
        std::slice::from_raw_parts_mut(self.0.add(i).cast(), n)
    }

    /// The address of element `i`, for a task's copy into its own range.
    #[inline(always)]
    pub(crate) fn at(self, i: usize) -> *mut f32 {
        self.0.wrapping_add(i)
    }
}

/// Filled values as a buffer to write over (every value stays initialised).
pub(crate) fn as_uninit(v: &mut [f32]) -> &mut [std::mem::MaybeUninit<f32>] {
    // SAFETY: MaybeUninit<f32> has f32's layout, and writes through it keep values initialised.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast(), v.len()) }
}

/// An f32 buffer of `n` values that the caller fills completely through [`Unfilled::ptr`]
/// before [`Unfilled::assume_written`]: skips the zero-fill of `vec![0.0; n]` for outputs that
/// every element of is written anyway.
pub(crate) struct Unfilled {
    buf: Vec<f32>,
    n: usize,
}

impl Unfilled {
    /// Room for `n` values, none written yet.
    pub(crate) fn new(n: usize) -> Self {
        Self { buf: Vec::with_capacity(n), n }
    }

    /// Room for `n` values, and capacity for `room` ≥ n (the filled vector can grow to `room`
    /// values without moving).
    pub(crate) fn with_room(n: usize, room: usize) -> Self {
        Self { buf: Vec::with_capacity(room.max(n)), n }
    }

    /// The start of the buffer, for disjoint writes.
    pub(crate) fn ptr(&mut self) -> SharedMut {
        SharedMut(self.buf.as_mut_ptr())
    }

    /// The filled vector.
    ///
    /// # Safety
    /// Every one of the `n` values must have been written.
    pub(crate) unsafe fn assume_written(mut self) -> Vec<f32> {
        self.buf.set_len(self.n);
        self.buf
    }
}

/// exp(x) for f32 with a relative error below 3e-7 on [-87, 88]; branch-free and free of
/// checked arithmetic, so loops over it vectorise.
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    let x = x.max(-87.0).min(88.0);
    // Round x·log2(e) to the nearest integer n with the 1.5·2^23 trick: n sits in the low
    // mantissa bits of `t`.
    let t = x * std::f32::consts::LOG2_E + 12_582_912.0;
    let n = t - 12_582_912.0;
    // Cody-Waite reduction: r = x - n·ln2 in two parts.
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    // Degree-6 polynomial of exp on [-ln2/2, ln2/2].
    let p = 1.0
        + r * (1.0
            + r * (0.5 + r * (0.166_666_67 + r * (0.041_666_668 + r * (0.008_333_457 + r * 0.001_388_939)))));
    // 2^n from the integer in t's mantissa: ((n + 127) << 23).
    let bits = t.to_bits().wrapping_sub(0x4B40_0000).wrapping_add(127) << 23;
    p * f32::from_bits(bits)
}

/// The logistic function, with the vectorisable [`exp`].
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// SiLU(x) = x·σ(x).
#[inline(always)]
pub(crate) fn silu(x: f32) -> f32 {
    x * sigmoid(x)
}

/// d SiLU / dx = σ(x)·(1 + x·(1 − σ(x))).
#[inline(always)]
pub(crate) fn silu_grad(x: f32) -> f32 {
    let s = sigmoid(x);
    s * (1.0 + x * (1.0 - s))
}

/// Sums per-task partial buffers of length `n` (laid end to end) in a fixed order.
pub(crate) fn reduce_partials(parts: &[f32], n: usize) -> Vec<f32> {
    let mut out = vec![0f32; n];
    for p in parts.chunks_exact(n) {
        for (o, v) in out.iter_mut().zip(p) {
            *o += v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_accurate() {
        let mut worst = 0f64;
        let mut x = -80.0f32;
        while x < 80.0 {
            let r = (exp(x) as f64 - (x as f64).exp()).abs() / (x as f64).exp();
            worst = worst.max(r);
            x += 0.0137;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp(-200.0) < 1e-37, true);
    }

    #[test]
    fn vector_softplus_matches_definition() {
        let xs: Vec<f32> = (0..400).map(|i| -30.0 + i as f32 * 0.15).collect();
        let mut out = vec![0f32; xs.len()];
        softplus_into(&xs, &vec![0.0; xs.len()], &mut out);
        for (x, o) in xs.iter().zip(&out) {
            let r = (1.0 + (*x as f64).exp()).ln();
            assert!((*o as f64 - r).abs() <= 3e-7 * r.max(1e-30) + 1e-12, "{x}: {o} vs {r}");
        }
    }
}

/// ln(1 + u) for u in [0, 1] via 2·atanh(u / (2 + u)), relative error below 1e-7; vectorisable.
#[inline(always)]
fn ln_1p_unit(u: f32) -> f32 {
    let s = u / (2.0 + u);
    let s2 = s * s;
    let p = 1.0
        + s2 * (1.0 / 3.0
            + s2 * (0.2 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0 + s2 * (1.0 / 13.0))))));
    2.0 * s * p
}

/// softplus over a slice: out[i] = log(1 + e^{x[i] + bias[i]}), computed as
/// max(x, 0) + ln(1 + e^{−|x|}) with the vectorisable [`exp`]; matches PyTorch's softplus to
/// f32 rounding (its threshold-20 identity differs by < 2.1e-9).
#[inline(always)]
pub(crate) fn softplus_into(x: &[f32], bias: &[f32], out: &mut [f32]) {
    for ((o, &v), &b) in out.iter_mut().zip(x).zip(bias) {
        let v = v + b;
        *o = v.max(0.0) + ln_1p_unit(exp(-v.abs()));
    }
}

/// `$vis fn $name(args)`: `$generic(args)` compiled for AVX-512 and for AVX2 + FMA as well,
/// the widest this CPU runs picked at run time. The arithmetic is the generic function's, so
/// the values are the same on every path (Rust never fuses a multiply and an add by itself).
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident = $generic:ident($($arg:ident : $ty:ty),*)) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) {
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
pub(crate) use multiversion;

#[inline(always)]
fn add_product_generic(out: &mut [f32], w: &[f32], x: &[f32]) {
    for ((o, &w), &x) in out.iter_mut().zip(w).zip(x) {
        *o += w * x;
    }
}

#[inline(always)]
fn silu_in_place_generic(v: &mut [f32]) {
    for v in v.iter_mut() {
        *v = silu(*v);
    }
}

#[inline(always)]
fn gate_into_generic(out: &mut [f32], y: &[f32], z: &[f32]) {
    for ((o, &yv), &z) in out.iter_mut().zip(y).zip(z) {
        *o = yv * silu(z);
    }
}

#[inline(always)]
fn scale_by_generic(out: &mut [f32], x: &[f32], s: f32, w: &[f32]) {
    for ((o, &x), &w) in out.iter_mut().zip(x).zip(w) {
        *o = x * s * w;
    }
}

#[inline(always)]
fn scaled_into_generic(out: &mut [std::mem::MaybeUninit<f32>], x: &[f32], s: f32) {
    for (o, &x) in out.iter_mut().zip(x) {
        o.write(x * s);
    }
}

multiversion!(
    /// out += w ⊙ x.
    pub(crate) fn add_product = add_product_generic(out: &mut [f32], w: &[f32], x: &[f32]));
multiversion!(
    /// v = SiLU(v) ([`silu`]).
    pub(crate) fn silu_in_place = silu_in_place_generic(v: &mut [f32]));
multiversion!(
    /// out = y ⊙ SiLU(z).
    pub(crate) fn gate_into = gate_into_generic(out: &mut [f32], y: &[f32], z: &[f32]));
multiversion!(
    /// out = x · s ⊙ w, multiplied in that order.
    pub(crate) fn scale_by = scale_by_generic(out: &mut [f32], x: &[f32], s: f32, w: &[f32]));
multiversion!(
    /// out = x · s, into values not yet written.
    pub(crate) fn scaled_into = scaled_into_generic(out: &mut [std::mem::MaybeUninit<f32>], x: &[f32], s: f32));
