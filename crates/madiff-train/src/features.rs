//! Where the visual feature maps come from: a trait with three sources — a residual CNN
//! trained from scratch with the model, precomputed `.npy` maps (official GLIP layout), and none.

use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::Scope;

/// A source of `(B, L, C, 7, 12)` visual feature maps for a batch.
pub trait FeatureSource {
    /// A short name for logs and reports.
    fn name(&self) -> &'static str;
    /// The maps for `items`, padded length `len`: (B, len, C, 7, 12), or (B, 1, C, 7, 12) when
    /// one map serves every slot of a clip. Trainable sources keep the autograd graph.
    fn batch_features(&self, items: &[&Prepared], len: usize) -> candle_core::Result<Tensor>;
}

/// Precomputed maps read at preparation time (`Prepared::glip`).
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
            match &p.glip {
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

/// A compact residual CNN on the downscaled last observed frame, trained with the model (the
/// paper's ResNet-18 ablation, scaled to a 2-core budget):
///
/// stem: a stride-p patch convolution (one p_h×p_w patch per cell of the 7×12 grid, as an
/// exact im2col + linear) with two coordinate channels appended (CoordConv, so that pooled
/// features can say *where* an object is) → `blocks` × [3×3 convolution (im2col + linear) →
/// ReLU → 3×3 convolution, plus the input] → (C − 8)×7×12, plus 8 channels holding the
/// soft-argmax (x, y) of 4 learned attention maps over the cells (spatial soft-argmax, so the
/// target's position survives GLIPEncoder's pooling) → C×7×12.
///
/// The map is computed once per clip and held for every slot (only observed frames are seen,
/// so no future image leaks into the prediction).
pub struct Backbone {
    stem: Linear,
    blocks: Vec<(Linear, Linear)>,
    attention: Linear,
    input: [usize; 2],
    device: Device,
}

/// Spatial soft-argmax heads of the backbone: each contributes the expected (x, y) of its
/// attention over the 84 cells as two channels.
pub const WHERE_HEADS: usize = 4;

impl Backbone {
    /// Builds the parameters under `scope` (`backbone.*`); frames are `input` = `[w, h]`.
    pub fn new(
        scope: &Scope,
        input: [usize; 2],
        channels: usize,
        blocks: usize,
    ) -> madiff_model::Result<Self> {
        if channels <= 2 * WHERE_HEADS {
            return Err(madiff_model::Error::Config(format!(
                "the backbone needs more than {} channels ({} hold its soft-argmax coordinates), got {channels}",
                2 * WHERE_HEADS,
                2 * WHERE_HEADS
            )));
        }
        let (pw, ph) = (input[0] / 12, input[1] / 7);
        let channels = channels - 2 * WHERE_HEADS;
        let stem = Linear::new(&scope.pp("stem"), 3 * pw * ph + 2, channels, true)?;
        let blocks = (0..blocks)
            .map(|i| {
                let s = scope.pp(format!("blocks.{i}"));
                Ok((
                    Linear::new(&s.pp("conv1"), 9 * channels, channels, true)?,
                    Linear::new(&s.pp("conv2"), 9 * channels, channels, true)?,
                ))
            })
            .collect::<madiff_model::Result<Vec<_>>>()?;
        let attention = Linear::new(&scope.pp("attention"), channels, WHERE_HEADS, true)?;
        Ok(Self { stem, blocks, attention, input, device: scope.store().device().clone() })
    }

    /// (B, 7, 12, 3·p_h·p_w) patches (see [`patchify`]) → (B, 7, 12, C) maps (channels last).
    pub fn forward(&self, patches: &Tensor) -> candle_core::Result<Tensor> {
        let b = patches.dim(0)?;
        let coords = coord_channels(b, &self.device)?;
        let mut x = self.stem.forward(&Tensor::cat(&[patches, &coords], 3)?)?.relu()?;
        for (c1, c2) in &self.blocks {
            let y = c1.forward(&im2col3(&x)?)?.relu()?;
            x = (c2.forward(&im2col3(&y)?)? + x)?.relu()?;
        }
        // Where: spatial soft-argmax of WHERE_HEADS attention maps, broadcast to every cell,
        // so that GLIPEncoder's pooling over cells can carry an object's position.
        let logits = self.attention.forward(&x)?.reshape((b, 84, WHERE_HEADS))?;
        let att = candle_nn::ops::softmax(&logits, 1)?; // (B, 84, k)
        let grid = coord_channels(1, &self.device)?.reshape((84, 2))?;
        let where_ = att.transpose(1, 2)?.broadcast_matmul(&grid)?.reshape((b, 1, 1, 2 * WHERE_HEADS))?;
        let where_ = where_.broadcast_as((b, 7, 12, 2 * WHERE_HEADS))?;
        Tensor::cat(&[&x, &where_], 3)
    }

    /// Input size `[w, h]`.
    pub fn input_size(&self) -> [usize; 2] {
        self.input
    }
}

impl FeatureSource for Backbone {
    fn name(&self) -> &'static str {
        "backbone"
    }

    fn batch_features(&self, items: &[&Prepared], len: usize) -> candle_core::Result<Tensor> {
        let [w, h] = self.input;
        let per = 3 * h * w;
        let mut v = Vec::with_capacity(items.len() * per);
        for p in items {
            match &p.image {
                Some(img) if img.len() == per => patchify(img, self.input, &mut v),
                _ => candle_core::bail!("clip {} has no {w}×{h} frame for the backbone", p.index),
            }
        }
        let patches = Tensor::from_vec(v, (items.len(), 7, 12, per / 84), &self.device)?;
        let _ = len; // one map per clip: the network shares it across slots (L = 1)
        self.forward(&patches)?.permute((0, 3, 1, 2))?.unsqueeze(1)?.contiguous()
        // (B, 1, C, 7, 12)
    }
}

