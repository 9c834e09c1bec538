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

use super::{BlockBf16, MambaBlock, ScanBranch};
use crate::denoiser::{HoiMamba, SharedHoiMamba};
use crate::diffusion::PreparedDenoiser;
use crate::error::{Error, Result};
use crate::linear::Linear;
use crate::madiff::Encoded;
use crate::ops::{self, FixedHalf};
use candle_core::{DType, Tensor, TensorId};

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
    /// `[A_log | D | dt_bias]` (D_inner, N + 2), the scan kernels' parameter layout.
    fn scan_params(&self) -> candle_core::Result<Tensor> {
        Tensor::cat(&[&self.a_log, &self.d.unsqueeze(1)?, &self.dt_b.unsqueeze(1)?], 1)
    }

    /// y (items, len, D_inner) of a causal branch for the in_proj output xz (items, len,
    /// 2·D_inner) of tokens that follow `state` (item b continues state item b mod its count),
    /// and with `keep` the state after them (then xz and the state have the same item count).
    fn continue_from(
        &self,
        xz: &Tensor,
        state: &BranchState,
        keep: bool,
    ) -> candle_core::Result<(Tensor, Option<BranchState>)> {
        if self.reverse {
            candle_core::bail!("a prefix cache needs causal scans");
        }
        let xc = match &state.hist {
            Some(h) => ops::causal_conv1d_silu_after(xz, h, &self.conv_w, &self.conv_b)?,
            None => ops::causal_conv1d_silu(xz, &self.conv_w, &self.conv_b, false)?,
        };
        let xdbl = self.x_proj.forward(&xc)?;
        let dt = Linear::from_parts(self.dt_w.clone(), None)
            .forward(&xdbl.narrow(2, 0, self.dt_rank)?.contiguous()?)?;
        let dtbc = Tensor::cat(&[&dt, &xdbl.narrow(2, self.dt_rank, 2 * self.d_state)?], 2)?;
        let (y, fin) = ops::selective_scan_carry(&xc, &dtbc, &self.scan_params()?, state.scan.as_ref())?;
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
        v.extend([&self.dt_w, &self.dt_b, &self.a_log, &self.d]);
        v
    }
}

impl MambaBlock {
    /// h + Mixer(RMSNorm([h, μ]))[..H] for latent tokens h (items, len, H) that follow
    /// `states` (one per branch), where token j of every item has μ's share `fixed` row j
    /// ([`MambaBlock::fixed_half`] of those len tokens); with `keep` also the states after
    /// them; with `bf16` the two large products in bf16.
    fn continue_from(
        &self,
        h: &Tensor,
        fixed: &FixedHalf,
        states: &[BranchState],
        keep: bool,
        bf16: Option<&BlockBf16>,
    ) -> candle_core::Result<(Tensor, Vec<BranchState>)> {
        let (items, len, hd) = h.dims3()?;
        if states.len() != self.mixer.branches.len() {
            candle_core::bail!(
                "prefix cache: {} states for {} scan branches",
                states.len(),
                self.mixer.branches.len()
            );
        }
        let src: Vec<usize> = (0..items).flat_map(|_| 0..len).collect();
        let xz = ops::norm_proj_with_fixed(
            &h.reshape((items * len, hd))?,
            fixed,
            &src,
            &self.norm,
            self.mixer.in_proj.weight(),
            self.eps,
            bf16.map(|w| &w.in_latent),
        )?;
        let xz = xz.reshape((items, len, xz.dim(1)?))?;
        let mut y: Option<Tensor> = None;
        let mut next = Vec::with_capacity(states.len());
        for (b, s) in self.mixer.branches.iter().zip(states) {
            let (yb, st) = b.continue_from(&xz, s, keep)?;
            y = Some(match y {
                Some(y) => (y + yb)?,
                None => yb,
            });
            next.extend(st);
        }
        let Some(y) = y else { candle_core::bail!("prefix cache: a mixer without scan branches") };
        let gated = ops::silu_gate(&y, &xz)?;
        let out = match bf16 {
            Some(w) => ops::linear_bf16(&gated.reshape((items * len, gated.dim(2)?))?, &w.out_head, None)?
                .reshape((items, len, hd))?,
            None => {
                Linear::from_parts(self.mixer.out_proj.weight().narrow(0, 0, hd)?, None).forward(&gated)?
            }
        };
        Ok(((h + out)?, next))
    }

