//! Matrix products in bf16 on Intel AMX tiles (inference only, opt-in): the inputs are rounded
//! to bf16 (8 significant bits), the products summed in f32. Relative errors are about 1e-3 of
//! Σ|a·b|, against about 1e-7 for the f32 products elsewhere.
//!
//! A weight is packed once ([`PackedBf16`]) into the tile layout the `tdpbf16ps` instruction
//! reads (pairs of consecutive k for 16 output columns per 64-byte row); the activations are
//! rounded and padded on every call. A C block of 32×32 uses four accumulator tiles, two A and
//! two B tiles; the column blocks are shared among the threads.

use super::kernel::{multiversion, with_data};
use candle_core::{bail, Result, Tensor};
use rayon::prelude::*;
use std::sync::OnceLock;

mod detect;

/// Rows, columns and depth of one tile product, and of the blocks the kernel pads to.
const BLOCK: usize = 32;

/// Rows of A per task (256 rows of bf16 at k = 512: 256 KiB).
const ROWS: usize = 256;

/// f32 → bf16 with rounding to nearest, ties to even (finite inputs).
#[inline(always)]
fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    (b.wrapping_add(0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

#[inline(always)]
fn to_bf16_generic(out: &mut [u16], x: &[f32]) {
    for (o, &v) in out.iter_mut().zip(x) {
        *o = bf16(v);
    }
}

multiversion!(
    /// out = x rounded to bf16 ([`bf16`]).
    fn to_bf16 = to_bf16_generic(out: &mut [u16], x: &[f32])
);

/// Whether this CPU and OS run AMX bf16 products (asks the kernel for the tile state once).
pub fn bf16_available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(detect::detect)
}

/// A weight (n × k, PyTorch's (out, in)) rounded to bf16 and laid out for the tiles: for every
/// block of 16 output columns and every pair of k, 16 pairs; n and k padded with zeros to
/// multiples of 32.
#[derive(Debug, Clone)]
pub struct PackedBf16 {
    n: usize,
    k: usize,
    data: Vec<u16>,
}

impl PackedBf16 {
    /// Packs the f32 weight `w` (n, k); an error unless it is a 2-D f32 CPU tensor.
    pub fn new(w: &Tensor) -> Result<Self> {
        let (n, k) = w.dims2()?;
        let (np, kp) = (n.next_multiple_of(BLOCK), k.next_multiple_of(BLOCK));
        let data = with_data(w, "bf16 weight", |wv| {
            let mut data = vec![0u16; np * kp];
            // Block jb, pair p: 16 columns × (k = 2p, 2p + 1), 64 bytes.
            data.par_chunks_mut(16 * kp).enumerate().for_each(|(jb, blk)| {
                for c in 0..16 {
                    let j = jb * 16 + c;
                    if j >= n {
                        break;
                    }
                    for (kk, &v) in wv[j * k..(j + 1) * k].iter().enumerate() {
                        blk[((kk / 2) * 16 + c) * 2 + kk % 2] = bf16(v);
                    }
                }
            });
            Ok(data)
        })?;
        Ok(Self { n, k, data })
    }

    /// Output columns n.
    pub fn out(&self) -> usize {
        self.n
    }

    /// Input depth k.
    pub fn depth(&self) -> usize {
        self.k
    }
}

/// y = x·Wᵀ for x (…, k) and a packed weight W (n, k) in bf16 on AMX tiles, giving (…, n); with
/// `add` (…, n), y = add + x·Wᵀ. Errors where AMX is unavailable ([`bf16_available`]).
pub fn linear_bf16(x: &Tensor, w: &PackedBf16, add: Option<&Tensor>) -> Result<Tensor> {
    require_bf16()?;
    let k = x.dim(candle_core::D::Minus1)?;
    let m = x.elem_count() / k.max(1);
    let mut dims = x.dims().to_vec();
    *dims.last_mut().expect("rank ≥ 1") = w.n;
    if k != w.k || add.is_some_and(|a| a.dims() != dims.as_slice()) {
        bail!(
            "linear_bf16: input {:?}, weight ({}, {}), addend {:?} do not fit",
            x.dims(),
            w.n,
            w.k,
            add.map(|a| a.dims().to_vec())
        );
    }
    let onto = add.map(|a| a.flatten_all()?.to_vec1::<f32>()).transpose()?;
    let y = with_data(x, "bf16 input", |xv| Ok(linear_bf16_rows(xv, m, w, onto)))?;
    Tensor::from_vec(y, dims, x.device())
}

/// An error unless this CPU and OS run AMX bf16 products ([`bf16_available`]).
pub(crate) fn require_bf16() -> Result<()> {
    if !bf16_available() {
        bail!("bf16 products need a CPU with AMX (amx-bf16, amx-tile) and Linux's permission for its tiles");
    }
    Ok(())
}

/// x·Wᵀ (m rows of n values) for x (m rows of k values); with `onto` (m rows of n values),
/// onto + x·Wᵀ, the products summed onto its values in the tiles where n needs no padding (no
/// separate pass). The caller checks [`require_bf16`] and the shapes.
pub(crate) fn linear_bf16_rows(xv: &[f32], m: usize, w: &PackedBf16, onto: Option<Vec<f32>>) -> Vec<f32> {
    let (n, k) = (w.n, w.k);
    let (mp, np, kp) = (m.next_multiple_of(BLOCK), n.next_multiple_of(BLOCK), k.next_multiple_of(BLOCK));
    // A's rows one cache line longer than kp: at kp = 2048 a plain stride of 4 KiB puts the 16
    // rows of a tile load in one L1 set. Only the columns k..kp and the rows m..mp that the
    // tiles read past x are zeroed.
    let lda = kp + BLOCK;
    let mut a: Vec<u16> = Vec::with_capacity(mp * lda);
    // SAFETY: u16 has no invalid values; every value the tiles read is written below (x's
    // values, the zero padding), and the lda − kp values past each row are never read.
    #[allow(clippy::uninit_vec)]
    unsafe {
        a.set_len(mp * lda)
    };
    a.par_chunks_mut(lda).enumerate().for_each(|(i, ar)| match i < m {
        true => {
            to_bf16(&mut ar[..k], &xv[i * k..(i + 1) * k]);
            ar[k..kp].fill(0);
        }
        false => ar[..kp].fill(0),
    });
    // C (mp × np): the values to sum onto where n = np (the pad rows zero), else written whole
    // and the values added after.
    let (mut c, later, acc) = match onto {
        Some(mut c) if n == np => {
            c.resize(mp * np, 0.0);
            (c, None, true)
        }
        other => (Vec::with_capacity(mp * np), other, false),
    };
    let cp = super::kernel::SharedMut(c.as_mut_ptr());
    // One task per (chunk of rows, block of 32 columns): a task's rows of A and columns of B
    // stay in cache. Few column blocks (a narrow product such as x_proj's 96 columns) split the
    // rows finer, so that every thread gets tasks.
    let blocks = np / BLOCK;
    let want = (4 * rayon::current_num_threads()).div_ceil(blocks);
    let rows = mp.div_ceil(want).next_multiple_of(BLOCK).clamp(BLOCK, ROWS);
    let chunks = mp.div_ceil(rows);
    (0..chunks * blocks).into_par_iter().for_each(|t| {
        let (i0, j0) = ((t / blocks) * rows, (t % blocks) * BLOCK);
        // SAFETY: `a` holds mp rows of lda ≥ kp values and the packed weight np × kp values; c
        // has room for mp × np values (initialised where `acc`); the task writes only rows
        // i0..i0 + rows (within mp) of the columns j0..j0 + 32 of C.
        unsafe {
            tile_block(np, kp, (a.as_ptr(), lda), w.data.as_ptr(), cp, i0..(i0 + rows).min(mp), j0, acc)
        }
    });
    // SAFETY: the tasks cover every row block of mp and every column block of np.
    unsafe { c.set_len(mp * np) };
    let mut y = if n == np {
        // Where n needs no padding, C's first m rows are y as they lie.
        c.truncate(m * n);
        c
    } else {
        let mut y = vec![0f32; m * n];
        y.par_chunks_mut(n.max(1)).zip(c.par_chunks(np)).for_each(|(yr, cr)| yr.copy_from_slice(&cr[..n]));
        y
    };
    if let Some(base) = later {
        y.par_iter_mut().zip(base.par_iter()).for_each(|(o, &v)| *o += v);
    }
    y
}

/// 64-byte tile configuration: palette 1, eight tiles of 16 rows × 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

/// Rows `rows` and columns j0..j0 + 32 of C = A·B (with `acc`, C += A·B: the accumulators start
/// from C's values), 32 × 32 blocks of four accumulators.
///
/// # Safety
/// AMX must be available and enabled ([`bf16_available`]); `a` must hold the rows of bf16
/// values (kp each, `a.1` ≥ kp apart), `b` the packed np × kp, `c` room for those rows of np f32 values (initialised with `acc`); the row
/// bounds, np and kp multiples of 32.
#[cfg(target_arch = "x86_64")]
unsafe fn tile_block(
    np: usize,
    kp: usize,
    (a, a_stride): (*const u16, usize),
    b: *const u16,
    c: super::kernel::SharedMut,
    rows: std::ops::Range<usize>,
    j0: usize,
    acc: bool,
) {
    use std::arch::asm;
    let mut cfg = TileConfig([0; 64]);
    cfg.0[0] = 1;
    for t in 0..8 {
        cfg.0[16 + 2 * t] = 64;
        cfg.0[48 + t] = 16;
    }
    asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack));
    let (lda, ldc, s64) = ((a_stride * 2) as isize, (np * 4) as isize, 64isize);
    let pairs = kp / 2;
    let (b0, b1) = (b.add((j0 / 16) * pairs * 32), b.add((j0 / 16 + 1) * pairs * 32));
    for i0 in rows.step_by(BLOCK) {
        let c00 = c.0.add(i0 * np + j0);
        // The four accumulator tiles of the block at c00, moved by the four instructions given.
        macro_rules! c_tiles {
            ($($insn:literal),+) => {
                asm!(
                    $($insn),+,
                    c00 = in(reg) c00,
                    c01 = in(reg) c00.add(16),
                    c10 = in(reg) c00.add(16 * np),
                    c11 = in(reg) c00.add(16 * np + 16),
                    ldc = in(reg) ldc,
                    options(nostack)
                )
            };
        }
        match acc {
            true => c_tiles!(
                "tileloadd tmm0, [{c00} + {ldc}*1]",
                "tileloadd tmm1, [{c01} + {ldc}*1]",
                "tileloadd tmm2, [{c10} + {ldc}*1]",
                "tileloadd tmm3, [{c11} + {ldc}*1]"
            ),
            false => {
                asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack))
            }
        }
        for kb in 0..kp / BLOCK {
            asm!(
                "tileloadd tmm4, [{a0} + {lda}*1]",
                "tileloadd tmm5, [{a1} + {lda}*1]",
                "tileloadd tmm6, [{b0} + {s}*1]",
                "tileloadd tmm7, [{b1} + {s}*1]",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                "tdpbf16ps tmm2, tmm5, tmm6",
                "tdpbf16ps tmm3, tmm5, tmm7",
                a0 = in(reg) a.add(i0 * a_stride + kb * BLOCK),
                a1 = in(reg) a.add((i0 + 16) * a_stride + kb * BLOCK),
                b0 = in(reg) b0.add(16 * kb * 32),
                b1 = in(reg) b1.add(16 * kb * 32),
                lda = in(reg) lda,
                s = in(reg) s64,
                options(nostack)
            );
        }
        c_tiles!(
            "tilestored [{c00} + {ldc}*1], tmm0",
            "tilestored [{c01} + {ldc}*1], tmm1",
            "tilestored [{c10} + {ldc}*1], tmm2",
            "tilestored [{c11} + {ldc}*1], tmm3"
        );
    }
    asm!("tilerelease", options(nostack));
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn tile_block(
    _: usize,
    _: usize,
    _: (*const u16, usize),
    _: *const u16,
    _: super::kernel::SharedMut,
    _: std::ops::Range<usize>,
    _: usize,
    _: bool,
) {
    unreachable!("bf16_available is false off x86-64")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::randn;

    #[test]
    fn bf16_rounding_is_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3F80);
        assert_eq!(bf16(f32::from_bits(0x3F80_8000)), 0x3F80, "a tie rounds to the even 0x3F80");
        assert_eq!(bf16(f32::from_bits(0x3F81_8000)), 0x3F82, "a tie rounds to the even 0x3F82");
        assert_eq!(bf16(f32::from_bits(0x3F80_8001)), 0x3F81);
        assert_eq!(bf16(-2.0), 0xC000);
    }

    /// Without AMX the tile product is an error that says what it needs (every CPU).
    #[test]
    fn tile_products_are_refused_without_amx() {
        let packed = PackedBf16::new(&randn(&[40, 64], 4)).unwrap();
        let got = linear_bf16(&randn(&[3, 64], 5), &packed, None);
        match bf16_available() {
            true => assert!(got.is_ok()),
            false => assert!(got.unwrap_err().to_string().contains("AMX")),
        }
    }

    #[test]
    #[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
    fn tile_products_match_f32_within_bf16_rounding() {
        if !bf16_available() {
            // Run with --ignored on a CPU without AMX.
            println!("skipped: no AMX bf16 on this CPU, the tile kernel did not run");
            return;
        }
        // Shapes that pad m, n and k; 300 rows span two row chunks.
        for (m, n, k) in [(37, 45, 70), (64, 96, 64), (5, 16, 33), (300, 40, 64)] {
            let (x, w) = (randn(&[m, k], 1), randn(&[n, k], 2));
            let add = randn(&[m, n], 3);
            let got = linear_bf16(&x, &PackedBf16::new(&w).unwrap(), Some(&add)).unwrap();
            let want = (x.matmul(&w.t().unwrap()).unwrap() + &add).unwrap();
            let scale = x.abs().unwrap().matmul(&w.abs().unwrap().t().unwrap()).unwrap();
            let err = ((got - &want).unwrap().abs().unwrap() / (scale + 1e-3).unwrap()).unwrap();
            let worst = err.max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(worst < 8e-3, "({m}, {n}, {k}): worst relative error {worst}");
        }
        let packed = PackedBf16::new(&randn(&[8, 6], 4)).unwrap();
        assert!(linear_bf16(&randn(&[3, 5], 5), &packed, None).is_err());
    }
}
