//! A streaming prefix cache for HOIMamba sampling: the denoiser's state after a clip's anchored
//! past, kept between forecasts so that a past grown by new tokens runs only those tokens.
//!
//! During sampling the first n_obs slots (the past) hold the clean latent f at every timestep,
//! and HOIMamba with concatenated egomotion and causal scans is causal, so its state after the
//! past depends only on the past rows of f and of the egomotion m, their positions and the
//! timestep. [`PrefixCache`] keeps, for one clip and every timestep of a sampler, each block's
//! state after the cached past tokens (the conv inputs the next token's convolution reads and
//! the selective-scan state), the denoiser's output on those tokens and the tokens' f and m rows
//! themselves. [`PrefixCache::sync`] reuses the cache where the new past starts with the cached
//! tokens, bit for bit, under the same timesteps and model, and runs the remaining past tokens
//! through the blocks from there; anything else recomputes the past from its first token. A
//! sampling run then computes only the future tokens of its samples, from the cached states
//! ([`crate::diffusion::SamplingPipeline::run_many_cached`]).

use super::shared::arith;
use super::{BlockBf16, BranchBf16, MambaBlock, ScanBranch};
use crate::denoiser::{HoiMamba, SharedHoiMamba};
use crate::diffusion::PreparedDenoiser;
use crate::error::{Error, Result};
use crate::madiff::Encoded;
use crate::ops::{self, FixedHalf};
use candle_core::{DType, Tensor, TensorId};
use std::cell::RefCell;
use std::sync::Arc;

/// What one sync of a [`PrefixCache`] did with the past tokens of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Whether the run continued the cache; false where the denoiser cannot cache and the run
    /// took the ordinary path ([`crate::diffusion::SamplingPipeline::run_many`]).
    pub cached: bool,
    /// Past tokens whose states came from the cache.
    pub reused: usize,
    /// Past tokens run through the denoiser to bring the cache up to the run's past.
    pub computed: usize,
}

/// The state of one causal scan branch after a run of tokens, for every cached timestep
/// (batch item i is timestep i).
#[derive(Debug, Clone)]
struct BranchState {
    /// The in_proj outputs xz (T, taps, 2·D_inner) of the last taps = min(tokens, d_conv − 1)
    /// tokens, the conv inputs the next token reads; `None` before any token or for d_conv 1.
    hist: Option<Tensor>,
    /// The selective-scan states (T, N, D_inner); `None` (zeros) before any token.
    scan: Option<Tensor>,
}

impl BranchState {
    const EMPTY: Self = Self { hist: None, scan: None };

    /// The state of timestep `i` alone, as a batch of one.
    fn item(&self, i: usize) -> candle_core::Result<Self> {
        let pick = |t: &Option<Tensor>| t.as_ref().map(|t| t.narrow(0, i, 1)).transpose();
        Ok(Self { hist: pick(&self.hist)?, scan: pick(&self.scan)? })
    }
}

impl ScanBranch {
    /// y (items, len, D_inner) of a causal branch for the in_proj output xz (items, len,
    /// 2·D_inner) of tokens that follow `state` (item b continues state item b mod its count),
    /// and with `keep` the state after them (then xz and the state have the same item count).
    fn continue_from(
        &self,
        xz: &Tensor,
        state: &BranchState,
        keep: bool,
        fast: Option<&BranchBf16>,
    ) -> candle_core::Result<(Tensor, Option<BranchState>)> {
        if self.reverse {
            candle_core::bail!("a prefix cache needs causal scans");
        }
        let xc = match &state.hist {
            Some(h) => ops::causal_conv1d_silu_after(xz, h, &self.conv_w, &self.conv_b)?,
            None => ops::causal_conv1d_silu(xz, &self.conv_w, &self.conv_b, false)?,
        };
        let dtbc = self.dtbc(&xc, fast)?;
        let (y, fin) =
            ops::selective_scan_carry(&xc, &dtbc, &self.scan_params()?, state.scan.as_ref(), arith(fast))?;
        if !keep {
            return Ok((y, None));
        }
        let taps = self.conv_w.dim(2)? - 1;
        let joined = match &state.hist {
            Some(h) => Tensor::cat(&[h, xz], 1)?,
            None => xz.clone(),
        };
        let n = joined.dim(1)?;
        let hist = match n.min(taps) {
            0 => None,
            k => Some(joined.narrow(1, n - k, k)?.contiguous()?),
        };
        Ok((y, Some(BranchState { hist, scan: Some(fin) })))
    }

    /// The branch's parameter tensors.
    fn tensors(&self) -> Vec<&Tensor> {
        let mut v = vec![&self.conv_w, &self.conv_b];
        v.extend(self.x_proj.tensors());
        v.extend([self.dt_proj.weight(), &self.dt_b, &self.a_log, &self.d]);
        v
    }
}

/// Latent tokens entering a block ([`MambaBlock::continue_split`]): `tokens` (items, len, H)
/// whose token j has μ's share at row `first + j` of the block's fixed half.
#[derive(Debug, Clone, Copy)]
struct Tokens<'t> {
    tokens: &'t Tensor,
    first: usize,
}

impl Tokens<'_> {
    /// The rows of the tokens, item after item, and their fixed-half rows.
    fn rows(&self) -> candle_core::Result<(Tensor, Vec<usize>)> {
        let (items, len, h) = self.tokens.dims3()?;
        let src = (0..items).flat_map(|_| self.first..self.first + len).collect();
        Ok((self.tokens.reshape((items * len, h))?, src))
    }
}