    /// The block's parameter tensors.
    fn tensors(&self) -> Vec<&Tensor> {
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
        let mut sample = Vec::with_capacity(tensors.len() * KEY_SAMPLES);
        for t in &tensors {
            ops::with_data(t, "prefix cache key", |v| {
                let step = v.len().div_ceil(KEY_SAMPLES).max(1);
                sample.extend(v.iter().step_by(step).map(|x| x.to_bits()));
                sample.extend(v.last().map(|x| x.to_bits()));
                Ok(())
            })?;
        }
        Ok(Some(Self {
            ids: tensors.iter().map(|t| t.id()).collect(),
            dims: tensors.iter().map(|t| t.dims().to_vec()).collect(),
            sample,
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
/// [`crate::diffusion::SamplingPipeline::run_many_cached`] samples from it.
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
    pub fn sync(
        &mut self,
        model: &HoiMamba,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
    ) -> Result<CacheStats> {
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
        let f_rows = f.narrow(1, 0, n_obs)?.flatten_all()?.to_vec1::<f32>()?;
        let m_rows = m.narrow(1, 0, n_obs)?.flatten_all()?.to_vec1::<f32>()?;
        let p = self.len;
        let continues = key.is_some()
            && self.key == key
            && self.hidden == hidden
            && self.timesteps == timesteps
            && p <= n_obs
            && same_bits(&self.f, &f_rows[..p * h])
            && same_bits(&self.m, &m_rows[..p * h]);
        if !continues {
            self.clear();
            self.key = key;
            self.hidden = hidden;
            self.timesteps = timesteps.to_vec();
            self.states =
                model.blocks().iter().map(|b| vec![BranchState::EMPTY; b.mixer.branches.len()]).collect();
        }
        let reused = self.len;
        if n_obs > reused {
            let rows = |t: &Tensor| t.narrow(1, reused, n_obs - reused);
            if let Err(e) = self.advance(model, &rows(f)?, &rows(m)?) {
                self.clear();
                return Err(e);
            }
        }
        self.f = f_rows;
        self.m = m_rows;
        self.len = n_obs;
        Ok(CacheStats { cached: true, reused, computed: n_obs - reused })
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
            let (next, st) = blk.continue_from(&h, &blk.fixed_half(&mu)?, states, true, None)?;
            h = next;
            *states = st;
        }
        let out = emb.output(&h)?;
        self.out = Some(match self.out.take() {
            Some(prev) => Tensor::cat(&[&prev, &out], 1)?,
            None => out,
        });
        Ok(())
    }

    /// The cache bound to a sampling run of the clip it was last synced to (`cond`, batch 1):
    /// the future tokens' egomotion share is computed here, once per run; with `bf16` the two
    /// large products of every block run in bf16 on AMX tiles for the future tokens (the
    /// cached past stays f32).
    pub(crate) fn bind<'a>(
        &'a self,
        model: &'a HoiMamba,
        cond: &Encoded,
        bf16: bool,
    ) -> Result<CachedRun<'a>> {
        let (_, l, h) = cond.motion.dims3()?;
        if self.timesteps.is_empty() || self.hidden != h || self.len > l {
            return Err(Error::input("cond", "a prefix cache bound to a clip it was not synced to"));
        }
        let future = l - self.len;
        let fixed = match future {
            0 => Vec::new(),
            n => {
                let mu = model.embedding().motion_at(&cond.motion.narrow(1, self.len, n)?, self.len)?;
                model.blocks().iter().map(|b| b.fixed_half(&mu)).collect::<candle_core::Result<_>>()?
            }
        };
        if bf16 && !ops::bf16_available() {
            return Err(Error::input("precision", "bf16 needs a CPU with AMX (amx-bf16, amx-tile)"));
        }
        let bf16 = match bf16 && future > 0 {
            true => model.blocks().iter().map(|b| b.bf16_weights(h)).collect::<candle_core::Result<_>>()?,
            false => Vec::new(),
        };
        Ok(CachedRun { model, cache: self, fixed, bf16, len: l })
    }
}

/// A [`PrefixCache`] bound to one sampling run of its clip ([`PrefixCache::bind`]): x̂0 of the
/// past slots from the cache, of the future slots from the cached states.
pub(crate) struct CachedRun<'a> {
    model: &'a HoiMamba,
    cache: &'a PrefixCache,
    /// The future tokens' share of every block's RMSNorm → in_proj.
    fixed: Vec<FixedHalf>,
    /// Packed weights per block where the future tokens' products run in bf16; empty for f32.
    bf16: Vec<BlockBf16>,
    /// Slots of the clip.
    len: usize,
}

