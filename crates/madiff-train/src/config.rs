//! The experiment definition: one TOML file fixes the method, the model, the features, the
//! optimiser, the losses, the sampler and the run cadence. Unknown keys are errors.
//!
//! ```toml
//! method = "madiff"          # madiff | seq2seq
//! preset = "small"           # official | paper | small: model sizes, sampler, loss weights
//! seed = 1
//! [model]                    # any ModelConfig field, overriding the preset
//! hidden = 64
//! [features]
//! source = "backbone"        # backbone | npy | none
//! [optim]
//! lr = 1e-3
//! ```

use crate::error::{Result, TrainError};
use crate::goal::{GoalConfig, GOAL_CHANNELS};
use madiff_model::diffusion::{CdcGrid, SampleOptions, SamplerKind};
use madiff_model::losses::LossWeights;
use madiff_model::{ModelConfig, Preset, PresetName};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which model the run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// MADiff (or one of its ablations, chosen by the `[model]` switches).
    Madiff,
    /// The recurrent encoder-decoder baseline.
    Seq2seq,
}

/// Where the visual features come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureKind {
    /// A compact residual CNN trained from scratch with the model (the paper's ResNet ablation).
    Backbone,
    /// Precomputed `(F, C, 7, 12)` maps from `.npy` files in the official naming (GLIP).
    Npy,
    /// No visual input (trajectory-only ablation): zero maps.
    None,
}

/// Units of the homographies fed to MotionEncoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionUnits {
    /// Pixel homographies, as the official loaders feed them.
    Pixels,
    /// Homographies between normalised \[0,1\] coordinates (S·H·S⁻¹, S = diag(1/w, 1/h, 1)):
    /// frame-size independent and well scaled.
    Normalised,
}

/// The point the model's waypoint coordinates are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The canvas centre: `x − 0.5, y − 0.5` (the official EgoPAT3D-DT centring).
    CanvasCentre,
    /// Each clip's last observed waypoint: the model sees and predicts displacements from where
    /// the hand is now (translation-invariant; predictions are shifted back before scoring).
    LastObserved,
}

/// Learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// Constant after warm-up.
    Constant,
    /// Cosine decay to zero over the run after warm-up (the official choice).
    Cosine,
}

/// Visual feature settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// Feature source.
    pub source: FeatureKind,
    /// Backbone input size `[width, height]` (frames are resized to it).
    pub input_size: [usize; 2],
    /// Residual blocks of the backbone.
    pub blocks: usize,
    /// Directory of the `.npy` feature files (source = npy); defaults to `<data>/glip_feats`.
    pub npy_dir: Option<String>,
    /// Backbone input: 0 = the whole last observed frame; in (0, 1] a window of this fraction of
    /// the frame centred on the hand's last observed position (a hand-centred glimpse).
    pub glimpse: f64,
    /// The goal detector next to the backbone (`[features.goal]`, off by default).
    pub goal: GoalConfig,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            source: FeatureKind::Backbone,
            input_size: [96, 56],
            blocks: 2,
            npy_dir: None,
            glimpse: 0.0,
            goal: GoalConfig::default(),
        }
    }
}

/// Optimiser settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// Schedule after warm-up.
    pub schedule: LrSchedule,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// Weight decay of every module but the denoiser (the denoiser gets 0, as official).
    pub weight_decay: f64,
    /// Clips per batch.
    pub batch_size: usize,
    /// Passes over the training clips.
    pub epochs: usize,
    /// Decay of the parameters' exponential moving average (`crate::ema`); 0 = off (official).
    /// With it, validation and `best.safetensors` use the averaged weights.
    pub ema_decay: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            schedule: LrSchedule::Cosine,
            warmup_steps: 0,
            weight_decay: 0.01,
            batch_size: 64,
            epochs: 800,
            ema_decay: 0.0,
        }
    }
}

/// Sampling settings for validation, evaluation and prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingConfig {
    /// Stride through the 1000 timesteps (333: t = 999, 666, 333, 0); `None` = the preset's.
    pub gap: Option<usize>,
    /// `ddpm` (official skipped-step ancestral) or `ddim`.
    pub kind: Option<String>,
    /// DDIM η.
    pub eta: f64,
    /// CDC rounding between steps; `None` = the preset's.
    pub cdc: Option<bool>,
    /// Samples per clip at evaluation.
    pub samples: usize,
    /// Scale of the sampler's Gaussian draws (1: the learned distribution, as official).
    pub temperature: f64,
    /// Train the denoiser only at the timesteps this sampler visits (gap 333: t = 999, 666,
    /// 333, 0) instead of all 1000 (official); the loss-aware sampler then weighs those.
    pub train_on_grid: bool,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            gap: None,
            kind: None,
            eta: 0.0,
            cdc: None,
            samples: 10,
            temperature: 1.0,
            train_on_grid: false,
        }
    }
}

