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
//!
//! Plain data: every section is a serde type in its own file that checks its own values
//! ([`OptimConfig::validate`] …); the rules between sections are in
//! [`TrainConfig::validate`]. This module depends on no other part of the crate.

mod augment;
mod error;
mod features;
mod optim;
mod run;
mod sampling;

pub use augment::AugmentConfig;
pub use error::{ConfigError, FieldError};
pub use features::{FeatureConfig, FeatureKind, GoalConfig, GOAL_CHANNELS, WHERE_HEADS};
pub use madiff_model::diffusion::SamplerKind;
pub use optim::{LrSchedule, OptimConfig};
pub use run::{MotionUnits, Origin, RunConfig};
pub use sampling::SamplingConfig;

use error::check;
use madiff_model::diffusion::{CdcGrid, SampleOptions};
use madiff_model::losses::LossWeights;
use madiff_model::ModelConfig;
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

impl Method {
    /// The name reports use (`madiff`, `seq2seq`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Madiff => "madiff",
            Self::Seq2seq => "seq2seq",
        }
    }
}

/// The bundle of model sizes, sampler and loss weights a run starts from (`official`, `paper`
/// or `small`): madiff-model's presets by name.
pub use madiff_model::PresetName as Preset;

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

impl Seq2seqConfig {
    /// Checks the section's values; keys are relative to `[seq2seq]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.hidden > 0, "hidden", "must be at least 1")
    }
}

/// The whole experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Method trained.
    pub method: Method,
    /// Preset the model, sampler and losses start from.
    pub preset: Preset,
    /// Seed every random stream of the run is derived from (see `crate::seeds`).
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

/// The top-level keys of an experiment file.
const TOP_KEYS: &[&str] = &[
    "method", "preset", "seed", "model", "losses", "features", "optim", "sampling", "run", "seq2seq",
    "augment",
];

impl TrainConfig {
    /// The configuration a preset implies, with no overrides.
    pub fn from_preset(preset: Preset) -> Self {
        let madiff_model::Preset { model, losses, .. } = madiff_model::Preset::get(preset);
        Self {
            method: Method::Madiff,
            preset,
            seed: 1,
            model,
            losses,
            features: FeatureConfig::default(),
            optim: OptimConfig::default(),
            sampling: SamplingConfig::default(),
            run: RunConfig::default(),
            seq2seq: Seq2seqConfig::default(),
            augment: AugmentConfig::default(),
        }
    }