/// Appends the 7×12 patches of a (3, h, w) image, each flattened as (3, p_h, p_w): the exact
/// im2col of a stride-p, kernel-p convolution.
pub fn patchify(img: &[f32], [w, h]: [usize; 2], out: &mut Vec<f32>) {
    let (pw, ph) = (w / 12, h / 7);
    for i in 0..7 {
        for j in 0..12 {
            for c in 0..3 {
                for y in 0..ph {
                    let row = (c * h + i * ph + y) * w + j * pw;
                    out.extend_from_slice(&img[row..row + pw]);
                }
            }
        }
    }
}

/// (B, 7, 12, 2) normalised cell-centre coordinates in [−0.5, 0.5].
fn coord_channels(b: usize, device: &Device) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(7 * 12 * 2);
    for i in 0..7 {
        for j in 0..12 {
            v.push((j as f32 + 0.5) / 12.0 - 0.5);
            v.push((i as f32 + 0.5) / 7.0 - 0.5);
        }
    }
    Tensor::from_vec(v, (1, 7, 12, 2), device)?.broadcast_as((b, 7, 12, 2))?.contiguous()
}

/// 3×3 neighbourhoods with zero padding: (B, H, W, C) → (B, H, W, 9C).
fn im2col3(x: &Tensor) -> candle_core::Result<Tensor> {
    let (_, h, w, _) = x.dims4()?;
    let p = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?;
    let mut cols = Vec::with_capacity(9);
    for dy in 0..3 {
        for dx in 0..3 {
            cols.push(p.narrow(1, dy, h)?.narrow(2, dx, w)?);
        }
    }
    Tensor::cat(&cols, 3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use madiff_model::ParamStore;

    #[test]
    fn im2col_matches_a_direct_convolution_sum() {
        let dev = Device::Cpu;
        let x = Tensor::arange(0f32, 2.0 * 7.0 * 12.0 * 3.0, &dev).unwrap().reshape((2, 7, 12, 3)).unwrap();
        let cols = im2col3(&x).unwrap();
        assert_eq!(cols.dims(), &[2, 7, 12, 27]);
        let v = cols.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let xv = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let at = |b: usize, i: usize, j: usize, c: usize| v[((b * 7 + i) * 12 + j) * 27 + c];
        let inp = |b: usize, i: usize, j: usize, c: usize| xv[((b * 7 + i) * 12 + j) * 3 + c];
        // Centre tap (dy = dx = 1) equals the input; the top-left tap of cell (0, 0) is padding;
        // the top-left tap of (2, 2) is the input at (1, 1).
        for c in 0..3 {
            assert_eq!(at(1, 3, 4, 12 + c), inp(1, 3, 4, c));
            assert_eq!(at(0, 0, 0, c), 0.0);
            assert_eq!(at(0, 2, 2, c), inp(0, 1, 1, c));
        }
    }

    #[test]
    fn patchify_is_the_strided_convolution_im2col() {
        let (w, h) = (24, 14);
        let img: Vec<f32> = (0..3 * h * w).map(|i| i as f32).collect();
        let mut out = Vec::new();
        patchify(&img, [w, h], &mut out);
        assert_eq!(out.len(), img.len());
        // Patch (i = 1, j = 2), channel 1, row 1, col 0 is pixel (x = 4, y = 3) of channel 1.
        let patch = &out[(12 + 2) * 12..(12 + 3) * 12];
        assert_eq!(patch[4 + 2], img[(h + 3) * w + 4]);
    }

    #[test]
    fn backbone_gives_every_parameter_a_gradient() {
        let dev = Device::Cpu;
        let store = ParamStore::new(&dev, 3, true);
        let bb = Backbone::new(&store.root().pp("backbone"), [24, 14], 12, 2).unwrap();
        let img = Tensor::randn(0f32, 0.3, (2, 7, 12, 12), &dev).unwrap();
        let out = bb.forward(&img).unwrap();
        assert_eq!(out.dims(), &[2, 7, 12, 12]);
        assert!(Backbone::new(&store.root().pp("b2"), [24, 14], 8, 1).is_err());
        let g = out.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in store.vars() {
            let gr = g.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(gr.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
    }
}
