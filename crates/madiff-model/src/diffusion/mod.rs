//! The latent diffusion around the denoiser, kept apart from the network as diffusers keeps
//! schedulers apart from models: the sqrt noise schedule, partial noising, the loss-aware
//! timestep sampler, and the sampling loops (official skipped-step DDPM, DDIM, CDC).

pub mod sampling;
pub mod schedule;
pub mod timestep_sampler;
pub mod training;

pub use sampling::{
    sample, sample_many, CdcGrid, GivenNoise, NoiseSource, SampleOptions, SamplerKind, SeededNoise,
    Trajectory,
};
pub use schedule::NoiseSchedule;
pub use timestep_sampler::{LossAwareSampler, TimestepDraw};
pub use training::{training_losses, TrainingLosses};