    /// Parses TOML text; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        Self::from_toml_layers(&[text], path)
    }

    /// Parses several TOML texts, each overriding the ones before it key by key (a base
    /// experiment and an ablation's changes).
    pub fn from_toml_layers(layers: &[&str], path: &Path) -> Result<Self, ConfigError> {
        let mut table = toml::Table::new();
        for text in layers {
            let layer: toml::Table = toml::from_str(text)
                .map_err(|e| ConfigError::caused_by(path, "toml", "not valid TOML", e))?;
            merge_tables(&mut table, rename_former_keys(layer));
        }
        let preset = match table.get("preset") {
            None => Preset::Small,
            Some(v) => {
                v.clone().try_into::<Preset>().map_err(|e| ConfigError::new(path, "preset", e.to_string()))?
            }
        };
        // Overlay the file on the preset, section by section, so partial tables work.
        let mut merged = serde_json::to_value(Self::from_preset(preset))
            .map_err(|e| ConfigError::caused_by(path, "<preset>", "cannot be represented", e))?;
        let overlay = serde_json::to_value(&table)
            .map_err(|e| ConfigError::caused_by(path, "toml", "cannot be represented", e))?;
        merge(&mut merged, &overlay);
        let cfg = sections(merged, path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Reads a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::caused_by(path, "<file>", "cannot be read", e))?;
        Self::from_toml(&text, path)
    }

    /// Checks every section, then the rules between sections; errors name `path` and the
    /// dotted key.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        self.validate_fields().map_err(|e| e.in_file(path))
    }

    fn validate_fields(&self) -> Result<(), FieldError> {
        self.model.validate().map_err(|m| FieldError::new("model", m))?;
        self.features.validate().map_err(|e| e.within("features"))?;
        self.optim.validate().map_err(|e| e.within("optim"))?;
        self.sampling.validate().map_err(|e| e.within("sampling"))?;
        self.run.validate().map_err(|e| e.within("run"))?;
        self.seq2seq.validate().map_err(|e| e.within("seq2seq"))?;
        self.augment.validate().map_err(|e| e.within("augment"))?;
        self.cross_checks()
    }

    /// The rules that join sections.
    fn cross_checks(&self) -> Result<(), FieldError> {
        let (features, model) = (&self.features, &self.model);
        let backbone = features.source == FeatureKind::Backbone;
        check(self.run.max_len <= model.max_positions, "run.max_len", "exceeds model.max_positions")?;
        check(
            !backbone || (model.visual_h == 7 && model.visual_w == 12),
            "model.visual_h",
            "the backbone makes C×7×12 maps: set visual_h = 7, visual_w = 12",
        )?;
        check(
            !(self.run.origin == Origin::LastObserved && self.sample_options((1, 1)).cdc.is_some()),
            "run.origin",
            "CDC rounds canvas-centred waypoints to the pixel grid: use origin = \"canvas_centre\" or sampling.cdc = false",
        )?;
        let augmenting = self.augment.enabled();
        check(
            !(augmenting && features.source == FeatureKind::Npy),
            "augment",
            "precomputed .npy features cannot be mirrored or shifted with the clip: use source = backbone or none",
        )?;
        check(
            !(augmenting && features.glimpse > 0.0),
            "augment",
            "a hand-centred glimpse (features.glimpse) is not mirrored or shifted with the clip: set features.glimpse = 0 or turn augmentation off",
        )?;
        let [w, h] = features.input_size;
        if features.goal.enabled {
            let field = "features.goal.enabled";
            let mobilenet = features.source == FeatureKind::MobilenetV2;
            check(
                backbone || mobilenet,
                field,
                "the goal detector looks at the feature source's frame: set features.source = \"backbone\" or \"mobilenet_v2\"",
            )?;
            check(
                features.glimpse == 0.0,
                field,
                "the goal detector needs the whole frame: set features.glimpse = 0",
            )?;
            let [gw, gh] = features.goal.frame([w, h]);
            check(
                gw > 0 && w % gw == 0 && gh > 0 && h % gh == 0 && w / gw == h / gh,
                "features.goal.input_size",
                format!("[{gw}, {gh}]: features.input_size [{w}, {h}] must be a whole multiple of it (the same in both sides)"),
            )?;
            check(
                gw % 2 == 0 && gh % 2 == 0,
                field,
                "the goal detector needs an even frame (features.input_size or features.goal.input_size)",
            )?;
            if backbone {
                check(
                    model.visual_channels > 2 * WHERE_HEADS + GOAL_CHANNELS,
                    field,
                    format!(
                        "model.visual_channels must exceed {} ({} soft-argmax and {GOAL_CHANNELS} goal channels)",
                        2 * WHERE_HEADS + GOAL_CHANNELS,
                        2 * WHERE_HEADS
                    ),
                )?;
            } else {
                check(
                    model.visual_channels > GOAL_CHANNELS,
                    field,
                    format!("model.visual_channels must exceed {GOAL_CHANNELS} (the goal channels)"),
                )?;
            }
        }
        check(
            !backbone || (w % 12 == 0 && h % 7 == 0),
            "features.input_size",
            format!("[{w}, {h}]: width must be a multiple of 12 and height of 7 (one patch per cell)"),
        )
    }

    /// The sampler's stride through the timesteps: `[sampling] gap`, else the preset's.
    pub fn sampling_gap(&self) -> usize {
        self.sampling.gap.unwrap_or_else(|| madiff_model::Preset::get(self.preset).sampling.gap)
    }

    /// The sampler options this run evaluates with: the preset's, overridden by `[sampling]`.
    /// CDC rounds to the pixel grid of frames of `frame_size`.
    pub fn sample_options(&self, frame_size: (u32, u32)) -> SampleOptions {
        let base = madiff_model::Preset::get(self.preset).sampling;
        let kind = self.sampling.kind.unwrap_or(base.kind);
        let cdc_on = self.sampling.cdc.unwrap_or(base.cdc.is_some());
        let cdc = cdc_on.then_some(CdcGrid {
            width: frame_size.0 as f32,
            height: frame_size.1 as f32,
            scale: 1.0,
            offset: 0.5,
        });
        SampleOptions {
            gap: self.sampling_gap(),
            kind,
            eta: self.sampling.eta,
            cdc,
            temperature: self.sampling.temperature,
        }
    }
}

