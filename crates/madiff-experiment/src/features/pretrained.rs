//! A pretrained backbone as the feature source: torchvision's ImageNet MobileNetV2
//! (`madiff_vision::backbones`) on the last observed frame, and a trained 1×1 projection to the
//! model's `visual_channels`.
//!
//! Frozen (`finetune_stages = 0`), its map at the tap is computed once per clip
//! ([`FeatureSource::precompute`], kept in `Prepared::visual`). With `finetune_stages = n`, the
//! map just before the tap's last n stages is what is computed once per clip and kept; those
//! stages (and the 1×1 head for the stride-32 tap) run on every batch as candle modules on the
//! model's device, their weights parameters of the run (`pretrained.finetune.*`, initialised
//! from the pretrained ones, batch norms folded) that train with the model and are saved in
//! its checkpoints.
//!
//! With `[features.goal]`, the projection makes `visual_channels` − [`GOAL_CHANNELS`] channels
//! and the goal detector's answer fills the last [`GOAL_CHANNELS`], the same in every cell, as
//! in the backbone's map ([`super::backbone::goal_rows`]).

use super::FeatureSource;
use crate::config::{MotionUnits, GOAL_CHANNELS};
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::params::{Init, Scope};
use madiff_vision::backbones::{imagenet_normalise, MobileNetV2, Suffix, Tap};
use std::path::{Path, PathBuf};

/// Frames per MobileNetV2 batch while precomputing.
const CHUNK: usize = 16;

/// Name prefix of the fine-tuned stages' parameters in the run's store (and checkpoints).
pub const FINETUNED: &str = "pretrained.finetune.";

/// The frame MobileNetV2 sees, `[w, h]`.
const FRAME: [usize; 2] = [384, 224];

/// MobileNetV2's map (its last stages trainable where fine-tuned), projected, with the goal
/// channels where the run has the goal detector.
pub struct PretrainedMobileNet {
    net: MobileNetV2,
    tap: Tap,
    head: MapHead,
    finetune: Option<Suffix>,
    finetune_stages: usize,
    device: Device,
}

/// The weight file: `weights` when given, else the installed asset.
pub fn weight_path(weights: Option<&str>) -> PathBuf {
    match weights {
        Some(w) => PathBuf::from(w),
        None => madiff_files::assets::MOBILENET_V2
            .find()
            .unwrap_or_else(|| madiff_files::assets::MOBILENET_V2.default_path()),
    }
}

impl PretrainedMobileNet {
    /// Loads the network from `weights` and builds, under `scope` (`pretrained.*`), the
    /// projection to `channels` (`project`; `channels` − [`GOAL_CHANNELS`] with `goal`, the
    /// units of the prepared homographies the goal channels need) and, with `finetune_stages`
    /// n > 0, the trainable copy of the last n stages before `tap` (`finetune.blocks.*`,
    /// `finetune.head.*`).
    pub fn new(
        scope: &Scope,
        weights: &Path,
        tap: Tap,
        channels: usize,
        goal: Option<MotionUnits>,
        finetune_stages: usize,
    ) -> crate::Result<Self> {
        let device = scope.store().device().clone();
        let net = MobileNetV2::load(weights, &device)?;
        let finetune = match finetune_stages {
            0 => None,
            n => {
                let ft = scope.pp("finetune");
                Some(net.suffix(tap, n)?.map_params(|name, t| -> crate::Result<Tensor> {
                    let values = t.flatten_all()?.to_vec1::<f32>()?;
                    Ok(ft.param(name, t.dims(), Init::Values(values))?)
                })?)
            }
        };
        let head = MapHead::new(scope, MobileNetV2::channels(tap), channels, goal)?;
        Ok(Self { net, tap, head, finetune, finetune_stages, device })
    }

    /// Values kept per clip: the tap's map, or the fine-tuned stages' input.
    fn cached_len(&self) -> usize {
        match &self.finetune {
            None => MobileNetV2::channels(self.tap) * 84,
            Some(s) => {
                let st = s.input_stride();
                s.input_channels() * (FRAME[1] / st) * (FRAME[0] / st)
            }
        }
    }

