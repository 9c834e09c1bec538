//! Any ONNX model with an image input as the feature source (`onnx`): a user's own export
//! (with a text prompt where the model takes one, e.g. a GLIP or GroundingDINO export) on the last
//! observed frame at `input_size`, read at the tap `[features.onnx]` names and average-pooled to
//! C×7×12 (`madiff_vision::backbones::onnx_map`), computed once per clip and brought to
//! `visual_channels` by a trained 1×1 projection.

use super::FeatureSource;
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::Scope;
use madiff_vision::backbones::onnx_map::{OnnxMap, OnnxMapSpec};
use std::path::Path;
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
        let device = scope.store().device().clone();
        let net = load(spec)?;
        let project = Linear::new(&scope.pp("project"), net.channels(), channels, true)?;
        Ok(Self { net: Mutex::new(net), project, size, device })
    }

    fn raw_channels(&self) -> usize {
        self.net.lock().map(|n| n.channels()).unwrap_or(0)
    }
}

/// Checks that the files `spec` names exist (the model, and the tokenizer of a text prompt),
/// relative paths taken from the current folder; the error names the file and its
/// `features.onnx` key.
pub fn check_files(spec: &OnnxMapSpec) -> crate::Result<()> {
    let model = Path::new(&spec.model);
    if !model.is_file() {
        return Err(crate::TrainError::input(model, "features.onnx.model", "no such model file"));
    }
    if let Some(text) = &spec.text {
        let tokenizer = Path::new(&text.tokenizer);
        if !tokenizer.is_file() {
            return Err(crate::TrainError::input(
                tokenizer,
                "features.onnx.text.tokenizer",
                "no such tokenizer file",
            ));
        }
    }
    Ok(())
}

/// Loads the model `spec` names as the training source runs it (files checked by
/// [`check_files`]; ONNX Runtime's CPU provider, one thread).
pub fn load(spec: &OnnxMapSpec) -> crate::Result<OnnxMap> {
    check_files(spec)?;
    Ok(OnnxMap::load(spec, madiff_vision::Provider::Cpu, 1)?)
}

/// The (C, 7, 12) map of one frame given as the prepared clips hold it
/// ([`crate::prepare::frame_values`]: (3, h, w) in [−0.5, 0.5] at `size` = `[w, h]`), as the
/// training source computes it; a non-finite value is an error.
pub fn frame_map(net: &mut OnnxMap, frame: &[f32], [w, h]: [usize; 2]) -> crate::Result<Vec<f32>> {
    let shifted: Vec<f32> = frame.iter().map(|v| v + 0.5).collect();
    let map = net.map(&shifted, w, h)?;
    if let Some(i) = map.iter().position(|v| !v.is_finite()) {
        return Err(crate::TrainError::input(net.path(), format!("[{i}]"), "non-finite value in the map"));
    }
    Ok(map)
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
        for p in items.iter_mut().filter(|p| p.visual.as_ref().is_none_or(|g| g.len() != per)) {
            let map = match &p.image {
                Some(img) if img.len() == 3 * w * h => frame_map(&mut net, img, self.size)
                    .map_err(|e| candle_core::Error::Msg(format!("clip {}: {e}", p.index)))?,
                _ => candle_core::bail!("clip {} has no {w}×{h} frame for the onnx source", p.index),
            };
            p.visual = Some(map);
            p.image = None;
        }
        Ok(())
    }

    fn batch_features(&self, items: &[&Prepared], _len: usize) -> candle_core::Result<Tensor> {
        super::frozen_batch(items, self.raw_channels(), Some(&self.project), &self.device, "onnx")
    }
}
