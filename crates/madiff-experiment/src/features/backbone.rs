//! The residual CNN backbone on the last observed frame, and the goal channels it appends from
//! the clips' goal-detector annotations.

use super::FeatureSource;
use crate::config::{MotionUnits, GOAL_CHANNELS, WHERE_HEADS};
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::ops::{im2col3, relu};
use madiff_model::params::Scope;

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
/// With `[features.goal]`, the last 5 channels instead hold each clip's goal-detector annotation
/// (`Prepared::located_goal`, see [`crate::goal`]): the located goal in the trajectory's
/// coordinates (x, y), in the frame's centred coordinates (x, y), and its confidence.
///
/// The map is computed once per clip and held for every slot (only observed frames are seen,
/// so no future image leaks into the prediction).
pub struct Backbone {
    stem: Linear,
    blocks: Vec<(Linear, Linear)>,
    attention: Linear,
    /// Append the clips' goal-detector annotations as [`GOAL_CHANNELS`] channels.
    goal_channels: bool,
    units: MotionUnits,
    input: [usize; 2],
    device: Device,
}

impl Backbone {
    /// Builds the parameters under `scope` (`backbone.*`); frames are `input` = `[w, h]`;
    /// with `goal_channels`, the last [`GOAL_CHANNELS`] of the `channels` hold the clips'
    /// goal-detector annotations; `units` are those of the prepared homographies (to carry the
    /// goal into the trajectory's coordinates).
    pub fn new(
        scope: &Scope,
        input: [usize; 2],
        channels: usize,
        blocks: usize,
        goal_channels: bool,
        units: MotionUnits,
    ) -> madiff_model::Result<Self> {
        let extra = if goal_channels { GOAL_CHANNELS } else { 0 };
        if channels <= 2 * WHERE_HEADS + extra {
            return Err(madiff_model::Error::Config(format!(
                "the backbone needs more than {} channels ({} hold its soft-argmax coordinates), got {channels}",
                2 * WHERE_HEADS,
                2 * WHERE_HEADS
            )));
        }
        let (pw, ph) = (input[0] / 12, input[1] / 7);
        let channels = channels - 2 * WHERE_HEADS - extra;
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
        Ok(Self {
            stem,
            blocks,
            attention,
            goal_channels,
            units,
            input,
            device: scope.store().device().clone(),
        })
    }

    /// (B, 7, 12, 3·p_h·p_w) patches (see [`patchify`]) → (B, 7, 12, C) maps (channels last).
    pub fn forward(&self, patches: &Tensor) -> candle_core::Result<Tensor> {
        let b = patches.dim(0)?;
        let coords = coord_channels(b, &self.device)?;
        let mut x = relu(&self.stem.forward(&Tensor::cat(&[patches, &coords], 3)?)?)?;
        for (c1, c2) in &self.blocks {
            let y = relu(&c1.forward(&im2col3(&x)?)?)?;
            x = relu(&(c2.forward(&im2col3(&y)?)? + x)?)?;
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
        let mut map = self.forward(&patches)?;
        if self.goal_channels {
            let g =
                goal_rows(items, self.units, &self.device)?.reshape((items.len(), 1, 1, GOAL_CHANNELS))?;
            map = Tensor::cat(&[&map, &g.broadcast_as((items.len(), 7, 12, GOAL_CHANNELS))?], 3)?;
        }
        map.permute((0, 3, 1, 2))?.unsqueeze(1)?.contiguous()
        // (B, 1, C, 7, 12)
    }
}

/// The (B, [`GOAL_CHANNELS`]) goal channels of `items`: [`goal_channels`] of each clip's
/// goal-detector annotation (`Prepared::located_goal`); a clip without one is an error naming it.
pub fn goal_rows(items: &[&Prepared], units: MotionUnits, device: &Device) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(items.len() * GOAL_CHANNELS);
    for p in items {
        let Some(f) = p.located_goal else {
            candle_core::bail!(
                "clip {} has no goal-detector annotation (run the goal stage: goal::annotate)",
                p.index
            )
        };
        v.extend(goal_channels(p, &f, units));
    }
    Tensor::from_vec(v, (items.len(), GOAL_CHANNELS), device)
}