/// Some rows (rows, C) of `t` back as (items, len, C).
fn unrows(t: &Tensor, first: usize, like: &Tensor) -> candle_core::Result<Tensor> {
    let (items, len, _) = like.dims3()?;
    t.narrow(0, first, items * len)?.reshape((items, len, t.dim(1)?))
}

impl MambaBlock {
    /// h + Mixer(RMSNorm([h, μ]))[..H] for two runs of latent tokens: `past` tokens that follow
    /// `states` (one per branch; item b of the past continues state item b mod their count),
    /// then `future` tokens that follow the past tokens' new states (or `states` without past
    /// tokens; every future item continues state item 0 of one item). μ's share comes from
    /// `fixed` ([`MambaBlock::fixed_half`]) at the rows the [`Tokens`] say. The two large
    /// products run once over the rows of both (the conv and the scans run per run); with
    /// `bf16` the products run in bf16 and the scans in fused arithmetic. Returns the updated
    /// past and future tokens and the states after the past tokens (`states` again without
    /// them).
    fn continue_split(
        &self,
        past: Option<Tokens<'_>>,
        future: Option<Tokens<'_>>,
        fixed: &FixedHalf,
        states: &[BranchState],
        bf16: Option<&BlockBf16>,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Vec<BranchState>)> {
        if states.len() != self.mixer.branches.len() {
            candle_core::bail!(
                "prefix cache: {} states for {} scan branches",
                states.len(),
                self.mixer.branches.len()
            );
        }
        let runs: Vec<Tokens<'_>> = past.iter().chain(future.iter()).copied().collect();
        let Some(h0) = runs.first() else { return Ok((None, None, states.to_vec())) };
        let hd = h0.tokens.dim(2)?;
        let (mut rows, mut src) = (Vec::with_capacity(2), Vec::new());
        for r in &runs {
            let (t, s) = r.rows()?;
            rows.push(t);
            src.extend(s);
        }
        let xz = ops::norm_proj_with_fixed(
            &Tensor::cat(&rows, 0)?,
            fixed,
            &src,
            &self.norm,
            self.mixer.in_proj.weight(),
            self.eps,
            self.in_proj_half(0, hd, bf16.map(|b| &b.in_latent))?,
        )?;
        // Per run: the branches' outputs from its start states, and the states after it.
        let mut gated = Vec::with_capacity(runs.len());
        let (mut start, mut next, mut first) = (states.to_vec(), states.to_vec(), 0);
        for (i, r) in runs.iter().enumerate() {
            let xz_r = unrows(&xz, first, r.tokens)?;
            first += r.tokens.elem_count() / hd;
            let keep = past.is_some() && i == 0;
            let mut y: Option<Tensor> = None;
            for (j, b) in self.mixer.branches.iter().enumerate() {
                let (yb, st) = b.continue_from(&xz_r, &start[j], keep, bf16.map(|w| &w.branches[j]))?;
                y = Some(match y {
                    Some(y) => (y + yb)?,
                    None => yb,
                });
                if let Some(st) = st {
                    next[j] = st;
                }
            }
            let Some(y) = y else { candle_core::bail!("prefix cache: a mixer without scan branches") };
            let g = ops::silu_gate(&y, &xz_r)?;
            gated.push(g.reshape((g.elem_count() / g.dim(2)?, g.dim(2)?))?);
            start = next.clone();
        }
        let gated = Tensor::cat(&gated, 0)?;
        let out = match bf16 {
            Some(w) => ops::linear_bf16(&gated, &w.out_head, None)?,
            None => self.mixer.out_proj.forward_first(&gated, hd)?,
        };
        let (mut first, mut outs) = (0, Vec::with_capacity(2));
        for r in &runs {
            outs.push((r.tokens + unrows(&out, first, r.tokens)?)?);
            first += r.tokens.elem_count() / hd;
        }
        let mut outs = outs.into_iter();
        let past_out = past.and_then(|_| outs.next());
        Ok((past_out, outs.next(), next))
    }

    /// The block's parameter tensors.
    pub(super) fn tensors(&self) -> Vec<&Tensor> {
        let mut v = vec![&self.norm];
        v.extend(self.mixer.in_proj.tensors());
        v.extend(self.mixer.out_proj.tensors());
        for b in &self.mixer.branches {
            v.extend(b.tensors());
        }
        v
    }
}

/// What tells models apart: every parameter tensor's id and shape and a strided sample of its
/// values.
#[derive(Debug, Clone, PartialEq)]
struct ModelKey {
    ids: Vec<TensorId>,
    dims: Vec<Vec<usize>>,
    sample: Vec<u32>,
}

/// Values sampled from every parameter for [`ModelKey`].
const KEY_SAMPLES: usize = 64;

impl ModelKey {
    /// The key of `model`, or `None` where a parameter is a trainable variable (its values may
    /// change under the same id, so nothing computed from them is kept).
    fn of(model: &HoiMamba) -> Result<Option<Self>> {
        let mut tensors = model.embedding().tensors();
        for b in model.blocks() {
            tensors.extend(b.tensors());
        }
        if tensors.iter().any(|t| t.is_variable()) {
            return Ok(None);
        }
        Ok(Some(Self {
            ids: tensors.iter().map(|t| t.id()).collect(),
            dims: tensors.iter().map(|t| t.dims().to_vec()).collect(),
            sample: crate::params::value_sample(&tensors, KEY_SAMPLES)?,
        }))
    }
}