    /// What is kept per clip for prepared (3, 224, 384) frames in `[−0.5, 0.5]`, flattened: the
    /// (B, C_raw, 7, 12) maps, or with fine-tuning the frozen start's maps.
    fn maps(&self, frames: &[&[f32]]) -> candle_core::Result<Vec<f32>> {
        let mut v = Vec::with_capacity(frames.len() * 3 * FRAME[0] * FRAME[1]);
        for f in frames {
            let start = v.len();
            v.extend(f.iter().map(|x| x + 0.5));
            imagenet_normalise(&mut v[start..]);
        }
        let x = Tensor::from_vec(v, (frames.len(), 3, FRAME[1], FRAME[0]), &self.device)?;
        let map = match &self.finetune {
            None => self.net.grid_features(&x, self.tap),
            Some(_) => self.net.prefix_features(&x, self.tap, self.finetune_stages),
        }
        .map_err(vision_err)?;
        map.flatten_all()?.to_vec1::<f32>()
    }
}

fn vision_err(e: madiff_vision::VisionError) -> candle_core::Error {
    candle_core::Error::Msg(e.to_string())
}

impl FeatureSource for PretrainedMobileNet {
    fn name(&self) -> &'static str {
        "mobilenet_v2"
    }

    fn precomputes(&self) -> bool {
        true
    }

    fn precompute(&self, items: &mut [Prepared]) -> candle_core::Result<()> {
        let per = self.cached_len();
        let todo: Vec<usize> =
            (0..items.len()).filter(|&i| items[i].visual.as_ref().is_none_or(|g| g.len() != per)).collect();
        for chunk in todo.chunks(CHUNK) {
            let frames: Vec<&[f32]> = chunk
                .iter()
                .map(|&i| match &items[i].image {
                    Some(img) if img.len() == 3 * FRAME[0] * FRAME[1] => Ok(img.as_slice()),
                    _ => Err(candle_core::Error::Msg(format!(
                        "clip {} has no 384×224 frame for mobilenet_v2",
                        items[i].index
                    ))),
                })
                .collect::<candle_core::Result<_>>()?;
            let maps = self.maps(&frames)?;
            for (k, &i) in chunk.iter().enumerate() {
                items[i].visual = Some(maps[k * per..(k + 1) * per].to_vec());
                // The frame has done its work: keep only the map.
                items[i].image = None;
            }
        }
        Ok(())
    }

    fn batch_features(&self, items: &[&Prepared], _len: usize) -> candle_core::Result<Tensor> {
        let b = items.len();
        let c = MobileNetV2::channels(self.tap);
        let raw = match &self.finetune {
            None => Tensor::from_vec(super::stacked(items, c * 84, self.name())?, (b, c, 84), &self.device)?,
            Some(suffix) => {
                let st = suffix.input_stride();
                let shape = (b, suffix.input_channels(), FRAME[1] / st, FRAME[0] / st);
                let x = Tensor::from_vec(
                    super::stacked(items, self.cached_len(), self.name())?,
                    shape,
                    &self.device,
                )?;
                suffix.forward(&x).map_err(vision_err)?.reshape((b, c, 84))?
            }
        };
        self.head.forward(&raw, items)
    }
}

/// What the model gets of a (B, C_raw, 84) map on the 7×12 grid: a trained 1×1 projection to
/// `channels` (to `channels` − [`GOAL_CHANNELS`] with the goal detector), then the clips' goal
/// channels, the same in every cell.
pub struct MapHead {
    project: Linear,
    goal: Option<MotionUnits>,
}

impl MapHead {
    /// The projection from `raw` channels under `scope` (`project`); `goal` holds the units of
    /// the prepared homographies when the goal channels are appended.
    pub fn new(scope: &Scope, raw: usize, channels: usize, goal: Option<MotionUnits>) -> crate::Result<Self> {
        let out = match goal {
            Some(_) if channels <= GOAL_CHANNELS => {
                return Err(crate::TrainError::config(
                    "<features>",
                    "model.visual_channels",
                    format!("{channels}: must exceed the {GOAL_CHANNELS} goal channels"),
                ))
            }
            Some(_) => channels - GOAL_CHANNELS,
            None => channels,
        };
        Ok(Self { project: Linear::new(&scope.pp("project"), raw, out, true)?, goal })
    }

