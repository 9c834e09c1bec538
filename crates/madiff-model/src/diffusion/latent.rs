//! What the diffusion needs of a model, as traits: the sampling pipeline and the training
//! objective run any network that can denoise latents under an encoded conditioning and map
//! latents to waypoints and back, whatever its denoiser (HOIMamba, MLP or Transformer).

use crate::error::Result;
use crate::madiff::{Batch, Encoded, Masks};
use crate::mamba::{CacheStats, PrefixCache};
use candle_core::Tensor;

/// A denoiser of trajectory latents with the maps between latents and waypoints: all the
/// sampling pipeline uses.
pub trait LatentDenoiser {
    /// The clean-latent prediction x̂0 = f(x_t, t, c) from latents `x_t` (B, L, H) at timesteps
    /// `t` (one per batch item) under the encoded conditioning `cond` (its egomotion).
    fn denoise(&self, x_t: &Tensor, t: &[usize], cond: &Encoded) -> Result<Tensor>;

    /// Decodes latents (B, L, H) to centred waypoints (B, L, 2).
    fn decode(&self, x: &Tensor) -> Result<Tensor>;

    /// Encodes waypoints (B, L, 2) back to latents under `cond` (its visual features): the
    /// discrete → continuous half of the paper's CDC operation.
    fn reencode(&self, traj: &Tensor, cond: &Encoded) -> Result<Tensor>;

    /// The denoiser bound to one sampling run over the conditioning `cond` of B clips, batched
    /// as `tiling` says, computing once what depends only on the clips; `None` (the default)
    /// where the denoiser has no such path, and the pipeline then calls
    /// [`LatentDenoiser::denoise`] on the tiled conditioning.
    ///
    /// `precision` asks for the arithmetic of the large products; a denoiser without a
    /// [`Precision::Bf16`] path errors for it rather than computing in f32.
    fn prepare<'a>(&'a self, cond: &Encoded, tiling: Tiling, precision: Precision) -> Prepared<'a> {
        let _ = (cond, tiling);
        match precision {
            Precision::F32 => Ok(None),
            Precision::Bf16 => Err(crate::Error::input("precision", "this denoiser has no bf16 path")),
        }
    }

    /// The denoiser bound to a sampling run of one clip (`cond`, batch 1) that continues
    /// `cache`: the cache is first brought up to the clip's first `n_obs` tokens at the
    /// sampler's `timesteps` ([`PrefixCache::sync`]), and the bound denoiser computes only the
    /// other tokens of the run's copies, from the cached states, taking the past slots' x̂0 from
    /// the cache. Returns it with what the sync reused and computed, or `None` (the default)
    /// where the denoiser cannot continue a cache (the pipeline then takes its ordinary path).
    ///
    /// `precision` asks for the arithmetic of the future tokens' large products (the cached
    /// past is computed in f32).
    fn prepare_cached<'a>(
        &'a self,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
        precision: Precision,
        cache: &'a mut PrefixCache,
    ) -> PreparedCached<'a> {
        let _ = (cond, n_obs, timesteps, precision, cache);
        Ok(None)
    }
}

/// What [`LatentDenoiser::prepare_cached`] returns: the bound denoiser with the cache's
/// statistics for the run, or `None` for the ordinary path.
pub type PreparedCached<'a> = Result<Option<(Box<dyn PreparedDenoiser + 'a>, CacheStats)>>;

/// The arithmetic of a prepared denoiser.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Precision {
    /// f32 throughout (the default): equal to the plain path up to the order of sums.
    #[default]
    F32,
    /// Fast inference on a CPU with AMX: the inputs of every Mamba block's products (both
    /// halves of in_proj, x_proj, dt_proj, out_proj) rounded to bf16 with f32 sums on AMX
    /// tiles, and its scan in fused arithmetic with the gate applied as it writes
    /// ([`crate::ops::ScanArith::Fused`]). Relative errors of about 1e-3 in those products.
    Bf16,
}

/// How the batch of a sampling run repeats its B clips: `samples` copies, sample-major (item
/// k·B + b is copy k of clip b), with the same conditioning and the same timestep for every
/// item, and the first `shared_prefix` frames of every copy of a clip equal at every step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tiling {
    /// Copies of every clip (at least 1).
    pub samples: usize,
    /// Leading frames equal in every copy of a clip (fewer than the padded length).
    pub shared_prefix: usize,
}

/// What [`LatentDenoiser::prepare`] returns: the bound denoiser, or `None` for the plain path.
pub type Prepared<'a> = Result<Option<Box<dyn PreparedDenoiser + 'a>>>;

/// A denoiser bound to the conditioning of one sampling run ([`LatentDenoiser::prepare`]).
pub trait PreparedDenoiser {
    /// x̂0 for the run's batch x_t (samples·B, L, H) at timestep `t` (every item).
    fn denoise(&self, x_t: &Tensor, t: usize) -> Result<Tensor>;
}

/// A [`LatentDenoiser`] that also encodes a batch to its clean latent x0 and conditioning:
/// all the training objective uses.
pub trait LatentDiffusionModel: LatentDenoiser {
    /// Encodes a batch: the clean latent f = x0 and the conditioning of the denoiser.
    fn encode(&self, batch: &Batch, masks: &Masks) -> Result<Encoded>;
}