/// The goal channels of one clip from the detector's `[x, y, confidence]` (centred coordinates
/// of the last observed frame): the goal in the trajectory's coordinates — the frame point as
/// it is for waypoints in their own frames, else carried to the canvas by that frame's
/// homography — minus the clip's origin, then the frame point and the confidence.
pub fn goal_channels(p: &Prepared, f: &[f32], units: MotionUnits) -> [f32; GOAL_CHANNELS] {
    let u = [f[0] as f64 + 0.5, f[1] as f64 + 0.5];
    let q = if p.canvas == madiff_data::Canvas::Local {
        u
    } else {
        let (sw, sh) = match units {
            MotionUnits::Normalised => (1.0, 1.0),
            MotionUnits::Pixels => (p.frame_size.0 as f64, p.frame_size.1 as f64),
        };
        let k = p.n_obs - 1;
        let hm: [[f64; 3]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|j| p.motion[k * 9 + i * 3 + j] as f64));
        madiff_linalg::homography::apply(&hm, [u[0] * sw, u[1] * sh]).map_or(u, |c| [c[0] / sw, c[1] / sh])
    };
    [(q[0] - p.origin[0] as f64) as f32, (q[1] - p.origin[1] as f64) as f32, f[0], f[1], f[2]]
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
        let bb = Backbone::new(&store.root().pp("backbone"), [24, 14], 12, 2, false, MotionUnits::Normalised)
            .unwrap();
        let img = Tensor::randn(0f32, 0.3, (2, 7, 12, 12), &dev).unwrap();
        let out = bb.forward(&img).unwrap();
        assert_eq!(out.dims(), &[2, 7, 12, 12]);
        assert!(
            Backbone::new(&store.root().pp("b2"), [24, 14], 8, 1, false, MotionUnits::Normalised).is_err()
        );
        let g = out.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in store.vars() {
            let gr = g.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(gr.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
    }

    #[test]
    fn goal_channels_come_from_the_clips_annotations() {
        let dev = Device::Cpu;
        let store = ParamStore::new(&dev, 3, false);
        let bb = Backbone::new(&store.root().pp("backbone"), [24, 14], 16, 1, true, MotionUnits::Normalised)
            .unwrap();
        let mut p = Prepared {
            index: 4,
            n_valid: 2,
            n_obs: 1,
            traj: vec![0.0; 4],
            motion: vec![0.0; 18],
            image: Some(vec![0.1; 3 * 14 * 24]),
            visual: None,
            frame_size: (240, 140),
            origin: [0.5, 0.5],
            goal: None,
            located_goal: None,
            canvas: madiff_data::Canvas::Local,
        };
        let e = bb.batch_features(&[&p], 2).unwrap_err().to_string();
        assert!(e.contains("clip 4") && e.contains("annotation"), "{e}");
        p.located_goal = Some([0.1, -0.2, 0.9]);
        let map = bb.batch_features(&[&p], 2).unwrap();
        assert_eq!(map.dims(), &[1, 1, 16, 7, 12]);
        let v = map.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Channel 11 + k, cell (3, 5): the k-th goal channel, the same in every cell.
        let at = |c: usize| v[(c * 7 + 3) * 12 + 5];
        let want = goal_channels(&p, &[0.1, -0.2, 0.9], MotionUnits::Normalised);
        for (k, w) in want.iter().enumerate() {
            assert!((at(11 + k) - w).abs() < 1e-6, "channel {k}: {} vs {w}", at(11 + k));
        }
    }

    #[test]
    fn goal_channels_carry_the_located_goal_into_the_trajectory_coordinates() {
        // Frame 1 (the last observed) → canvas is a translation by (32, −18) px of a 320×180
        // frame; the detector answers the frame point (0.1, −0.2) (centred) with confidence 0.8.
        let h = [[1.0f32, 0.0, 32.0], [0.0, 1.0, -18.0], [0.0, 0.0, 1.0]];
        let mut motion = vec![0f32; 18];
        for (j, v) in h.iter().flatten().enumerate() {
            motion[9 + j] = *v;
        }
        let mut p = Prepared {
            index: 0,
            n_valid: 3,
            n_obs: 2,
            traj: vec![0.0; 6],
            motion,
            image: None,
            visual: None,
            frame_size: (320, 180),
            origin: [0.4, 0.5],
            goal: None,
            located_goal: None,
            canvas: madiff_data::Canvas::Local,
        };
        let f = [0.1f32, -0.2, 0.8];
        // Waypoints in their own frames: the frame point itself, minus the origin.
        let g = goal_channels(&p, &f, MotionUnits::Pixels);
        assert!((g[0] - 0.2).abs() < 1e-6 && (g[1] + 0.2).abs() < 1e-6, "{g:?}");
        assert_eq!(&g[2..], &f);
        // Canvas waypoints: through the frame's homography first, in either unit.
        p.canvas = madiff_data::Canvas::First;
        let g = goal_channels(&p, &f, MotionUnits::Pixels);
        assert!((g[0] - (0.2 + 0.1)).abs() < 1e-6 && (g[1] - (-0.2 - 0.1)).abs() < 1e-6, "{g:?}");
        let norm = crate::prepare::in_unit_coordinates(&h.map(|r| r.map(|v| v as f64)), (320, 180));
        for (j, v) in norm.iter().flatten().enumerate() {
            p.motion[9 + j] = *v as f32;
        }
        let gn = goal_channels(&p, &f, MotionUnits::Normalised);
        assert!((gn[0] - g[0]).abs() < 1e-6 && (gn[1] - g[1]).abs() < 1e-6, "{gn:?} vs {g:?}");
    }
}
