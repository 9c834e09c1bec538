//! Perception: ONNX Runtime loaded at run time ([`runtime`]), frame resampling into model inputs
//! ([`crop`]), MediaPipe's two-stage hand tracker ([`hands`]) and pretrained image backbones as
//! candle modules ([`backbones`]: torchvision's ImageNet MobileNetV2).
//!
//! What it is for: turning a user's frames into hand tracks (`madiff hands`, and the hand input of
//! video prediction). What it is not: no video decoding (`madiff-geometry` reads frames), no
//! training, no drawing (`madiff-viz`).

#![warn(missing_docs)]

pub mod backbones;
pub mod crop;
pub mod error;
pub mod graph_taps;
pub mod hands;
pub mod runtime;

pub use error::{Result, VisionError};
pub use runtime::{OnnxModel, Provider};
