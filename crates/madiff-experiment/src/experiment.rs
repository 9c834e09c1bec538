//! One trainable experiment: the network chosen by the config, its feature source, the noise
//! schedule and the parameter store they share, and the goal detector (with its own store)
//! when the config has one; batching, the loss, sampling and checkpoints.

use crate::config::{FeatureKind, Method, TrainConfig};
use crate::error::{Result, TrainError};
use crate::features::backbone::Backbone;
use crate::features::{FeatureSource, NoFeatures, NpyFeatures};
use crate::goal::GoalDetector;
use crate::prepare::{ClipPrepOptions, Prepared};
use crate::seeds::Seeds;
use candle_core::{Device, Tensor};
use madiff_model::diffusion::{
    training_losses, NoiseSchedule, Precision, SamplingPipeline, SeededNoise, TimestepDraw,
};
use madiff_model::madiff::hold_future_motion;
use madiff_model::{Batch, Madiff, Masks, ParamStore};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Metadata key of the experiment configuration inside a checkpoint.
pub const TRAIN_CONFIG_KEY: &str = "madiff_train_config";

/// Name prefix of the goal detector's tensors inside a checkpoint (the detector's own
/// parameter names follow it).
const GOAL_TENSORS: &str = "goal_detector.";

/// A checkpoint read back by [`Experiment::read_checkpoint`].
pub struct Checkpoint {
    /// The experiment configuration it was written with.
    pub cfg: TrainConfig,
    /// Its tensors by name.
    pub tensors: HashMap<String, Tensor>,
    /// The other metadata entries (such as `epoch`).
    pub meta: BTreeMap<String, String>,
}

/// The network of an experiment.
pub enum Net {
    /// MADiff or one of its ablations.
    Madiff(Madiff),
    /// The recurrent encoder-decoder baseline.
    Seq2seq(madiff_model::seq2seq::Seq2Seq),
}

/// The per-batch loss and what the timestep sampler records.
pub struct StepLoss {
    /// Scalar loss to back-propagate.
    pub loss: Tensor,
    /// Per-sample weighted totals (for the loss-aware sampler; empty for Seq2Seq).
    pub totals: Vec<f64>,
    /// Batch means of each unweighted per-sample loss term, by name (`latent`, `prior`,
    /// `decoded`, `reg`, `angle`, `length`; empty for Seq2Seq).
    pub terms: Vec<(&'static str, f64)>,
}

/// Network + features + schedule over one parameter store, and the goal detector.
pub struct Experiment {
    /// The configuration.
    pub cfg: TrainConfig,
    /// Every parameter of the network and the backbone, by name (not the goal detector's).
    pub store: ParamStore,
    /// The network.
    pub net: Net,
    /// The visual feature source.
    pub features: Box<dyn FeatureSource + Send + Sync>,
    /// The sqrt noise schedule (1000 steps).
    pub schedule: NoiseSchedule,
    /// The arithmetic of the denoiser when sampling ([`Experiment::predict`]): f32 (the
    /// default), or the fast inference of bf16 products on AMX tiles where the CPU has them (see
    /// [`madiff_model::diffusion::Precision`]).
    pub precision: Precision,
    goal: Option<GoalDetector>,
    device: Device,
}

impl Experiment {
    /// Builds a freshly initialised experiment on `device` (the `init` and `goal.init` streams
    /// of `cfg.seed`).
    pub fn new(cfg: &TrainConfig, device: &Device, trainable: bool) -> Result<Self> {
        let seeds = Seeds::new(cfg.seed);
        let store = ParamStore::new(device, seeds.stream("init"), trainable);
        let net = match cfg.method {
            Method::Madiff => Net::Madiff(Madiff::new(&cfg.model, &store)?),
            Method::Seq2seq => {
                Net::Seq2seq(madiff_model::seq2seq::Seq2Seq::new(&cfg.model, cfg.seq2seq.hidden, &store)?)
            }
        };
        let c = cfg.model.visual_channels;
        let features: Box<dyn FeatureSource + Send + Sync> = match cfg.features.source {
            FeatureKind::Backbone => Box::new(Backbone::new(
                &store.root().pp("backbone"),
                cfg.features.input_size,
                c,
                cfg.features.blocks,
                cfg.features.goal.enabled,
                cfg.run.motion_units,
            )?),
            FeatureKind::MobilenetV2 => Box::new(crate::features::pretrained::PretrainedMobileNet::new(
                &store.root().pp("pretrained"),
                &crate::features::pretrained::weight_path(cfg.features.weights.as_deref()),
                cfg.features.tap,
                c,
                cfg.features.goal.enabled.then_some(cfg.run.motion_units),
                cfg.features.finetune_stages,
            )?),
            FeatureKind::Handfeat => Box::new(crate::features::handfeat::HandFeatures::new(
                &store.root().pp("handfeat"),
                &crate::features::handfeat::model_path(cfg.features.weights.as_deref()),
                c,
            )?),
            FeatureKind::Onnx => {
                let spec = cfg.features.onnx.as_ref().ok_or_else(|| {
                    crate::TrainError::input(
                        std::path::Path::new("config"),
                        "features.onnx",
                        "source = \"onnx\" needs a [features.onnx] section",
                    )
                })?;
                Box::new(crate::features::onnx::OnnxFeatures::new(
                    &store.root().pp("onnx"),
                    spec,
                    cfg.features.input_size,
                    c,
                )?)
            }
            FeatureKind::Npy => Box::new(NpyFeatures { channels: c, device: device.clone() }),
            FeatureKind::None => Box::new(NoFeatures { channels: c, device: device.clone() }),
        };
        let goal = if cfg.features.goal.enabled {
            let g = &cfg.features.goal;
            Some(GoalDetector::new(device, seeds.stream("goal.init"), cfg.features.input_size, g)?)
        } else {
            None
        };
        Ok(Self {
            cfg: cfg.clone(),
            store,
            net,
            features,
            schedule: NoiseSchedule::sqrt(1000),
            precision: Precision::F32,
            goal,
            device: device.clone(),
        })
    }