/// Whether two runs of f32 values are equal bit for bit.
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// The state of HOIMamba after the anchored past tokens of one clip, for every timestep of a
/// sampler, kept between sampling runs of a stream whose past grows.
///
/// Holds for each timestep, block and causal scan branch the conv inputs of the last
/// d_conv − 1 cached tokens and the selective-scan state (N × D_inner), the denoiser's output
/// on the cached tokens, and the cached tokens' rows of f and m (so that a later sync can tell
/// which leading tokens are unchanged). [`PrefixCache::sync`] brings it up to a clip's past;
/// [`crate::diffusion::SamplingPipeline::run_many_cached`] samples from it. On the official
/// sizes (6 blocks, D_inner 2048, N 16, d_conv 4) with the 4-step sampler and 24 past tokens it
/// holds about 4.4 MiB ([`PrefixCache::memory_bytes`]); clones share the tensors.
///
/// A cache is tied to the weights it was filled with: it tells models apart by their parameter
/// tensors (ids, shapes and a sample of values), and keeps nothing for a model whose parameters
/// are trainable variables. Weights overwritten in place after a sync (loading a checkpoint into
/// the store the model was built from) are not all seen: [`PrefixCache::clear`] the cache after
/// changing weights.
#[derive(Debug, Clone, Default)]
pub struct PrefixCache {
    key: Option<ModelKey>,
    hidden: usize,
    timesteps: Vec<usize>,
    /// Cached tokens.
    len: usize,
    /// Rows 0..len of f and of m, (len · H) each.
    f: Vec<f32>,
    m: Vec<f32>,
    /// Per block, per branch: the states after the cached tokens, one item per timestep.
    states: Vec<Vec<BranchState>>,
    /// x̂0 rows (T, len, H) of the cached tokens; `None` while none is cached.
    out: Option<Tensor>,
}

