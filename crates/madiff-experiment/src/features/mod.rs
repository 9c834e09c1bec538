//! Where the visual feature maps come from: a trait with six sources — a residual CNN
//! trained from scratch with the model ([`backbone`]), torchvision's ImageNet MobileNetV2 frozen
//! or with its last stages fine-tuned ([`pretrained`]), the palm detector's hand-aware map frozen ([`handfeat`]), a user's ONNX
//! model with an optional text prompt ([`onnx`]), precomputed `.npy` maps (official GLIP
//! layout), and none.

pub mod backbone;
pub mod handfeat;
pub mod onnx;
pub mod pretrained;

use crate::prepare::Prepared;
use candle_core::{Device, Tensor};

/// A source of `(B, L, C, 7, 12)` visual feature maps for a batch.
pub trait FeatureSource {
    /// A short name for logs and reports.
    fn name(&self) -> &'static str;
    /// The maps for `items`, padded length `len`: (B, len, C, 7, 12), or (B, 1, C, 7, 12) when
    /// one map serves every slot of a clip. Trainable sources keep the autograd graph.
    fn batch_features(&self, items: &[&Prepared], len: usize) -> candle_core::Result<Tensor>;
    /// Whether [`FeatureSource::precompute`] has work to do (the clips are then copied for it).
    fn precomputes(&self) -> bool {
        false
    }
    /// Work done once per clip before batching (a frozen network's map, kept in the clip); the
    /// default does nothing.
    fn precompute(&self, _items: &mut [Prepared]) -> candle_core::Result<()> {
        Ok(())
    }
}

/// The precomputed per-clip values of a source `name` (`per` each, `Prepared::visual`) of
/// `items`, stacked; a clip without them is an error naming it.
pub(crate) fn stacked(items: &[&Prepared], per: usize, name: &str) -> candle_core::Result<Vec<f32>> {
    let mut v = Vec::with_capacity(items.len() * per);
    for p in items {
        match &p.visual {
            Some(g) if g.len() == per => v.extend_from_slice(g),
            _ => candle_core::bail!("clip {} has no precomputed {name} map (precompute first)", p.index),
        }
    }
    Ok(v)
}

/// (B, C, 84) channel-major maps on the 7×12 grid as the (B, 1, C_out, 7, 12) batch, through
/// the 1×1 `project`ion where there is one (one map per clip, shared across slots).
pub(crate) fn project_cells(
    raw: &Tensor,
    project: Option<&madiff_model::linear::Linear>,
) -> candle_core::Result<Tensor> {
    let (b, c, _) = raw.dims3()?;
    match project {
        None => raw.reshape((b, 1, c, 7, 12)),
        Some(project) => {
            let y = project.forward(&raw.transpose(1, 2)?.contiguous()?)?; // (B, 84, C_out)
            let out = y.dim(2)?;
            y.transpose(1, 2)?.reshape((b, 1, out, 7, 12))?.contiguous()
        }
    }
}

/// The precomputed per-clip maps of a frozen source `name` (C × 84 values each, channel-major)
/// as the (B, 1, C_out, 7, 12) batch of `items`, through the 1×1 `project`ion where there is one
/// (one map per clip, shared across slots).
pub(crate) fn frozen_batch(
    items: &[&Prepared],
    c: usize,
    project: Option<&madiff_model::linear::Linear>,
    device: &Device,
    name: &str,
) -> candle_core::Result<Tensor> {
    let raw = Tensor::from_vec(stacked(items, c * 84, name)?, (items.len(), c, 84), device)?;
    project_cells(&raw, project)
}

/// Precomputed maps read at preparation time (`Prepared::visual`).
pub struct NpyFeatures {
    /// Channels C.
    pub channels: usize,
    /// Device of the batch.
    pub device: Device,
}

impl FeatureSource for NpyFeatures {
    fn name(&self) -> &'static str {
        "npy"
    }

    fn batch_features(&self, items: &[&Prepared], len: usize) -> candle_core::Result<Tensor> {
        let per = len * self.channels * 84;
        let mut v = Vec::with_capacity(items.len() * per);
        for p in items {
            match &p.visual {
                Some(g) if g.len() == per => v.extend_from_slice(g),
                _ => candle_core::bail!("clip {} has no ({len}, {}, 7, 12) features", p.index, self.channels),
            }
        }
        Tensor::from_vec(v, (items.len(), len, self.channels, 7, 12), &self.device)
    }
}

/// No visual input: zero maps (the trajectory-only ablation).
pub struct NoFeatures {
    /// Channels C.
    pub channels: usize,
    /// Device of the batch.
    pub device: Device,
}

impl FeatureSource for NoFeatures {
    fn name(&self) -> &'static str {
        "none"
    }

    fn batch_features(&self, items: &[&Prepared], len: usize) -> candle_core::Result<Tensor> {
        Tensor::zeros((items.len(), len, self.channels, 7, 12), candle_core::DType::F32, &self.device)
    }
}
