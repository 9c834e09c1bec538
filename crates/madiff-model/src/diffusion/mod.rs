//! The latent diffusion around the denoiser, kept apart from the network as diffusers keeps
//! schedulers apart from models: the sqrt noise schedule, partial noising, the loss-aware
//! timestep sampler, the schedulers (official skipped-step DDPM, DDIM), the sampling pipeline
//! (anchoring, CDC, temperature) and the training objective, both over the [`LatentDenoiser`]
//! traits rather than one network.

pub mod latent;
pub mod pipeline;
pub mod sampling;
pub mod schedule;
pub mod scheduler;
pub mod timestep_sampler;
pub mod training;

pub use crate::mamba::{CacheStats, PrefixCache};
pub use latent::{
    LatentDenoiser, LatentDiffusionModel, Precision, Prepared, PreparedCached, PreparedDenoiser, Tiling,
};
pub use pipeline::{sample, sample_many, SamplingPipeline};
pub use sampling::{CdcGrid, GivenNoise, NoiseSource, SampleOptions, SamplerKind, SeededNoise, Trajectory};
pub use schedule::NoiseSchedule;
pub use scheduler::{Ddim, Scheduler, SkippedDdpm};
pub use timestep_sampler::{LossAwareSampler, TimestepDraw};
pub use training::{training_losses, TrainingLosses};