impl PrefixCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Past tokens cached.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no past token is cached.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The sampler timesteps the states are for (empty before the first sync).
    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    /// Bytes of the cached states, outputs and rows (tensors shared with clones counted in full).
    pub fn memory_bytes(&self) -> usize {
        let t = |t: &Option<Tensor>| t.as_ref().map_or(0, |t| t.elem_count());
        let states: usize = self.states.iter().flatten().map(|s| t(&s.hist) + t(&s.scan)).sum();
        4 * (states + t(&self.out) + self.f.len() + self.m.len())
    }

    /// Forgets every cached token, state and the model they were computed with.
    pub fn clear(&mut self) {
        *self = Self::default();
    }

    /// Whether `model` can continue a prefix cache: the models [`SharedHoiMamba`] supports
    /// (concatenated egomotion, fused kernels, causal scans).
    pub fn supports(model: &HoiMamba) -> bool {
        SharedHoiMamba::supports(model)
    }

    /// Brings the cache up to the past of one clip: the first `n_obs` tokens of its encoded
    /// conditioning `cond` (batch 1, f32 on the CPU) at the sampler's `timesteps`.
    ///
    /// Reuses the cached tokens where they are the leading tokens of the new past with f and m
    /// rows equal bit for bit, under the same timesteps and model, and runs the remaining past
    /// tokens through every block from the cached states. Anything else (an earlier token
    /// changed, a shorter past, other timesteps, another model) recomputes the past from its
    /// first token: the states after a token in the middle are not kept. Errors on shapes that
    /// do not fit, on other devices or dtypes and for models that cannot cache
    /// ([`PrefixCache::supports`]); the cache is cleared where computing the states fails.
    ///
    /// A sampling run ([`crate::diffusion::SamplingPipeline::run_many_cached`]) syncs by itself,
    /// and cheaper: it runs the new past tokens inside its denoising steps, beside the future
    /// tokens, so that the large weights are read once per step.
    pub fn sync(
        &mut self,
        model: &HoiMamba,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
    ) -> Result<CacheStats> {
        let new = self.reconcile(model, cond, n_obs, timesteps)?;
        let reused = self.len;
        if n_obs > reused {
            let rows = |t: &Tensor| t.narrow(1, reused, n_obs - reused);
            if let Err(e) = self.advance(model, &rows(&cond.latent)?, &rows(&cond.motion)?) {
                self.clear();
                return Err(e);
            }
        }
        (self.f, self.m, self.len) = (new.f, new.m, n_obs);
        Ok(CacheStats { cached: true, reused, computed: n_obs - reused })
    }

    /// Checks a sync's inputs and keeps of the cache what continues into the new past (all of
    /// it or nothing), returning the new past's rows.
    fn reconcile(
        &mut self,
        model: &HoiMamba,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
    ) -> Result<PastRows> {
        if !Self::supports(model) {
            return Err(Error::input(
                "denoiser",
                "a prefix cache needs concatenated egomotion, fused kernels and causal scans",
            ));
        }
        let (f, m) = (&cond.latent, &cond.motion);
        for (name, t) in [("latent", f), ("motion", m)] {
            if !t.device().is_cpu() || t.dtype() != DType::F32 {
                return Err(Error::input(name, "a prefix cache runs on f32 CPU tensors"));
            }
        }
        let (b, l, h) = f.dims3()?;
        let hidden = model.embedding().hidden();
        if b != 1 || h != hidden || m.dims() != f.dims() {
            return Err(Error::input(
                "cond",
                format!(
                    "latent {:?} and motion {:?}; a prefix cache holds one clip (1, L, {hidden})",
                    f.dims(),
                    m.dims()
                ),
            ));
        }
        if n_obs > l {
            return Err(Error::input("n_obs", format!("{n_obs} past tokens in a clip of {l}")));
        }
        if timesteps.is_empty() {
            return Err(Error::input("timesteps", "a prefix cache needs at least one timestep"));
        }
        let key = ModelKey::of(model)?;
        let new = PastRows {
            f: f.narrow(1, 0, n_obs)?.flatten_all()?.to_vec1::<f32>()?,
            m: m.narrow(1, 0, n_obs)?.flatten_all()?.to_vec1::<f32>()?,
        };
        let p = self.len;
        let continues = key.is_some()
            && self.key == key
            && self.hidden == hidden
            && self.timesteps == timesteps
            && p <= n_obs
            && same_bits(&self.f, &new.f[..p * h])
            && same_bits(&self.m, &new.m[..p * h]);
        if !continues {
            self.clear();
            self.key = key;
            self.hidden = hidden;
            self.timesteps = timesteps.to_vec();
            self.states =
                model.blocks().iter().map(|b| vec![BranchState::EMPTY; b.mixer.branches.len()]).collect();
        }
        Ok(new)
    }

    /// Runs the past tokens f_new and m_new (1, n, H), which follow the cached ones, through
    /// every block at every timestep (one batch item per timestep) and appends their states and
    /// outputs.
    fn advance(&mut self, model: &HoiMamba, f_new: &Tensor, m_new: &Tensor) -> Result<()> {
        let emb = model.embedding();
        let (first, steps) = (self.len, self.timesteps.len());
        let mu = emb.motion_at(m_new, first)?;
        let t: Vec<f32> = self.timesteps.iter().map(|&t| t as f32).collect();
        let mut h = emb.latents_at(&Tensor::cat(&vec![f_new; steps], 0)?, &t, first)?;
        for (blk, states) in model.blocks().iter().zip(&mut self.states) {
            let past = Tokens { tokens: &h, first: 0 };
            let (next, _, st) =
                blk.continue_split(Some(past), None, &blk.fixed_half(&mu, None)?, states, None)?;
            h = next.ok_or_else(|| Error::input("prefix cache", "a block without output"))?;
            *states = st;
        }
        self.append(&emb.output(&h)?)?;
        Ok(())
    }

    /// Appends the outputs (T, n, H) of new past tokens.
    fn append(&mut self, out: &Tensor) -> candle_core::Result<()> {
        self.out = Some(match &self.out {
            Some(prev) => Tensor::cat(&[prev, out], 1)?,
            None => out.clone(),
        });
        Ok(())
    }

    /// A sampling run of one clip (`cond`, batch 1) continuing the cache: reconciles the cache
    /// with the clip's first `n_obs` tokens at `timesteps` and binds it to the run, which
    /// computes the past tokens after the reused ones inside its denoising steps and adds them
    /// to the cache once every timestep has run. With `bf16` the future tokens' products run in
    /// bf16 on AMX tiles and their scans in fused arithmetic, and the new past tokens are synced
    /// first, in f32.
    pub(crate) fn start<'a>(
        &'a mut self,
        model: &'a HoiMamba,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
        bf16: bool,
    ) -> Result<(CachedRun<'a>, CacheStats)> {
        if bf16 && !ops::bf16_available() {
            return Err(Error::input("precision", "bf16 needs a CPU with AMX (amx-bf16, amx-tile)"));
        }
        let (stats, new) = match bf16 {
            true => {
                let stats = self.sync(model, cond, n_obs, timesteps)?;
                (stats, PastRows { f: self.f.clone(), m: self.m.clone() })
            }
            false => {
                let new = self.reconcile(model, cond, n_obs, timesteps)?;
                (CacheStats { cached: true, reused: self.len, computed: n_obs - self.len }, new)
            }
        };
        let (l, h, first) = (cond.motion.dim(1)?, self.hidden, self.len);
        // The share of μ of the tokens the run computes: the new past tokens, then the future.
        let bf16: Vec<Arc<BlockBf16>> = match bf16 && l > n_obs {
            true => model.blocks().iter().map(|b| b.bf16_weights(h)).collect::<candle_core::Result<_>>()?,
            false => Vec::new(),
        };
        let fixed = match l - first {
            0 => Vec::new(),
            n => {
                let mu = model.embedding().motion_at(&cond.motion.narrow(1, first, n)?, first)?;
                let blocks = model.blocks().iter().enumerate();
                blocks
                    .map(|(j, b)| b.fixed_half(&mu, bf16.get(j).map(Arc::as_ref)))
                    .collect::<candle_core::Result<_>>()?
            }
        };
        let pending = match n_obs - first {
            0 => None,
            n => Some(Pending {
                f: cond.latent.narrow(1, first, n)?,
                rows: new.clone(),
                staged: vec![None; self.timesteps.len()],
            }),
        };
        let run = CachedRun {
            model,
            state: RefCell::new(RunState { cache: self, pending }),
            past: new.f,
            fixed,
            first,
            n_obs,
            len: l,
            bf16,
        };
        Ok((run, stats))
    }
}

/// The f and m rows (n_obs · H each) of a past.
#[derive(Debug, Clone)]
struct PastRows {
    f: Vec<f32>,
    m: Vec<f32>,
}

/// The past tokens of a run after the cached ones, computed timestep by timestep.
struct Pending {
    /// Their f rows (1, n, H).
    f: Tensor,
    /// The whole past's rows, for the cache once every timestep has run.
    rows: PastRows,
    /// Per timestep, once run: every block's branch states after them (one item) and their
    /// outputs (1, n, H).
    staged: Vec<Option<(Vec<Vec<BranchState>>, Tensor)>>,
}

/// The cache a run continues and what it adds.
struct RunState<'a> {
    cache: &'a mut PrefixCache,
    pending: Option<Pending>,
}

