//! What the diffusion needs of a model, as traits: the sampling pipeline and the training
//! objective run any network that can denoise latents under an encoded conditioning and map
//! latents to waypoints and back, whatever its denoiser (HOIMamba, MLP or Transformer).

use crate::error::Result;
use crate::madiff::{Batch, Encoded, Masks};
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
}

/// A [`LatentDenoiser`] that also encodes a batch to its clean latent x0 and conditioning:
/// all the training objective uses.
pub trait LatentDiffusionModel: LatentDenoiser {
    /// Encodes a batch: the clean latent f = x0 and the conditioning of the denoiser.
    fn encode(&self, batch: &Batch, masks: &Masks) -> Result<Encoded>;
}