impl CachedRun<'_> {
    /// x̂0 (K, L, H) for K copies x_t (K, L, H) of the clip at timestep `t`, whose past slots
    /// must hold the cached f rows.
    fn forward(&self, x_t: &Tensor, t: usize) -> Result<Tensor> {
        let c = self.cache;
        let (k, l, h) = x_t.dims3()?;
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
        let p = c.len;
        let mut parts = Vec::with_capacity(2);
        if p > 0 {
            let past = x_t.narrow(1, 0, p)?.flatten_all()?.to_vec1::<f32>()?;
            if !past.chunks(p * h).all(|r| same_bits(r, &c.f)) {
                return Err(Error::input("x_t", "past slots that differ from the cached past"));
            }
            let out = c.out.as_ref().ok_or_else(|| Error::input("x_t", "a prefix cache without outputs"))?;
            parts.push(Tensor::cat(&vec![&out.narrow(0, i, 1)?; k], 0)?);
        }
        if l > p {
            let emb = self.model.embedding();
            let mut z = emb.latents_at(&x_t.narrow(1, p, l - p)?, &vec![t as f32; k], p)?;
            for (j, (blk, states)) in self.model.blocks().iter().zip(&c.states).enumerate() {
                let st = states.iter().map(|s| s.item(i)).collect::<candle_core::Result<Vec<_>>>()?;
                z = blk.continue_from(&z, &self.fixed[j], &st, false, self.bf16.get(j))?.0;
            }
            parts.push(emb.output(&z)?);
        }
        Ok(Tensor::cat(&parts, 1)?)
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
        Encoded { motion: r(1), glip: r(2), loc: r(3), latent: r(4) }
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
        assert_eq!(cached_equals_full(&pipe, &cond, 7, 3, &mut cache), stats(5, 2));
        // Every slot in the past: nothing left to sample but the cache still serves.
        assert_eq!(cached_equals_full(&pipe, &cond, L, 2, &mut cache), stats(7, L - 7));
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
            glip: Tensor::cat(&[&cond.glip, &cond.glip], 0).unwrap(),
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
        // A bound cache refuses timesteps it does not hold and past slots it did not cache.
        cache.sync(d, &cond, 6, &[999, 0]).unwrap();
        let run = cache.bind(d, &cond, false).unwrap();
        let x = cond.latent.clone();
        assert!(run.forward(&x, 999).is_ok());
        assert!(run.forward(&x, 500).is_err());
        assert!(run.forward(&(&x + 1.0).unwrap(), 999).is_err());
        assert!(run.forward(&x.narrow(1, 0, L - 1).unwrap(), 999).is_err());
    }

    #[test]
    fn bf16_future_tokens_stay_close_to_f32() {
        if !ops::bf16_available() {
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