impl RunState<'_> {
    /// Adds the pending tokens to the cache once every timestep has staged them.
    fn commit_if_complete(&mut self) -> candle_core::Result<()> {
        let Some(p) = &self.pending else { return Ok(()) };
        if p.staged.iter().any(Option::is_none) {
            return Ok(());
        }
        let Some(p) = self.pending.take() else { return Ok(()) };
        let staged: Vec<_> = p.staged.into_iter().flatten().collect();
        let c = &mut *self.cache;
        for (j, states) in c.states.iter_mut().enumerate() {
            for (b, st) in states.iter_mut().enumerate() {
                let per_t: Vec<&BranchState> = staged.iter().map(|(s, _)| &s[j][b]).collect();
                let cat = |pick: fn(&BranchState) -> Option<&Tensor>| -> candle_core::Result<Option<Tensor>> {
                    let ts: Option<Vec<&Tensor>> = per_t.iter().map(|s| pick(s)).collect();
                    ts.map(|ts| Tensor::cat(&ts, 0)).transpose()
                };
                *st = BranchState { hist: cat(|s| s.hist.as_ref())?, scan: cat(|s| s.scan.as_ref())? };
            }
        }
        let outs: Vec<&Tensor> = staged.iter().map(|(_, o)| o).collect();
        c.append(&Tensor::cat(&outs, 0)?)?;
        c.len += p.f.dim(1)?;
        (c.f, c.m) = (p.rows.f, p.rows.m);
        Ok(())
    }
}

/// A [`PrefixCache`] bound to one sampling run of its clip ([`PrefixCache::start`]): x̂0 of the
/// cached past slots from the cache, of the other slots computed from the cached states; the
/// past tokens after the cached ones join the cache once every timestep has run them.
pub(crate) struct CachedRun<'a> {
    model: &'a HoiMamba,
    state: RefCell<RunState<'a>>,
    /// The f rows of the run's past (n_obs · H), which the past slots of x_t must hold.
    past: Vec<f32>,
    /// Every block's μ share of the tokens first..L (new past tokens, then the future).
    fixed: Vec<FixedHalf>,
    /// Cached past tokens at the start of the run.
    first: usize,
    /// Past tokens of the run.
    n_obs: usize,
    /// Slots of the clip.
    len: usize,
    /// Packed weights per block where the future tokens' products run in bf16; empty for f32.
    bf16: Vec<Arc<BlockBf16>>,
}

impl CachedRun<'_> {
    /// x̂0 (K, L, H) for K copies x_t (K, L, H) of the clip at timestep `t`, whose past slots
    /// must hold the clip's past rows of f.
    fn forward(&self, x_t: &Tensor, t: usize) -> Result<Tensor> {
        let mut guard = self.state.borrow_mut();
        let st = &mut *guard;
        let (k, l, h) = x_t.dims3()?;
        let c = &*st.cache;
        if l != self.len || h != c.hidden || k == 0 {
            return Err(Error::input(
                "x_t",
                format!(
                    "shape {:?} for a cached clip of {} slots of width {}",
                    x_t.dims(),
                    self.len,
                    c.hidden
                ),
            ));
        }
        let Some(i) = c.timesteps.iter().position(|&s| s == t) else {
            return Err(Error::input("t", format!("timestep {t} is not among the cached {:?}", c.timesteps)));
        };
        let (p, first) = (self.n_obs, self.first);
        if p > 0 {
            let past = x_t.narrow(1, 0, p)?.flatten_all()?.to_vec1::<f32>()?;
            if !past.chunks(p * h).all(|r| same_bits(r, &self.past)) {
                return Err(Error::input("x_t", "past slots that differ from the clip's past"));
            }
        }
        let emb = self.model.embedding();
        // The new past tokens where this timestep has not run them yet.
        let staged = st.pending.as_ref().and_then(|q| q.staged[i].clone());
        let mut hp = match (&st.pending, &staged) {
            (Some(q), None) => Some(emb.latents_at(&q.f, &[t as f32], first)?),
            _ => None,
        };
        let mut z = match l > p {
            true => Some(emb.latents_at(&x_t.narrow(1, p, l - p)?, &vec![t as f32; k], p)?),
            false => None,
        };
        let mut new_states = Vec::with_capacity(c.states.len());
        let fixed =
            |j: usize| self.fixed.get(j).ok_or_else(|| Error::input("prefix cache", "no egomotion share"));
        let blocks = match hp.is_some() || z.is_some() {
            true => self.model.blocks(),
            false => &[],
        };
        for (j, (blk, states)) in blocks.iter().zip(&c.states).enumerate() {
            let base: Vec<BranchState> = match &staged {
                Some((s, _)) => s[j].clone(),
                None => states.iter().map(|s| s.item(i)).collect::<candle_core::Result<_>>()?,
            };
            let past = hp.as_ref().map(|tokens| Tokens { tokens, first: 0 });
            let future = z.as_ref().map(|tokens| Tokens { tokens, first: p - first });
            let (hp_next, z_next, next) =
                blk.continue_split(past, future, fixed(j)?, &base, self.bf16.get(j).map(Arc::as_ref))?;
            (hp, z) = (hp_next, z_next);
            new_states.push(next);
        }
        let new_out = match (hp, staged) {
            (Some(hp), _) => Some(emb.output(&hp)?),
            (None, Some((_, out))) => Some(out),
            (None, None) => None,
        };
        let mut parts = Vec::with_capacity(3);
        // The cached past: `first` tokens while the run's new tokens are pending, all n_obs once
        // they joined the cache.
        if c.len > 0 {
            let out = c.out.as_ref().ok_or_else(|| Error::input("x_t", "a prefix cache without outputs"))?;
            parts.push(out.narrow(0, i, 1)?.narrow(1, 0, c.len)?);
        }
        parts.extend(new_out.clone());
        let mut x0 = match parts.len() {
            0 => None,
            _ => Some(Tensor::cat(&vec![&Tensor::cat(&parts, 1)?; k], 0)?),
        };
        if let Some(z) = z {
            x0 = Some(match x0 {
                Some(past) => Tensor::cat(&[&past, &emb.output(&z)?], 1)?,
                None => emb.output(&z)?,
            });
        }
        if let (Some(q), Some(out)) = (&mut st.pending, new_out) {
            if q.staged[i].is_none() {
                q.staged[i] = Some((new_states, out));
            }
        }
        st.commit_if_complete()?;
        x0.ok_or_else(|| Error::input("x_t", "a clip without slots"))
    }
}

