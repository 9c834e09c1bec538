//! Pretrained image backbones as candle modules, on the model's device.

pub mod mobilenet_v2;

pub use mobilenet_v2::{imagenet_input, imagenet_normalise, MobileNetV2, Tap};
