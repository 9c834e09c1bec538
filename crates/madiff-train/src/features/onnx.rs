//! Any ONNX model with an image input as the feature source (`onnx`): a user's own export
//! (with a text prompt where the model takes one, e.g. a GLIP or GroundingDINO export) on the last
//! observed frame at `input_size`, read at the tap `[features.onnx]` names and average-pooled to
//! C×7×12 (`madiff_vision::backbones::onnx_map`), computed once per clip and brought to
//! `glip_channels` by a trained 1×1 projection.

use super::FeatureSource;
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::Scope;
use madiff_vision::backbones::onnx_map::{OnnxMap, OnnxMapSpec};
use std::sync::Mutex;

/// A user's ONNX model's map, projected.
pub struct OnnxFeatures {
    net: Mutex<OnnxMap>,
    project: Linear,
    size: [usize; 2],
    device: Device,
}

impl OnnxFeatures {
    /// Loads the model `spec` names (ONNX Runtime's CPU provider, one thread) for frames of
    /// `size` `[w, h]`, and the projection under `scope` (`onnx.project`) to `channels`.
    pub fn new(scope: &Scope, spec: &OnnxMapSpec, size: [usize; 2], channels: usize) -> crate::Result<Self> {
        let model = std::path::Path::new(&spec.model);
        if !model.is_file() {
            return Err(crate::TrainError::input(model, "features.onnx.model", "no such model file"));
        }
        let device = scope.store().device().clone();
        let net = OnnxMap::load(spec, madiff_vision::Provider::Cpu, 1)?;
        let project = Linear::new(&scope.pp("project"), net.channels(), channels, true)?;
        Ok(Self { net: Mutex::new(net), project, size, device })
    }

    fn raw_channels(&self) -> usize {
        self.net.lock().map(|n| n.channels()).unwrap_or(0)
    }
}

impl FeatureSource for OnnxFeatures {
    fn name(&self) -> &'static str {
        "onnx"
    }

    fn precomputes(&self) -> bool {
        true
    }

    fn precompute(&self, items: &mut [Prepared]) -> candle_core::Result<()> {
        let [w, h] = self.size;
        let mut net = self.net.lock().map_err(|_| candle_core::Error::Msg("the ONNX model's lock".into()))?;
        let per = net.channels() * 84;
        for p in items.iter_mut().filter(|p| p.glip.as_ref().is_none_or(|g| g.len() != per)) {
            let frame: Vec<f32> = match &p.image {
                Some(img) if img.len() == 3 * w * h => img.iter().map(|v| v + 0.5).collect(),
                _ => candle_core::bail!("clip {} has no {w}×{h} frame for the onnx source", p.index),
            };
            let map = net.map(&frame, w, h).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            if let Some(i) = map.iter().position(|v| !v.is_finite()) {
                candle_core::bail!("clip {}: the onnx source's map has a non-finite value at {i}", p.index);
            }
            p.glip = Some(map);
            p.image = None;
        }
        Ok(())
    }

    fn batch_features(&self, items: &[&Prepared], _len: usize) -> candle_core::Result<Tensor> {
        super::frozen_batch(items, self.raw_channels(), Some(&self.project), &self.device, "onnx")
    }
}