    /// The device the parameters and batches live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The run's seed streams.
    pub fn seeds(&self) -> Seeds {
        Seeds::new(self.cfg.seed)
    }

    /// The goal detector, when the config has one.
    pub fn goal(&self) -> Option<&GoalDetector> {
        self.goal.as_ref()
    }

    /// Prepared clips with what is computed once per clip added: the goal detector's answer
    /// (when the run has one) and a frozen feature source's map.
    pub fn annotated<'a>(&self, items: &'a [Prepared]) -> Result<std::borrow::Cow<'a, [Prepared]>> {
        let mut items = crate::goal::annotated(self.goal(), items)?;
        if self.features.precomputes() {
            self.features.precompute(items.to_mut())?;
        }
        Ok(items)
    }

    /// How clips must be prepared for this experiment.
    pub fn prepare_options(&self) -> ClipPrepOptions {
        ClipPrepOptions {
            max_len: self.cfg.run.max_len,
            motion_units: self.cfg.run.motion_units,
            origin: self.cfg.run.origin,
            image_size: matches!(
                self.cfg.features.source,
                FeatureKind::Backbone | FeatureKind::MobilenetV2 | FeatureKind::Handfeat | FeatureKind::Onnx
            )
            .then_some(self.cfg.features.input_size),
            glimpse: (self.cfg.features.glimpse > 0.0).then_some(self.cfg.features.glimpse),
            npy_channels: (self.cfg.features.source == FeatureKind::Npy)
                .then_some(self.cfg.model.visual_channels),
        }
    }

    /// Stacks prepared clips into a batch and its masks.
    pub fn batch(&self, items: &[&Prepared]) -> Result<(Batch, Masks)> {
        let l = self.cfg.run.max_len;
        let b = items.len();
        let traj: Vec<f32> = items.iter().flat_map(|p| p.traj.iter().copied()).collect();
        let motion: Vec<f32> = items.iter().flat_map(|p| p.motion.iter().copied()).collect();
        let n_valid: Vec<usize> = items.iter().map(|p| p.n_valid).collect();
        let n_obs: Vec<usize> = items.iter().map(|p| p.n_obs).collect();
        let mut visual = self.features.batch_features(items, l)?;
        if matches!(self.net, Net::Seq2seq(_)) && visual.dim(1)? == 1 {
            // Seq2Seq pools one map per frame: give every slot the shared map.
            let d = visual.dims().to_vec();
            visual = visual.broadcast_as((b, l, d[2], d[3], d[4]))?.contiguous()?;
        }
        let batch = Batch {
            traj: Tensor::from_vec(traj, (b, l, 2), &self.device)?,
            visual,
            motion: Tensor::from_vec(motion, (b, l, 3, 3), &self.device)?,
            n_valid: n_valid.clone(),
        };
        let masks = Masks::with_observed(&n_valid, &n_obs, l, &self.device)?;
        Ok((batch, masks))
    }

    /// The training loss of one batch.
    pub fn loss(&self, items: &[&Prepared], draw: &TimestepDraw, noise_seed: u64) -> Result<StepLoss> {
        let (mut batch, masks) = self.batch(items)?;
        if self.cfg.run.hold_future_motion_in_training {
            batch.motion = hold_future_motion(&batch.motion, &masks)?;
        }
        match &self.net {
            Net::Madiff(m) => {
                let mut noise = SeededNoise::new(noise_seed);
                let l =
                    training_losses(m, &batch, &masks, &self.schedule, draw, &self.cfg.losses, &mut noise)?;
                let totals = l.total.to_vec1::<f32>()?.iter().map(|&v| v as f64).collect();
                let mut terms = Vec::with_capacity(6);
                for (name, t) in [
                    ("latent", &l.mse),
                    ("prior", &l.prior),
                    ("decoded", &l.decoded),
                    ("reg", &l.reg),
                    ("angle", &l.angle),
                    ("length", &l.length),
                ] {
                    terms.push((name, t.mean_all()?.to_scalar::<f32>()? as f64));
                }
                Ok(StepLoss { loss: l.loss, totals, terms })
            }
            Net::Seq2seq(s) => {
                Ok(StepLoss { loss: s.loss(&batch, &masks)?, totals: Vec::new(), terms: Vec::new() })
            }
        }
    }

    /// `k` predictions per clip: for every clip, `k` samples of its future waypoints in
    /// normalised [0, 1] coordinates (uncentred). Future egomotion is held at the last observed
    /// homography, as the official test loaders do.
    pub fn predict(
        &self,
        items: &[&Prepared],
        k: usize,
        seed: u64,
        frame_size: (u32, u32),
    ) -> Result<Vec<Vec<Vec<[f32; 2]>>>> {
        let (batch, masks) = self.batch(items)?;
        let held = Batch { motion: hold_future_motion(&batch.motion, &masks)?, ..batch };
        let (k, flat) = match &self.net {
            Net::Madiff(m) => {
                let enc = m.encode(&held, &masks)?;
                let opts = self.cfg.sample_options(frame_size);
                let pipe = SamplingPipeline {
                    precision: self.precision,
                    ..SamplingPipeline::from_options(m, &self.schedule, &opts)
                };
                let w = pipe.run_many(&enc, &masks, &mut SeededNoise::new(seed), k)?;
                (k, w.flatten_all()?.to_vec1::<f32>()?)
            }
            Net::Seq2seq(s) => (1, s.predict(&held, &masks)?.flatten_all()?.to_vec1::<f32>()?),
        };
        let (b, l) = (items.len(), self.cfg.run.max_len);
        Ok(items
            .iter()
            .enumerate()
            .map(|(i, p)| {
                (0..k)
                    .map(|s| {
                        (p.n_obs..p.n_valid)
                            .map(|t| {
                                let o = ((s * b + i) * l + t) * 2;
                                [flat[o] + p.origin[0], flat[o + 1] + p.origin[1]]
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect())
    }

    /// Writes the parameters (the goal detector's too) and the experiment config atomically to
    /// `path`.
    pub fn save(&self, path: &Path, extra: &BTreeMap<String, String>) -> Result<()> {
        let mut extra = extra.clone();
        let json = serde_json::to_string(&self.cfg)
            .map_err(|e| TrainError::input_from(path, TRAIN_CONFIG_KEY, "cannot be written", e))?;
        extra.insert(TRAIN_CONFIG_KEY.to_string(), json);
        let mut tensors = self.store.tensors();
        if let Some(det) = &self.goal {
            tensors.extend(det.store().tensors().into_iter().map(|(n, t)| (format!("{GOAL_TENSORS}{n}"), t)));
        }
        madiff_model::checkpoint::save(path, &tensors, &self.cfg.model, &extra)?;
        Ok(())
    }

    /// Reads a checkpoint written by [`Experiment::save`] without building the experiment.
    pub fn read_checkpoint(path: &Path) -> Result<Checkpoint> {
        let (_, tensors, mut meta) = madiff_model::checkpoint::load(path)?;
        let json = meta.remove(TRAIN_CONFIG_KEY).ok_or_else(|| {
            TrainError::input(path, TRAIN_CONFIG_KEY, "missing: not a checkpoint written by `madiff train`")
        })?;
        let cfg: TrainConfig = serde_json::from_str(&json).map_err(|e| {
            TrainError::input_from(path, TRAIN_CONFIG_KEY, "invalid experiment configuration", e)
        })?;
        Ok(Checkpoint { cfg, tensors: tensors.into_iter().collect(), meta })
    }

    /// Copies a checkpoint's weights into this experiment's parameters (and its goal
    /// detector's); every parameter must be there with its shape. Errors name `path`.
    pub fn load_weights(&self, ck: &Checkpoint, path: &Path) -> Result<()> {
        self.store.load(&ck.tensors, path)?;
        if let Some(det) = &self.goal {
            let own: HashMap<String, Tensor> = ck
                .tensors
                .iter()
                .filter_map(|(n, t)| n.strip_prefix(GOAL_TENSORS).map(|n| (n.to_string(), t.clone())))
                .collect();
            det.load(&own, path)?;
        }
        Ok(())
    }

    /// Replaces the seeded initialisation of the network's parameters by the weights of a
    /// checkpoint: a madiff checkpoint (safetensors, [`Experiment::save`]) or an official MADiff
    /// checkpoint (`checkpoint_N.pth.tar`, read by [`madiff_model::checkpoint::read_official`]).
    ///
    /// The checkpoint must hold this experiment's architecture: every parameter with its shape,
    /// and no tensor the experiment does not have. An official file holds the six official
    /// modules only, so it is compared with the parameters under those modules, and any other
    /// parameter (a feature extractor's) keeps its seeded value. A madiff checkpoint's goal
    /// detector is not read: the detector of a new run is fitted as usual.
    ///
    /// # Errors
    /// [`TrainError::Model`] naming `path` and the first tensor that is missing, has another
    /// shape or is not part of this experiment; nothing is changed then.
    pub fn init_from(&self, path: &Path) -> Result<()> {
        use madiff_model::checkpoint::{check_against, read_official, OFFICIAL_MODULES};
        let mut magic = [0u8; 4];
        let official = std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
            .map_err(|e| TrainError::io(path, e))
            .map(|()| magic == *b"PK\x03\x04")?;
        let mut expected = self.store.expected();
        let found: Vec<(String, Tensor)> = if official {
            expected.retain(|(n, _)| OFFICIAL_MODULES.iter().any(|m| n.starts_with(&format!("{m}."))));
            read_official(path)?
        } else {
            let mut found: Vec<_> = Self::read_checkpoint(path)?
                .tensors
                .into_iter()
                .filter(|(n, _)| !n.starts_with(GOAL_TENSORS))
                .collect();
            found.sort_by(|a, b| a.0.cmp(&b.0));
            found
        };
        check_against(&expected, &found, path)?;
        let found: HashMap<String, Tensor> = found.into_iter().collect();
        if official {
            for m in OFFICIAL_MODULES {
                self.store.load_prefix(&found, &format!("{m}."), path)?;
            }
        } else {
            self.store.load(&found, path)?;
        }
        Ok(())
    }

    /// Loads an experiment saved by [`Experiment::save`] onto `device`, with its metadata.
    pub fn load(path: &Path, device: &Device, trainable: bool) -> Result<(Self, BTreeMap<String, String>)> {
        let ck = Self::read_checkpoint(path)?;
        let exp = Self::new(&ck.cfg, device, trainable)?;
        exp.load_weights(&ck, path)?;
        Ok((exp, ck.meta))
    }
}
