//! A frozen pretrained backbone as the feature source: torchvision's ImageNet MobileNetV2
//! (`madiff_vision::backbones`) on the last observed frame, its map computed once per clip
//! ([`FeatureSource::precompute`], kept in `Prepared::glip`), and a trained 1×1 projection to
//! the model's `glip_channels`.

use super::FeatureSource;
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::Scope;
use madiff_vision::backbones::{imagenet_normalise, MobileNetV2, Tap};
use std::path::{Path, PathBuf};

/// Frames per MobileNetV2 batch while precomputing.
const CHUNK: usize = 16;

/// MobileNetV2's map, projected.
pub struct PretrainedMobileNet {
    net: MobileNetV2,
    tap: Tap,
    project: Linear,
    device: Device,
}

/// The weight file: `weights` when given, else the installed asset.
pub fn weight_path(weights: Option<&str>) -> PathBuf {
    match weights {
        Some(w) => PathBuf::from(w),
        None => madiff_data::assets::find_installed("mobilenet/mobilenet_v2-b0353104.pth")
            .unwrap_or_else(|| Path::new(".assets/mobilenet/mobilenet_v2-b0353104.pth").to_path_buf()),
    }
}

impl PretrainedMobileNet {
    /// Loads the network from `weights` and builds the projection under `scope`
    /// (`pretrained.project`) to `channels`.
    pub fn new(scope: &Scope, weights: &Path, tap: Tap, channels: usize) -> crate::Result<Self> {
        let device = scope.store().device().clone();
        let net = MobileNetV2::load(weights, &device)?;
        let project = Linear::new(&scope.pp("project"), MobileNetV2::channels(tap), channels, true)?;
        Ok(Self { net, tap, project, device })
    }

    /// Channels of the frozen map.
    fn raw_channels(&self) -> usize {
        MobileNetV2::channels(self.tap)
    }

    /// (B, C_raw, 7, 12) maps of prepared (3, 224, 384) frames in `[−0.5, 0.5]`.
    fn maps(&self, frames: &[&[f32]]) -> candle_core::Result<Vec<f32>> {
        let mut v = Vec::with_capacity(frames.len() * 3 * 224 * 384);
        for f in frames {
            let start = v.len();
            v.extend(f.iter().map(|x| x + 0.5));
            imagenet_normalise(&mut v[start..]);
        }
        let x = Tensor::from_vec(v, (frames.len(), 3, 224, 384), &self.device)?;
        let map = self.net.grid_features(&x, self.tap).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        map.flatten_all()?.to_vec1::<f32>()
    }
}

impl FeatureSource for PretrainedMobileNet {
    fn name(&self) -> &'static str {
        "mobilenet_v2"
    }

    fn precomputes(&self) -> bool {
        true
    }

    fn precompute(&self, items: &mut [Prepared]) -> candle_core::Result<()> {
        let per = self.raw_channels() * 84;
        let todo: Vec<usize> =
            (0..items.len()).filter(|&i| items[i].glip.as_ref().is_none_or(|g| g.len() != per)).collect();
        for chunk in todo.chunks(CHUNK) {
            let frames: Vec<&[f32]> = chunk
                .iter()
                .map(|&i| match &items[i].image {
                    Some(img) if img.len() == 3 * 224 * 384 => Ok(img.as_slice()),
                    _ => Err(candle_core::Error::Msg(format!(
                        "clip {} has no 384×224 frame for mobilenet_v2",
                        items[i].index
                    ))),
                })
                .collect::<candle_core::Result<_>>()?;
            let maps = self.maps(&frames)?;
            for (k, &i) in chunk.iter().enumerate() {
                items[i].glip = Some(maps[k * per..(k + 1) * per].to_vec());
                // The frame has done its work: keep only the map.
                items[i].image = None;
            }
        }
        Ok(())
    }

    fn batch_features(&self, items: &[&Prepared], _len: usize) -> candle_core::Result<Tensor> {
        super::frozen_batch(items, self.raw_channels(), Some(&self.project), &self.device, "mobilenet_v2")
    }
}