/// Run cadence and data shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Write `last.safetensors` every N epochs (and at the end).
    pub checkpoint_every: usize,
    /// Validate every N epochs (0: never); the best checkpoint by validation ADE is kept.
    pub validate_every: usize,
    /// Padded clip length L (EgoPAT3D-DT 40, H2O-PT 64, EK 14).
    pub max_len: usize,
    /// Homography units fed to MotionEncoder.
    pub motion_units: MotionUnits,
    /// Stop when a loss exceeds this multiple of the first epoch's mean loss.
    pub divergence_factor: f64,
    /// Hold future homographies at the last observed one in training too, as evaluation does
    /// (false = the official loaders: real future egomotion in training, held only at test).
    pub hold_future_motion_in_training: bool,
    /// Where waypoint coordinates are measured from (homographies are left as they are).
    pub origin: Origin,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            checkpoint_every: 1,
            validate_every: 1,
            max_len: 40,
            motion_units: MotionUnits::Normalised,
            divergence_factor: 1e3,
            hold_future_motion_in_training: false,
            origin: Origin::CanvasCentre,
        }
    }
}

/// Training-time augmentation (`augment.rs`): off by default, as official.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Mirror half of the clips left ↔ right (frame, waypoints and homographies together).
    pub flip: bool,
    /// Shift each clip by up to this much of the frame size in x and y (uniform; 0 = off).
    pub shift: f64,
}

/// Seq2Seq baseline sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Seq2seqConfig {
    /// GRU hidden width.
    pub hidden: usize,
}

impl Default for Seq2seqConfig {
    fn default() -> Self {
        Self { hidden: 128 }
    }
}

/// The whole experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Method trained.
    pub method: Method,
    /// Preset name the model, sampler and losses start from.
    pub preset: String,
    /// Seed of initialisation, shuffling, timesteps and noise.
    pub seed: u64,
    /// The network.
    pub model: ModelConfig,
    /// Loss weights.
    pub losses: LossWeights,
    /// Features.
    pub features: FeatureConfig,
    /// Optimiser.
    pub optim: OptimConfig,
    /// Sampler.
    pub sampling: SamplingConfig,
    /// Cadence.
    pub run: RunConfig,
    /// Seq2Seq sizes (method = seq2seq).
    pub seq2seq: Seq2seqConfig,
    /// Training-time augmentation.
    #[serde(default)]
    pub augment: AugmentConfig,
}

const TOP_KEYS: &[&str] = &[
    "method", "preset", "seed", "model", "losses", "features", "optim", "sampling", "run", "seq2seq",
    "augment",
];

impl TrainConfig {
    /// The configuration a preset implies, with no overrides.
    pub fn from_preset(name: &str) -> Option<Self> {
        let Preset { model, losses, .. } = Preset::get(name.parse::<PresetName>().ok()?);
        Some(Self {
            method: Method::Madiff,
            preset: name.to_string(),
            seed: 1,
            model,
            losses,
            features: FeatureConfig::default(),
            optim: OptimConfig::default(),
            sampling: SamplingConfig::default(),
            run: RunConfig::default(),
            seq2seq: Seq2seqConfig::default(),
            augment: AugmentConfig::default(),
        })
    }

