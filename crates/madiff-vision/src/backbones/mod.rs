//! Pretrained image backbones: torchvision's ImageNet MobileNetV2 as a candle module on the
//! model's device, and the palm detector's hand-aware map (ONNX Runtime).

pub mod mobilenet_v2;
pub mod palm_map;

pub use mobilenet_v2::{imagenet_input, imagenet_normalise, MobileNetV2, Tap};
