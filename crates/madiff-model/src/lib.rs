//! # madiff-model
//!
//! The MADiff network (motion-aware Mamba diffusion for hand trajectory prediction), its latent
//! diffusion, losses and checkpoints, matching the official PyTorch modules
//! (IRMVLab/MADiff 94b6580) and their state-dict names.
//!
//! What it is for: building, loading, running and differentiating the model on CPU.
//! What it is not for: datasets, homographies or the training loop (see the other crates).
//!
//! Layout: [`config`] (sizes and presets) → [`ops`] (fused kernels with backward) →
//! [`linear`], [`encoders`], [`mamba`], [`denoiser`] (modules), [`denoisers`] (the ablation
//! denoisers MLP and Transformer behind one [`Denoiser`]) → [`madiff`] (the whole network);
//! [`seq2seq`] is the recurrent encoder-decoder baseline; [`diffusion`] (schedule, timestep sampler,
//! schedulers, sampling pipeline, training objective) and [`losses`] are separate from the network; [`checkpoint`] reads official `.pth.tar` files and
//! writes our safetensors; [`golden`] checks parity against reference tensors.

#![warn(missing_docs)]

pub mod autograd;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod denoiser;
pub mod denoisers;
pub mod device;
pub mod diffusion;
pub mod encoders;
pub mod error;
pub mod golden;
pub mod linear;
pub mod losses;
pub mod madiff;
pub mod mamba;
pub mod ops;
pub mod optim;
pub mod params;
pub mod presets;
pub mod seq2seq;
#[cfg(test)]
mod testing;

pub use config::{DenoiserKind, ModelConfig, MotionFusion, ScanDirection, VisualSlots};
pub use denoisers::Denoiser;
pub use device::parse_device;
pub use error::{Error, Result};
pub use madiff::{Batch, Encoded, Madiff, Masks};
pub use params::{Kernels, ParamStore};
pub use presets::{Preset, PresetName};