    /// Parses TOML text; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        Self::from_toml_layers(&[text], path)
    }

    /// Parses several TOML texts, each overriding the ones before it key by key (a base
    /// experiment and an ablation's changes).
    pub fn from_toml_layers(layers: &[&str], path: &Path) -> Result<Self> {
        let mut table = toml::Table::new();
        for text in layers {
            let layer: toml::Table =
                toml::from_str(text).map_err(|e| TrainError::config(path, "toml", e.to_string()))?;
            merge_tables(&mut table, layer);
        }
        for key in table.keys() {
            if !TOP_KEYS.contains(&key.as_str()) {
                return Err(TrainError::config(
                    path,
                    key,
                    format!("unknown key (known: {})", TOP_KEYS.join(", ")),
                ));
            }
        }
        let preset = match table.get("preset") {
            None => "small".to_string(),
            Some(toml::Value::String(s)) => s.clone(),
            Some(_) => return Err(TrainError::config(path, "preset", "must be a string")),
        };
        let base = Self::from_preset(&preset).ok_or_else(|| {
            TrainError::config(path, "preset", format!("unknown preset `{preset}` (official, paper, small)"))
        })?;
        // Overlay the file on the preset, section by section, so partial tables work.
        let mut merged =
            serde_json::to_value(&base).map_err(|e| TrainError::config(path, "<preset>", e.to_string()))?;
        let overlay =
            serde_json::to_value(&table).map_err(|e| TrainError::config(path, "toml", e.to_string()))?;
        merge(&mut merged, &overlay);
        let cfg: Self = serde_path(merged, path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Reads a TOML file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Checks value ranges, naming the field.
    pub fn validate(&self, path: &Path) -> Result<()> {
        self.model.validate().map_err(|m| TrainError::config(path, "model", m))?;
        let checks: [(&str, bool, &str); 9] = [
            ("optim.lr", self.optim.lr > 0.0 && self.optim.lr.is_finite(), "must be positive"),
            ("optim.batch_size", self.optim.batch_size > 0, "must be at least 1"),
            ("optim.epochs", self.optim.epochs > 0, "must be at least 1"),
            ("run.max_len", self.run.max_len >= 2, "must be at least 2"),
            ("run.max_len", self.run.max_len <= self.model.max_positions, "exceeds model.max_positions"),
            ("sampling.samples", self.sampling.samples > 0, "must be at least 1"),
            (
                "sampling.temperature",
                self.sampling.temperature >= 0.0 && self.sampling.temperature.is_finite(),
                "must be finite and not negative",
            ),
            ("features.blocks", self.features.blocks <= 8, "at most 8 residual blocks"),
            (
                "features.glimpse",
                self.features.glimpse.is_finite() && (0.0..=1.0).contains(&self.features.glimpse),
                "expected 0 (the whole frame) or a fraction of the frame in (0, 1]",
            ),
        ];
        for (field, ok, msg) in checks {
            if !ok {
                return Err(TrainError::config(path, field, msg));
            }
        }
        if let Some(kind) = &self.sampling.kind {
            kind.parse::<SamplerKind>().map_err(|e| TrainError::config(path, "sampling.kind", e))?;
        }
        if self.features.source == FeatureKind::Backbone
            && (self.model.glip_h != 7 || self.model.glip_w != 12)
        {
            return Err(TrainError::config(
                path,
                "model.glip_h",
                "the backbone makes C×7×12 maps: set glip_h = 7, glip_w = 12",
            ));
        }
        if self.run.origin == Origin::LastObserved && self.sample_options((1, 1)).cdc.is_some() {
            return Err(TrainError::config(
                path,
                "run.origin",
                "CDC rounds canvas-centred waypoints to the pixel grid: use origin = \"canvas_centre\" or sampling.cdc = false",
            ));
        }
        let shift = self.augment.shift;
        if !(shift.is_finite() && (0.0..0.5).contains(&shift)) {
            return Err(TrainError::config(
                path,
                "augment.shift",
                format!("{shift}: expected 0 ≤ shift < 0.5"),
            ));
        }
        if (self.augment.flip || shift > 0.0) && self.features.source == FeatureKind::Npy {
            return Err(TrainError::config(
                path,
                "augment",
                "precomputed .npy features cannot be mirrored or shifted with the clip: use source = backbone or none",
            ));
        }
        if (self.augment.flip || shift > 0.0) && self.features.glimpse > 0.0 {
            return Err(TrainError::config(
                path,
                "augment",
                "a hand-centred glimpse (features.glimpse) is not mirrored or shifted with the clip: set features.glimpse = 0 or turn augmentation off",
            ));
        }
        let goal = &self.features.goal;
        if goal.enabled {
            goal.validate().map_err(|(field, msg)| TrainError::config(path, field, msg))?;
            let [w, h] = self.features.input_size;
            let why = if self.features.source != FeatureKind::Backbone {
                Some("the goal detector looks at the backbone's frame: set features.source = \"backbone\"")
            } else if self.features.glimpse > 0.0 {
                Some("the goal detector needs the whole frame: set features.glimpse = 0")
            } else if w % 2 != 0 || h % 2 != 0 {
                Some("the goal detector needs an even features.input_size")
            } else if self.model.glip_channels <= 2 * crate::features::WHERE_HEADS + GOAL_CHANNELS {
                Some("model.glip_channels must exceed 13 (8 soft-argmax and 5 goal channels)")
            } else {
                None
            };
            if let Some(msg) = why {
                return Err(TrainError::config(path, "features.goal.enabled", msg));
            }
        }
        let [w, h] = self.features.input_size;
        if self.features.source == FeatureKind::Backbone && (w % 12 != 0 || h % 7 != 0) {
            return Err(TrainError::config(
                path,
                "features.input_size",
                format!("[{w}, {h}]: width must be a multiple of 12 and height of 7 (one patch per cell)"),
            ));
        }
        Ok(())
    }

    /// The preset's sampler options.
    fn preset_sampling(&self) -> SampleOptions {
        self.preset
            .parse::<PresetName>()
            .map_or_else(|_| SampleOptions::official(), |p| Preset::get(p).sampling)
    }

    /// The sampler's stride through the timesteps: `[sampling] gap`, else the preset's.
    pub fn sampling_gap(&self) -> usize {
        self.sampling.gap.unwrap_or_else(|| self.preset_sampling().gap)
    }

    /// The sampler options this run evaluates with: the preset's, overridden by `[sampling]`.
    /// CDC rounds to the pixel grid of frames of `frame_size`.
    pub fn sample_options(&self, frame_size: (u32, u32)) -> SampleOptions {
        let base = self.preset_sampling();
        let kind =
            self.sampling.kind.as_deref().and_then(|k| k.parse::<SamplerKind>().ok()).unwrap_or(base.kind);
        let cdc_on = self.sampling.cdc.unwrap_or(base.cdc.is_some());
        let cdc = cdc_on.then_some(CdcGrid {
            width: frame_size.0 as f32,
            height: frame_size.1 as f32,
            scale: 1.0,
            offset: 0.5,
        });
        let (eta, temperature) = (self.sampling.eta, self.sampling.temperature);
        SampleOptions { gap: self.sampling_gap(), kind, eta, cdc, temperature }
    }
}

/// Recursively overlays TOML table `b` on `a`.
fn merge_tables(a: &mut toml::Table, b: toml::Table) {
    for (k, v) in b {
        match (a.get_mut(&k), v) {
            (Some(toml::Value::Table(at)), toml::Value::Table(bt)) => merge_tables(at, bt),
            (_, v) => {
                a.insert(k, v);
            }
        }
    }
}

/// Recursively overlays `b` on `a` (objects merge key by key; anything else replaces).
fn merge(a: &mut serde_json::Value, b: &serde_json::Value) {
    match (a, b) {
        (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
            for (k, v) in b {
                match a.get_mut(k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        a.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (a, b) => *a = b.clone(),
    }
}

/// Deserialises the merged value, turning serde's message into a dotted field name.
fn serde_path(v: serde_json::Value, path: &Path) -> Result<TrainConfig> {
    // Check each section separately so the error names its section.
    if let serde_json::Value::Object(map) = &v {
        for (section, value) in map {
            let res: std::result::Result<(), serde_json::Error> = match section.as_str() {
                "model" => serde_json::from_value::<ModelConfig>(value.clone()).map(|_| ()),
                "losses" => serde_json::from_value::<LossWeights>(value.clone()).map(|_| ()),
                "features" => serde_json::from_value::<FeatureConfig>(value.clone()).map(|_| ()),
                "optim" => serde_json::from_value::<OptimConfig>(value.clone()).map(|_| ()),
                "sampling" => serde_json::from_value::<SamplingConfig>(value.clone()).map(|_| ()),
                "run" => serde_json::from_value::<RunConfig>(value.clone()).map(|_| ()),
                "seq2seq" => serde_json::from_value::<Seq2seqConfig>(value.clone()).map(|_| ()),
                "augment" => serde_json::from_value::<AugmentConfig>(value.clone()).map(|_| ()),
                "method" => serde_json::from_value::<Method>(value.clone()).map(|_| ()),
                _ => Ok(()),
            };
            res.map_err(|e| TrainError::config(path, section.as_str(), e.to_string()))?;
        }
    }
    serde_json::from_value(v).map_err(|e| TrainError::config(path, "<config>", e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_last_observed_origin_is_refused_with_cdc() {
        let cfg = TrainConfig::from_toml("[run]\norigin = \"last_observed\"\n", Path::new("o.toml")).unwrap();
        assert_eq!(cfg.run.origin, Origin::LastObserved);
        assert_eq!(TrainConfig::from_toml("", Path::new("o.toml")).unwrap().run.origin, Origin::CanvasCentre);
        let e = TrainConfig::from_toml(
            "preset = \"paper\"\n[run]\norigin = \"last_observed\"\n[features]\nsource = \"none\"\n[model]\nuse_visual = false\n",
            Path::new("o.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("run.origin") && e.contains("o.toml"), "{e}");
    }

    #[test]
    fn augmentation_is_checked_and_named() {
        let cfg =
            TrainConfig::from_toml("[augment]\nflip = true\nshift = 0.1\n", Path::new("a.toml")).unwrap();
        assert!(cfg.augment.flip && cfg.augment.shift == 0.1);
        assert_eq!(
            TrainConfig::from_toml("", Path::new("a.toml")).unwrap().augment,
            AugmentConfig::default()
        );
        for (text, field) in [
            ("[augment]\nshift = 0.6\n", "augment.shift"),
            ("[augment]\nmirror = true\n", "augment"),
            ("[augment]\nflip = true\n[features]\nsource = \"npy\"\n", "augment"),
            ("[augment]\nshift = 0.1\n[features]\nglimpse = 0.5\n", "augment"),
            ("[features]\nglimpse = 1.5\n", "features.glimpse"),
            ("[features]\nsource = \"none\"\n[features.goal]\nenabled = true\n", "features.goal.enabled"),
            ("[features]\nglimpse = 0.5\n[features.goal]\nenabled = true\n", "features.goal.enabled"),
            ("[features.goal]\nenabled = true\nwidth = 0\n", "features.goal.width"),
            ("[features.goal]\nenabled = true\nwhat = 1\n", "what"),
        ] {
            let e = TrainConfig::from_toml(text, Path::new("a.toml")).unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("a.toml"), "{text}: {e}");
        }
    }

    #[test]
    fn partial_tables_override_the_preset() {
        let cfg = TrainConfig::from_toml(
            "preset = \"small\"\nseed = 7\n[model]\nhidden = 48\n[optim]\nlr = 0.002\n[features]\nsource = \"none\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(cfg.seed, 7);
        assert_eq!(cfg.model.hidden, 48);
        assert_eq!(cfg.model.n_layers, ModelConfig::small().n_layers);
        assert_eq!(cfg.optim.lr, 0.002);
        assert_eq!(cfg.optim.batch_size, OptimConfig::default().batch_size);
    }

    #[test]
    fn layers_override_in_order() {
        let cfg = TrainConfig::from_toml_layers(
            &["[model]\nhidden = 48\nn_layers = 3\n", "[model]\nmotion_fusion = \"sum\"\n"],
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!((cfg.model.hidden, cfg.model.n_layers), (48, 3));
        assert_eq!(cfg.model.motion_fusion, madiff_model::MotionFusion::Sum);
    }

    #[test]
    fn unknown_keys_name_the_field() {
        let e = TrainConfig::from_toml("[optim]\nlearning_rate = 1.0\n", Path::new("a.toml")).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("a.toml") && s.contains("optim") && s.contains("learning_rate"), "{s}");
        let e = TrainConfig::from_toml("colour = 1\n", Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains("colour"), "{e}");
        let e = TrainConfig::from_toml("[model]\nhiden = 3\n", Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains("model") && e.contains("hiden"), "{e}");
    }

    #[test]
    fn bad_values_are_rejected() {
        let e = TrainConfig::from_toml("[optim]\nlr = -1.0\n", Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains("optim.lr"), "{e}");
        let e = TrainConfig::from_toml("preset = \"huge\"\n", Path::new("a.toml")).unwrap_err().to_string();
        assert!(e.contains("preset"), "{e}");
        let e = TrainConfig::from_toml("[sampling]\ntemperature = -0.5\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sampling.temperature"), "{e}");
    }

    #[test]
    fn official_preset_samples_with_gap_333_and_no_cdc() {
        let mut cfg = TrainConfig::from_preset("official").unwrap();
        cfg.features.source = FeatureKind::Npy;
        let o = cfg.sample_options((960, 540));
        assert_eq!(o.gap, 333);
        assert!(o.cdc.is_none());
        assert_eq!(o.temperature, 1.0);
        let p = TrainConfig::from_preset("paper").unwrap().sample_options((320, 180));
        assert_eq!(p.cdc.unwrap().width, 320.0);
    }
}

#[cfg(test)]
mod repo_configs {
    use super::*;

    /// Every experiment definition shipped in `configs/` parses and validates.
    #[test]
    fn shipped_configs_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for dir in ["ablations", "demo"] {
            for e in std::fs::read_dir(root.join(dir)).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "toml") {
                    TrainConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
                    n += 1;
                }
            }
        }
        assert!(n >= 16, "{n} configs");
    }
}