/// The former names of `[model]` keys (the visual map's sizes were named after GLIP, the
/// official source), read as their current names. A file giving both names of one key keeps
/// both, so that reading it fails naming the duplicate.
const FORMER_MODEL_KEYS: &[(&str, &str)] =
    &[("glip_channels", "visual_channels"), ("glip_h", "visual_h"), ("glip_w", "visual_w")];

/// `layer` with the former `[model]` key names replaced by the current ones.
fn rename_former_keys(mut layer: toml::Table) -> toml::Table {
    if let Some(toml::Value::Table(model)) = layer.get_mut("model") {
        for (old, new) in FORMER_MODEL_KEYS {
            if !model.contains_key(*new) {
                if let Some(v) = model.remove(*old) {
                    model.insert(new.to_string(), v);
                }
            }
        }
    }
    layer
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

/// Deserialises the merged value section by section, so that an error names its section (and
/// an unknown top-level key names itself).
fn sections(v: serde_json::Value, path: &Path) -> Result<TrainConfig, ConfigError> {
    fn section<T: serde::de::DeserializeOwned>(v: &serde_json::Value) -> Result<(), String> {
        serde_json::from_value::<T>(v.clone()).map(|_| ()).map_err(|e| e.to_string())
    }
    if let serde_json::Value::Object(map) = &v {
        for (key, value) in map {
            let res = match key.as_str() {
                "method" => section::<Method>(value),
                "preset" => section::<Preset>(value),
                "seed" => section::<u64>(value),
                "model" => section::<ModelConfig>(value),
                "losses" => section::<LossWeights>(value),
                "features" => section::<FeatureConfig>(value),
                "optim" => section::<OptimConfig>(value),
                "sampling" => section::<SamplingConfig>(value),
                "run" => section::<RunConfig>(value),
                "seq2seq" => section::<Seq2seqConfig>(value),
                "augment" => section::<AugmentConfig>(value),
                _ => Err(format!("unknown key (known: {})", TOP_KEYS.join(", "))),
            };
            res.map_err(|msg| ConfigError::new(path, key.as_str(), msg))?;
        }
    }
    serde_json::from_value(v).map_err(|e| ConfigError::new(path, "<config>", e.to_string()))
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
            ("[features]\nfinetune_stages = 1\n", "features.finetune_stages"),
            ("[features]\nfinetune_stage = 1\n", "finetune_stage"),
            (
                "[features]\nsource = \"mobilenet_v2\"\ninput_size = [384, 224]\n[features.goal]\nenabled = true\ninput_size = [100, 56]\n",
                "features.goal.input_size",
            ),
            (
                "[model]\nvisual_channels = 5\n[features]\nsource = \"mobilenet_v2\"\ninput_size = [384, 224]\n[features.goal]\nenabled = true\n",
                "features.goal.enabled",
            ),
        ] {
            let e = TrainConfig::from_toml(text, Path::new("a.toml")).unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("a.toml"), "{text}: {e}");
        }
    }

    #[test]
    fn mobilenet_v2_takes_the_goal_detector_and_fine_tuning() {
        let cfg = TrainConfig::from_toml(
            "[features]\nsource = \"mobilenet_v2\"\ninput_size = [384, 224]\nfinetune_stages = 2\n[features.goal]\nenabled = true\ninput_size = [192, 112]\n",
            Path::new("m.toml"),
        )
        .unwrap();
        assert_eq!(cfg.features.finetune_stages, 2);
        assert_eq!(cfg.features.goal.frame([384, 224]), [192, 112]);
        assert_eq!(TrainConfig::from_toml("", Path::new("m.toml")).unwrap().features.finetune_stages, 0);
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
    fn the_former_visual_map_keys_still_read() {
        let cfg = TrainConfig::from_toml("[model]\nglip_channels = 24\n", Path::new("x.toml")).unwrap();
        assert_eq!(cfg.model.visual_channels, 24);
        let now = TrainConfig::from_toml("[model]\nvisual_channels = 24\n", Path::new("x.toml")).unwrap();
        assert_eq!(cfg, now);
        let both = "[model]\nglip_channels = 24\nvisual_channels = 12\n";
        let e = TrainConfig::from_toml(both, Path::new("x.toml")).unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("visual_channels"), "{e}");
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
    fn each_section_names_its_dotted_key_and_the_file() {
        for (text, field) in [
            ("[optim]\nema_decay = 1.5\n", "optim.ema_decay"),
            ("[optim]\nbatch_size = 0\n", "optim.batch_size"),
            ("[sampling]\ngap = 0\n", "sampling.gap"),
            ("[sampling]\neta = -1.0\n", "sampling.eta"),
            ("[run]\nmax_len = 1\n", "run.max_len"),
            ("[seq2seq]\nhidden = 0\n", "seq2seq.hidden"),
            ("[features]\nblocks = 9\n", "features.blocks"),
            ("[features]\ninput_size = [100, 56]\n", "features.input_size"),
            ("[features]\nsource = \"mobilenet_v2\"\ninput_size = [96, 56]\n", "features.input_size"),
            ("[sampling]\nkind = \"euler\"\n", "sampling"),
        ] {
            match TrainConfig::from_toml(text, Path::new("s.toml")).unwrap_err() {
                ConfigError { path, field: got, msg, .. } => {
                    assert_eq!((path.as_path(), got.as_str()), (Path::new("s.toml"), field), "{text}: {msg}");
                }
            }
        }
        let cfg =
            TrainConfig::from_toml("[sampling]\nkind = \"ddim\"\neta = 0.5\n", Path::new("s.toml")).unwrap();
        assert_eq!(cfg.sampling.kind, Some(SamplerKind::Ddim));
        let o = cfg.sample_options((1, 1));
        assert_eq!((o.kind, o.eta), (SamplerKind::Ddim, 0.5));
        assert_eq!(
            TrainConfig::from_toml("preset = \"paper\"\n", Path::new("s.toml")).unwrap().preset,
            Preset::Paper
        );
        assert!("ddpm".parse::<SamplerKind>().is_ok() && "x".parse::<SamplerKind>().is_err());
        // A TOML syntax error keeps the parser's error as its source.
        let e = TrainConfig::from_toml("[optim\n", Path::new("s.toml")).unwrap_err();
        assert_eq!(e.field, "toml");
        assert!(std::error::Error::source(&e).is_some());
    }

    #[test]
    fn official_preset_samples_with_gap_333_and_no_cdc() {
        let mut cfg = TrainConfig::from_preset(Preset::Official);
        cfg.features.source = FeatureKind::Npy;
        let o = cfg.sample_options((960, 540));
        assert_eq!(o.gap, 333);
        assert!(o.cdc.is_none());
        assert_eq!(o.temperature, 1.0);
        let p = TrainConfig::from_preset(Preset::Paper).sample_options((320, 180));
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
