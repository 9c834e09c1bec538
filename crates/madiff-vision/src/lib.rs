//! Perception: ONNX Runtime loaded at run time ([`runtime`]) with intermediate tensors exposed
//! as outputs ([`graph_taps`]), frames resized into network inputs ([`input`]), rotated hand
//! crops ([`crop`]), MediaPipe's
//! two-stage hand tracker ([`hands`]), pretrained image backbones ([`backbones`]: torchvision's
//! ImageNet MobileNetV2 as a candle module, the palm detector's map, any ONNX model's map) and
//! text prompts for models that take them ([`prompt`]).
//!
//! What it is for: turning a user's frames into hand tracks (`madiff hands`, and the hand input of
//! video prediction) and into frozen visual features. What it is not: no video decoding (`madiff-geometry` reads frames), no
//! training, no drawing (`madiff-viz`).

#![warn(missing_docs)]

pub mod backbones;
pub mod crop;
pub mod error;
pub mod graph_taps;
pub mod hands;
pub mod input;
pub mod prompt;
pub mod runtime;

pub use error::{Result, VisionError};
pub use runtime::{OnnxModel, Provider};