impl PreparedDenoiser for CachedRun<'_> {
    fn denoise(&self, x_t: &Tensor, t: usize) -> Result<Tensor> {
        self.forward(x_t, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{DenoiserKind, ModelConfig, MotionFusion, ScanDirection};
    use crate::diffusion::{CdcGrid, NoiseSchedule, SampleOptions, SamplingPipeline, SeededNoise};
    use crate::madiff::{Madiff, Masks};
    use crate::params::{Kernels, ParamStore};
    use crate::testing::{max_abs_diff, randn};
    use candle_core::Device;

    /// Clip length of the tests.
    const L: usize = 12;

    fn model(cfg: &ModelConfig, seed: u64) -> Madiff {
        Madiff::new(cfg, &ParamStore::new(&Device::Cpu, seed, false)).unwrap()
    }

    /// A random encoded clip of `L` slots for `cfg`.
    fn clip(cfg: &ModelConfig, seed: u64) -> Encoded {
        let r = |i: u64| randn(&[1, L, cfg.hidden], 10 * seed + i);
        Encoded { motion: r(1), visual: r(2), loc: r(3), latent: r(4) }
    }

    fn masks(n_obs: usize) -> Masks {
        Masks::with_observed(&[L], &[n_obs], L, &Device::Cpu).unwrap()
    }

    /// A sampler over `m`: the official sqrt schedule, skipped DDPM with `gap`, CDC or not.
    struct Sampler<'a> {
        m: &'a Madiff,
        schedule: NoiseSchedule,
        gap: usize,
        cdc: bool,
        precision: crate::diffusion::Precision,
    }

    fn sampler(m: &Madiff, gap: usize, cdc: bool) -> Sampler<'_> {
        let precision = crate::diffusion::Precision::F32;
        Sampler { m, schedule: NoiseSchedule::sqrt(1000), gap, cdc, precision }
    }

    impl Sampler<'_> {
        fn pipe(&self, reuse: bool) -> SamplingPipeline<'_> {
            let opts = SampleOptions {
                gap: self.gap,
                cdc: self.cdc.then(CdcGrid::egopat3d),
                ..SampleOptions::official()
            };
            let pipe = SamplingPipeline::from_options(self.m, &self.schedule, &opts);
            SamplingPipeline { reuse, precision: self.precision, ..pipe }
        }

        /// `run_many` with reuse on or off and seed 5.
        fn full(&self, cond: &Encoded, n_obs: usize, k: usize, reuse: bool) -> Tensor {
            self.pipe(reuse).run_many(cond, &masks(n_obs), &mut SeededNoise::new(5), k).unwrap()
        }

        /// `run_many_cached` with seed 5.
        fn cached(
            &self,
            cond: &Encoded,
            n_obs: usize,
            k: usize,
            cache: &mut PrefixCache,
        ) -> (Tensor, CacheStats) {
            self.pipe(true).run_many_cached(cond, &masks(n_obs), &mut SeededNoise::new(5), k, cache).unwrap()
        }
    }

    /// `run_many_cached` with seed 5, checked against both full paths.
    fn cached_equals_full(
        s: &Sampler<'_>,
        cond: &Encoded,
        n_obs: usize,
        k: usize,
        cache: &mut PrefixCache,
    ) -> CacheStats {
        let (got, stats) = s.cached(cond, n_obs, k, cache);
        assert_eq!(got.dims(), [k, 1, L, 2]);
        for reuse in [true, false] {
            let want = s.full(cond, n_obs, k, reuse);
            let err = max_abs_diff(&got, &want);
            assert!(err < 1e-5, "n_obs {n_obs}, k {k}, reuse {reuse}: max |Δ| {err}");
        }
        stats
    }

    fn stats(reused: usize, computed: usize) -> CacheStats {
        CacheStats { cached: true, reused, computed }
    }

    #[test]
    fn a_cached_forecast_equals_full_recomputation() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 1);
        let cond = clip(&cfg, 1);
        for cdc in [false, true] {
            let pipe = sampler(&m, 333, cdc);
            for k in [1, 4] {
                let mut cache = PrefixCache::new();
                assert_eq!(cached_equals_full(&pipe, &cond, 7, k, &mut cache), stats(0, 7));
                assert_eq!((cache.len(), cache.timesteps()), (7, &[999, 666, 333, 0][..]));
                // Per block and timestep: d_conv − 1 rows of xz and the N × D_inner scan state;
                // per timestep the outputs; the rows of f and m.
                let (di, t) = (cfg.d_inner(), 4);
                let per_block = t * ((cfg.d_conv - 1) * 2 * di + cfg.d_state * di);
                let want = cfg.n_layers * per_block + t * 7 * cfg.hidden + 2 * 7 * cfg.hidden;
                assert_eq!(cache.memory_bytes(), 4 * want);
                // The same past again: nothing to compute.
                assert_eq!(cached_equals_full(&pipe, &cond, 7, k, &mut cache), stats(7, 0));
            }
        }
    }

    #[test]
    fn a_growing_past_computes_only_its_new_tokens() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 2);
        let pipe = sampler(&m, 333, false);
        let cond = clip(&cfg, 2);
        let mut cache = PrefixCache::new();
        // From an empty past (every token in the future) one token at a time, then two.
        assert_eq!(cached_equals_full(&pipe, &cond, 0, 3, &mut cache), stats(0, 0));
        for p in 1..=5 {
            assert_eq!(cached_equals_full(&pipe, &cond, p, 3, &mut cache), stats(p - 1, 1), "p {p}");
        }
        // An eager sync, then a run that has nothing left to compute.
        let crate::Denoiser::Mamba(d) = &m.denoiser else { panic!("a Mamba denoiser") };
        assert_eq!(cache.sync(d, &cond, 6, &[999, 666, 333, 0]).unwrap(), stats(5, 1));
        assert_eq!(cached_equals_full(&pipe, &cond, 6, 3, &mut cache), stats(6, 0));
        // A run stopped after one of its timesteps adds nothing to the cache.
        let (run, _) = cache.start(d, &cond, 7, &[999, 666, 333, 0], false).unwrap();
        let x = Tensor::cat(&[&cond.latent; 3], 0).unwrap();
        run.forward(&x, 666).unwrap();
        run.forward(&x, 666).unwrap();
        drop(run);
        assert_eq!(cache.len(), 6);
        assert_eq!(cached_equals_full(&pipe, &cond, 6, 3, &mut cache), stats(6, 0));
        assert_eq!(cached_equals_full(&pipe, &cond, 8, 3, &mut cache), stats(6, 2));
        // Every slot in the past: nothing left to sample but the cache still serves.
        assert_eq!(cached_equals_full(&pipe, &cond, L, 2, &mut cache), stats(8, L - 8));
        assert_eq!(cached_equals_full(&pipe, &cond, L, 2, &mut cache), stats(L, 0));
    }

    #[test]
    fn changed_tokens_timesteps_or_models_recompute_the_past() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 3);
        let pipe = sampler(&m, 333, false);
        let cond = clip(&cfg, 3);
        let mut cache = PrefixCache::new();
        assert_eq!(cached_equals_full(&pipe, &cond, 6, 2, &mut cache), stats(0, 6));
        // An earlier row of f, then of m, changed.
        let bump = |t: &Tensor, row: usize| -> Tensor {
            let d = Tensor::zeros(t.dims(), DType::F32, &Device::Cpu).unwrap();
            let one = Tensor::ones((1, 1, t.dim(2).unwrap()), DType::F32, &Device::Cpu).unwrap();
            let d =
                d.slice_assign(&[0..1, row..row + 1, 0..t.dim(2).unwrap()], &(one * 0.5).unwrap()).unwrap();
            (t + d).unwrap()
        };
        let f_changed = Encoded { latent: bump(&cond.latent, 2), ..cond.clone() };
        assert_eq!(cached_equals_full(&pipe, &f_changed, 7, 2, &mut cache), stats(0, 7));
        let m_changed = Encoded { motion: bump(&f_changed.motion, 4), ..f_changed.clone() };
        assert_eq!(cached_equals_full(&pipe, &m_changed, 7, 2, &mut cache), stats(0, 7));
        // A change after the past leaves the cache valid.
        let future_changed = Encoded { motion: bump(&m_changed.motion, 9), ..m_changed.clone() };
        assert_eq!(cached_equals_full(&pipe, &future_changed, 7, 2, &mut cache), stats(7, 0));
        // A shorter past.
        assert_eq!(cached_equals_full(&pipe, &future_changed, 5, 2, &mut cache), stats(0, 5));
        // Other timesteps (gap 499: 999, 500, 1).
        let other = sampler(&m, 499, false);
        assert_eq!(cached_equals_full(&other, &future_changed, 5, 2, &mut cache), stats(0, 5));
        assert_eq!(cache.timesteps(), &[999, 500, 1]);
        // Another model of the same sizes.
        let m2 = model(&cfg, 4);
        let pipe2 = sampler(&m2, 499, false);
        assert_eq!(cached_equals_full(&pipe2, &future_changed, 5, 2, &mut cache), stats(0, 5));
        cache.clear();
        assert!(cache.is_empty() && cache.timesteps().is_empty());
    }

    #[test]
    fn padded_clips_match_the_full_path_in_every_slot() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 9);
        let s = sampler(&m, 333, false);
        let cond = clip(&cfg, 9);
        let padded = Masks::with_observed(&[L - 3], &[5], L, &Device::Cpu).unwrap();
        let mut cache = PrefixCache::new();
        for k in [1, 3] {
            let (got, _) = s
                .pipe(true)
                .run_many_cached(&cond, &padded, &mut SeededNoise::new(5), k, &mut cache)
                .unwrap();
            let want = s.pipe(false).run_many(&cond, &padded, &mut SeededNoise::new(5), k).unwrap();
            let err = max_abs_diff(&got, &want);
            assert!(err < 1e-5, "k {k}: max |Δ| {err}");
        }
        assert_eq!(cache.len(), 5);
    }

    #[test]
    fn trainable_parameters_are_never_reused() {
        let cfg = ModelConfig::small();
        let m = Madiff::new(&cfg, &ParamStore::new(&Device::Cpu, 5, true)).unwrap();
        let pipe = sampler(&m, 333, false);
        let cond = clip(&cfg, 5);
        let mut cache = PrefixCache::new();
        for _ in 0..2 {
            assert_eq!(cached_equals_full(&pipe, &cond, 6, 2, &mut cache), stats(0, 6));
        }
    }

    #[test]
    fn models_that_cannot_cache_take_the_ordinary_path() {
        let small = ModelConfig::small();
        let cond = clip(&small, 6);
        let reference =
            Madiff::new(&small, &ParamStore::new(&Device::Cpu, 6, false).with_kernels(Kernels::Reference))
                .unwrap();
        let others = [
            model(&ModelConfig { scan: ScanDirection::Bidirectional, ..small.clone() }, 6),
            model(&ModelConfig { motion_fusion: MotionFusion::Sum, ..small.clone() }, 6),
            model(&ModelConfig { denoiser: DenoiserKind::Mlp, ..small.clone() }, 6),
            model(&ModelConfig { denoiser: DenoiserKind::Transformer, ..small.clone() }, 6),
        ];
        for m in std::iter::once(&reference).chain(&others) {
            let pipe = sampler(m, 333, false);
            let mut cache = PrefixCache::new();
            assert_eq!(cached_equals_full(&pipe, &cond, 6, 2, &mut cache), CacheStats::default());
            assert!(cache.is_empty());
            if let crate::Denoiser::Mamba(d) = &m.denoiser {
                assert!(!PrefixCache::supports(d));
                let err = cache.sync(d, &cond, 6, &[999]).unwrap_err().to_string();
                assert!(err.contains("prefix cache"), "{err}");
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 7);
        let s = sampler(&m, 333, false);
        let pipe = s.pipe(true);
        let cond = clip(&cfg, 7);
        let crate::Denoiser::Mamba(d) = &m.denoiser else { panic!("a Mamba denoiser") };
        let mut cache = PrefixCache::new();
        let two = Encoded {
            motion: Tensor::cat(&[&cond.motion, &cond.motion], 0).unwrap(),
            visual: Tensor::cat(&[&cond.visual, &cond.visual], 0).unwrap(),
            loc: Tensor::cat(&[&cond.loc, &cond.loc], 0).unwrap(),
            latent: Tensor::cat(&[&cond.latent, &cond.latent], 0).unwrap(),
        };
        let masks2 = Masks::with_observed(&[L, L], &[6, 6], L, &Device::Cpu).unwrap();
        assert!(pipe.run_many_cached(&two, &masks2, &mut SeededNoise::new(1), 2, &mut cache).is_err());
        assert!(cache.sync(d, &two, 6, &[999]).is_err());
        assert!(cache.sync(d, &cond, L + 1, &[999]).is_err());
        assert!(cache.sync(d, &cond, 6, &[]).is_err());
        let narrow = Encoded { latent: cond.latent.narrow(2, 0, 8).unwrap(), ..cond.clone() };
        assert!(cache.sync(d, &narrow, 6, &[999]).is_err());
        assert!(cache.is_empty());
        // A run's timesteps again after its new tokens joined the cache give the same x̂0.
        cache.sync(d, &cond, 4, &[999, 0]).unwrap();
        let (run, s) = cache.start(d, &cond, 6, &[999, 0], false).unwrap();
        assert_eq!(s, stats(4, 2));
        let x = cond.latent.clone();
        let first: Vec<Tensor> = [999, 0, 999, 0].iter().map(|&t| run.forward(&x, t).unwrap()).collect();
        assert_eq!(max_abs_diff(&first[0], &first[2]), 0.0);
        assert_eq!(max_abs_diff(&first[1], &first[3]), 0.0);
        drop(run);
        assert_eq!(cache.len(), 6);
        // A bound cache refuses timesteps it does not hold and past slots it did not cache.
        let (run, _) = cache.start(d, &cond, 6, &[999, 0], false).unwrap();
        assert!(run.forward(&x, 999).is_ok());
        assert!(run.forward(&x, 500).is_err());
        assert!(run.forward(&(&x + 1.0).unwrap(), 999).is_err());
        assert!(run.forward(&x.narrow(1, 0, L - 1).unwrap(), 999).is_err());
    }

    /// Without AMX a bf16 run from the cache is an error that says what it needs (every CPU).
    #[test]
    fn bf16_from_the_cache_is_refused_without_amx() {
        let cfg = ModelConfig::small();
        let m = model(&cfg, 8);
        let half = Sampler { precision: crate::diffusion::Precision::Bf16, ..sampler(&m, 333, false) };
        let cond = clip(&cfg, 8);
        let got = half.pipe(true).run_many_cached(
            &cond,
            &masks(6),
            &mut SeededNoise::new(5),
            3,
            &mut PrefixCache::new(),
        );
        match ops::bf16_available() {
            true => assert!(got.is_ok()),
            false => assert!(got.unwrap_err().to_string().contains("AMX")),
        }
    }

    #[test]
    #[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
    fn bf16_future_tokens_stay_close_to_f32() {
        if !ops::bf16_available() {
            // Run with --ignored on a CPU without AMX.
            println!("skipped: no AMX bf16 on this CPU, the bf16 path did not run");
            return;
        }
        let cfg = ModelConfig::small();
        let m = model(&cfg, 8);
        let half = Sampler { precision: crate::diffusion::Precision::Bf16, ..sampler(&m, 333, false) };
        let cond = clip(&cfg, 8);
        let mut cache = PrefixCache::new();
        let (got, s) = half.cached(&cond, 6, 3, &mut cache);
        assert_eq!(s, stats(0, 6));
        let want = sampler(&m, 333, false).full(&cond, 6, 3, true);
        let err = max_abs_diff(&got, &want);
        assert!(err > 0.0 && err < 5e-2, "bf16 max |Δ| {err}");
    }
}