    /// The (B, 1, channels, 7, 12) batch of `items` from their (B, C_raw, 84) `raw` maps.
    pub fn forward(&self, raw: &Tensor, items: &[&Prepared]) -> candle_core::Result<Tensor> {
        let map = super::project_cells(raw, Some(&self.project))?;
        let Some(units) = self.goal else { return Ok(map) };
        let b = items.len();
        let g =
            super::backbone::goal_rows(items, units, raw.device())?.reshape((b, 1, GOAL_CHANNELS, 1, 1))?;
        Tensor::cat(&[&map, &g.broadcast_as((b, 1, GOAL_CHANNELS, 7, 12))?], 2)?.contiguous()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::experiment::Experiment;
    use madiff_model::ParamStore;

    fn clip(index: usize, len: usize, image: Option<Vec<f32>>) -> Prepared {
        Prepared {
            index,
            n_valid: len,
            n_obs: len / 2,
            traj: vec![0.0; 2 * len],
            motion: (0..len).flat_map(|_| [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]).collect(),
            image,
            visual: None,
            frame_size: (384, 224),
            origin: [0.5, 0.5],
            goal: None,
            located_goal: None,
            canvas: madiff_data::Canvas::Local,
        }
    }

    fn host(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    #[test]
    fn the_goal_detectors_answer_fills_the_last_channels() {
        let dev = Device::Cpu;
        let store = ParamStore::new(&dev, 3, false);
        let scope = store.root().pp("pretrained");
        let with = MapHead::new(&scope.pp("a"), 16, 12, Some(MotionUnits::Normalised)).unwrap();
        let without = MapHead::new(&scope.pp("b"), 16, 12, None).unwrap();
        assert!(MapHead::new(&scope.pp("c"), 16, GOAL_CHANNELS, Some(MotionUnits::Normalised)).is_err());
        let raw = Tensor::randn(0f32, 1.0, (2, 16, 84), &dev).unwrap();
        let (mut p, mut q) = (clip(4, 4, None), clip(5, 4, None));
        assert_eq!(without.forward(&raw, &[&p, &q]).unwrap().dims(), &[2, 1, 12, 7, 12]);
        let e = with.forward(&raw, &[&p, &q]).unwrap_err().to_string();
        assert!(e.contains("clip 4") && e.contains("annotation"), "{e}");
        p.located_goal = Some([0.1, -0.2, 0.9]);
        q.located_goal = Some([-0.3, 0.25, 0.4]);
        let map = with.forward(&raw, &[&p, &q]).unwrap();
        assert_eq!(map.dims(), &[2, 1, 12, 7, 12]);
        let v = host(&map);
        for (b, item) in [&p, &q].into_iter().enumerate() {
            let want = super::super::backbone::goal_channels(
                item,
                &item.located_goal.unwrap(),
                MotionUnits::Normalised,
            );
            for (k, w) in want.iter().enumerate() {
                for cell in [0, 41, 83] {
                    let got = v[(b * 12 + 7 + k) * 84 + cell];
                    assert!((got - w).abs() < 1e-6, "clip {b} goal channel {k} cell {cell}: {got} vs {w}");
                }
            }
        }
        // Another answer for the same map changes the model's input.
        q.located_goal = Some([0.3, 0.0, 0.8]);
        assert_ne!(host(&with.forward(&raw, &[&p, &q]).unwrap()), v);
    }

    fn experiment_config(finetune: usize, goal: bool) -> TrainConfig {
        let text = format!(
            "[model]\nhidden = 16\nn_layers = 1\nvisual_channels = 12\nloc_mid = 8\npost_h1 = 16\npost_h2 = 8\n\
             [features]\nsource = \"mobilenet_v2\"\ninput_size = [384, 224]\nfinetune_stages = {finetune}\n\
             [features.goal]\nenabled = {goal}\ninput_size = [96, 56]\nwidth = 4\ndepth = 1\n[run]\nmax_len = 6\n"
        );
        TrainConfig::from_toml(&text, Path::new("ft.toml")).unwrap()
    }

    fn frames(n: usize) -> Vec<Prepared> {
        (0..n)
            .map(|i| {
                let img = (0..3 * 384 * 224).map(|k| ((k * (7 + i) % 251) as f32 / 251.0) - 0.5).collect();
                clip(i, 6, Some(img))
            })
            .collect()
    }

    fn features(exp: &Experiment, clips: &[Prepared]) -> Tensor {
        let prepared = exp.annotated(clips).unwrap();
        let refs: Vec<&Prepared> = prepared.iter().collect();
        exp.features.batch_features(&refs, 6).unwrap()
    }

    /// Fine-tuning starts from the pretrained network, trains its last stages (gradients reach
    /// every one of their weights) and its weights come back from the checkpoint: a run reloaded
    /// gives the same maps, which differ from a fresh run's once the weights moved.
    #[test]
    #[ignore = "needs scripts/setup-assets.sh"]
    fn fine_tuned_stages_train_and_come_back_from_the_checkpoint() {
        let dev = Device::Cpu;
        let clips = frames(2);
        let frozen = Experiment::new(&experiment_config(0, false), &dev, false).unwrap();
        let exp = Experiment::new(&experiment_config(1, false), &dev, true).unwrap();
        let tuned: Vec<_> = exp.store.vars().into_iter().filter(|(n, _)| n.starts_with(FINETUNED)).collect();
        let names: Vec<&str> = tuned.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names.len(), 8, "{names:?}");
        assert!(names.contains(&"pretrained.finetune.blocks.16.depthwise.weight"), "{names:?}");
        assert!(names.contains(&"pretrained.finetune.head.weight"), "{names:?}");
        let start = features(&exp, &clips);
        let reference = host(&features(&frozen, &clips));
        let worst = host(&start).iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-4, "fine-tuning starts {worst} away from the frozen network");
        let grads = start.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in &tuned {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
        for (_, var) in &tuned {
            var.set(&var.as_tensor().affine(1.05, 0.01).unwrap()).unwrap();
        }
        let moved = host(&features(&exp, &clips));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ft.safetensors");
        exp.save(&path, &Default::default()).unwrap();
        let (back, _) = Experiment::load(&path, &dev, false).unwrap();
        assert_eq!(host(&features(&back, &clips)), moved);
        let fresh = Experiment::new(&experiment_config(1, false), &dev, false).unwrap();
        assert_ne!(host(&features(&fresh, &clips)), moved);
    }

    /// The goal detector's answer reaches mobilenet_v2's map, frozen or fine-tuned: the maps
    /// with the detector differ from those without it in their last channels.
    #[test]
    #[ignore = "needs scripts/setup-assets.sh"]
    fn mobilenet_v2_maps_carry_the_goal_channels() {
        let dev = Device::Cpu;
        let clips = frames(2);
        for finetune in [0, 1] {
            let exp = Experiment::new(&experiment_config(finetune, true), &dev, false).unwrap();
            assert_eq!(exp.goal().unwrap().detector_size(), [96, 56]);
            let map = features(&exp, &clips);
            assert_eq!(map.dims(), &[2, 1, 12, 7, 12]);
            let prepared = exp.annotated(&clips).unwrap();
            let v = host(&map);
            for (b, p) in prepared.iter().enumerate() {
                let want = super::super::backbone::goal_channels(
                    p,
                    &p.located_goal.unwrap(),
                    MotionUnits::Normalised,
                );
                for (k, w) in want.iter().enumerate() {
                    assert!(
                        (v[(b * 12 + 7 + k) * 84 + 20] - w).abs() < 1e-6,
                        "finetune {finetune} channel {k}"
                    );
                }
            }
        }
    }
}
