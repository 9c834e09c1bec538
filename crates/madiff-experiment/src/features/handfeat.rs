//! The palm detector's hand-aware map as the feature source (`handfeat`): MediaPipe's palm
//! detection network, frozen, on the last observed frame at 384×224 letterboxed to 192², read at
//! its 256×12×12 PReLU map and resampled over the frame's rows to 256×7×12
//! (`madiff_vision::backbones::palm_map`), computed once per clip. With `visual_channels = 256`
//! the map goes to GLIPEncoder as it is (the official 256-channel input); otherwise a trained
//! 1×1 projection brings it to `visual_channels`. A hand detector's features, not
//! language-fused ones.

use super::FeatureSource;
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::Scope;
use madiff_vision::backbones::palm_map::{PalmMap, CHANNELS};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The palm detector's map, projected where the model's channels differ.
pub struct HandFeatures {
    net: Mutex<PalmMap>,
    project: Option<Linear>,
    device: Device,
}

/// The palm model: `weights` when given, else the installed hand model.
pub fn model_path(weights: Option<&str>) -> PathBuf {
    match weights {
        Some(w) => PathBuf::from(w),
        None => madiff_vision::hands::model_path(None, madiff_vision::hands::PALM_MODEL)
            .unwrap_or_else(|_| madiff_vision::hands::PALM_MODEL.default_path()),
    }
}

impl HandFeatures {
    /// Loads the palm model at `path` (on ONNX Runtime's CPU provider, one thread) and, unless
    /// `channels` is 256, a projection under `scope` (`handfeat.project`).
    pub fn new(scope: &Scope, path: &Path, channels: usize) -> crate::Result<Self> {
        let device = scope.store().device().clone();
        let net = PalmMap::load(path, madiff_vision::Provider::Cpu, 1)?;
        let project = (channels != CHANNELS)
            .then(|| Linear::new(&scope.pp("project"), CHANNELS, channels, true))
            .transpose()?;
        Ok(Self { net: Mutex::new(net), project, device })
    }
}

impl FeatureSource for HandFeatures {
    fn name(&self) -> &'static str {
        "handfeat"
    }

    fn precomputes(&self) -> bool {
        true
    }

    fn precompute(&self, items: &mut [Prepared]) -> candle_core::Result<()> {
        let per = CHANNELS * 84;
        let mut net = self.net.lock().map_err(|_| candle_core::Error::Msg("the palm model's lock".into()))?;
        for p in items.iter_mut().filter(|p| p.visual.as_ref().is_none_or(|g| g.len() != per)) {
            let frame: Vec<f32> = match &p.image {
                Some(img) if img.len() == 3 * 224 * 384 => img.iter().map(|v| v + 0.5).collect(),
                _ => candle_core::bail!("clip {} has no 384×224 frame for handfeat", p.index),
            };
            let map = net.map(&frame, 384, 224).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            p.visual = Some(map);
            // The frame has done its work: keep only the map.
            p.image = None;
        }
        Ok(())
    }

    fn batch_features(&self, items: &[&Prepared], _len: usize) -> candle_core::Result<Tensor> {
        super::frozen_batch(items, CHANNELS, self.project.as_ref(), &self.device, "handfeat")
    }
}
