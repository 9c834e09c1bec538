//! Pretrained image backbones: torchvision's ImageNet MobileNetV2 as a candle module on the
//! model's device, the palm detector's hand-aware map, and any ONNX model with an image input
//! (and optionally a text prompt) read at a tap (ONNX Runtime).

pub mod depthwise;
pub mod mobilenet_v2;
pub mod onnx_map;
pub mod palm_map;

pub use mobilenet_v2::{imagenet_input, imagenet_normalise, MobileNetV2, Suffix, Tap};
