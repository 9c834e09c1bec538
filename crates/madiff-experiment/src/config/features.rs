//! `[features]` and `[features.goal]`: where the visual maps come from, and the goal detector.

use super::error::{check, FieldError};
use serde::{Deserialize, Serialize};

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
    /// torchvision's ImageNet MobileNetV2, frozen, on the last observed frame at 384×224: its
    /// stride-32 (1280×7×12) or stride-16 (96×14×24, pooled to 7×12) map, computed once per
    /// clip, brought to `visual_channels` by a trained 1×1 projection.
    /// With `finetune_stages = n`, its last n stages (and the head for the stride-32 map) train
    /// with the model instead, on the frozen start's map computed once per clip.
    /// With `[features.goal]`, the goal detector's answer fills the map's last
    /// [`GOAL_CHANNELS`] channels (the projection makes the others).
    MobilenetV2,
    /// MediaPipe's palm detector (ONNX), frozen, on the last observed frame at 384×224: its
    /// hand-aware 256×12×12 map resampled over the frame's rows to 256×7×12, computed once per
    /// clip (a 1×1 projection where `visual_channels` is not 256).
    Handfeat,
    /// A user's ONNX model (`[features.onnx]`: file, image input, layout, normalisation, tap,
    /// optional text prompt), frozen, on the last observed frame at `input_size`: its tapped map
    /// average-pooled to C×7×12, computed once per clip, brought to `visual_channels` by a trained
    /// 1×1 projection.
    Onnx,
}

/// Spatial soft-argmax heads of the backbone: each contributes the expected (x, y) of its
/// attention over the 84 cells as two channels of the map.
pub const WHERE_HEADS: usize = 4;

/// Channels the goal detector's answer takes in the map (backbone or mobilenet_v2): the located goal in the
/// trajectory's coordinates (x, y), in the frame's centred coordinates (x, y), and its
/// confidence.
pub const GOAL_CHANNELS: usize = 5;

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
    /// The goal detector next to the backbone or mobilenet_v2 (`[features.goal]`, off by default).
    pub goal: GoalConfig,
    /// With `mobilenet_v2`: which map, `stride32` or `stride16`.
    pub tap: madiff_vision::backbones::Tap,
    /// With `mobilenet_v2`: the weight file (default: `.assets/mobilenet/mobilenet_v2-b0353104.pth`
    /// from `scripts/setup-assets.sh`, found like every asset); with `handfeat`: the palm model
    /// (default: the installed `palm_detection_full.onnx`).
    pub weights: Option<String>,
    /// With `onnx`: the model and how to run it (`[features.onnx]`).
    pub onnx: Option<madiff_vision::backbones::onnx_map::OnnxMapSpec>,
    /// With `mobilenet_v2`: how many of its last stages of inverted residual blocks (before the
    /// tap; the stride-32 tap's 1×1 head with them) train with the model, batch norms folded
    /// and frozen (0: the whole network frozen).
    pub finetune_stages: usize,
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
            tap: madiff_vision::backbones::Tap::Stride32,
            weights: None,
            onnx: None,
            finetune_stages: 0,
        }
    }
}

impl FeatureConfig {
    /// Checks the section's values (and `[features.goal]` when the detector is on); keys are
    /// relative to `[features]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.blocks <= 8, "blocks", "at most 8 residual blocks")?;
        check(
            self.glimpse.is_finite() && (0.0..=1.0).contains(&self.glimpse),
            "glimpse",
            "expected 0 (the whole frame) or a fraction of the frame in (0, 1]",
        )?;
        let [w, h] = self.input_size;
        check(w > 0 && h > 0, "input_size", format!("[{w}, {h}]: both sides must be positive"))?;
        if self.source == FeatureKind::MobilenetV2 {
            check(
                self.input_size == [384, 224],
                "input_size",
                format!(
                    "[{w}, {h}]: mobilenet_v2 takes [384, 224] (its stride-32 map is then GLIP's 7×12 grid)"
                ),
            )?;
        }
        if self.finetune_stages > 0 {
            check(
                self.source == FeatureKind::MobilenetV2,
                "finetune_stages",
                format!(
                    "{}: fine-tuning applies to mobilenet_v2 only: set source = \"mobilenet_v2\" or finetune_stages = 0",
                    self.finetune_stages
                ),
            )?;
            let stages = madiff_vision::backbones::MobileNetV2::stages(self.tap);
            check(
                self.finetune_stages <= stages,
                "finetune_stages",
                format!(
                    "{}: mobilenet_v2 has {stages} stages before the {} tap (0 to {stages})",
                    self.finetune_stages,
                    tap_name(self.tap)
                ),
            )?;
        }
        if self.source == FeatureKind::Handfeat {
            check(
                self.input_size == [384, 224],
                "input_size",
                format!(
                    "[{w}, {h}]: handfeat takes [384, 224] (letterboxed, its rows fill 7 of the map's 12)"
                ),
            )?;
        }
        if self.source == FeatureKind::Onnx {
            let spec = self.onnx.as_ref();
            check(
                spec.is_some(),
                "onnx",
                "source = \"onnx\" needs a [features.onnx] section (model, tap, channels)",
            )?;
            if let Some(Err((field, message))) = spec.map(|s| s.check()) {
                check(false, &format!("onnx.{field}"), message)?;
            }
        }
        if self.goal.enabled {
            self.goal.validate().map_err(|e| e.within("goal"))?;
        }
        Ok(())
    }
}

/// A tap's name in the config (`stride32`, `stride16`).
fn tap_name(tap: madiff_vision::backbones::Tap) -> &'static str {
    match tap {
        madiff_vision::backbones::Tap::Stride32 => "stride32",
        madiff_vision::backbones::Tap::Stride16 => "stride16",
    }
}

/// How the goal detector is built and trained (`[features.goal]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalConfig {
    /// Train and use the detector.
    pub enabled: bool,
    /// Take the detector's weights from this `goal.safetensors` (written by an earlier run with
    /// the same detector settings) instead of training it.
    pub weights: Option<String>,
    /// Channels of its convolutions.
    pub width: usize,
    /// 3×3 convolutions after the stride-2 stem.
    pub depth: usize,
    /// Training epochs over the training clips (each clip also seen mirrored).
    pub epochs: usize,
    /// AdamW learning rate (cosine decay to 0).
    pub lr: f64,
    /// Clips per step.
    pub batch_size: usize,
    /// σ of the Gaussian target, in cells of the half-resolution map.
    pub sigma: f64,
    /// Initialisations tried: each trains for `probe_epochs`, the one nearest the validation
    /// clips' goals then trains on (1: the run's own initialisation only).
    pub candidates: usize,
    /// Epochs each candidate trains before the choice (the first epochs of the full schedule).
    pub probe_epochs: usize,
    /// The detector's frame `[w, h]` (even): `features.input_size` divided by a whole factor,
    /// each pixel the mean of its block of the feature source's frame (unset: the feature
    /// source's frame as it is). Lets a detector trained on smaller frames (the demo's 192×112)
    /// serve mobilenet_v2's 384×224.
    pub input_size: Option<[usize; 2]>,
}

impl Default for GoalConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            weights: None,
            width: 16,
            depth: 3,
            epochs: 30,
            lr: 3e-3,
            batch_size: 16,
            sigma: 1.0,
            candidates: 1,
            probe_epochs: 3,
            input_size: None,
        }
    }
}

impl GoalConfig {
    /// Checks the numbers; keys are relative to `[features.goal]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(self.width > 0 && self.width <= 256, "width", format!("{}: must be in 1..=256", self.width))?;
        check(self.depth <= 8, "depth", format!("{}: must be in 0..=8", self.depth))?;
        check(self.batch_size > 0, "batch_size", "must be at least 1")?;
        check(self.lr.is_finite() && self.lr > 0.0, "lr", format!("{}: must be a positive number", self.lr))?;
        check(
            self.sigma.is_finite() && self.sigma > 0.0,
            "sigma",
            format!("{}: must be a positive number", self.sigma),
        )?;
        check(
            self.candidates > 0 && self.candidates <= 16,
            "candidates",
            format!("{}: must be in 1..=16", self.candidates),
        )?;
        check(
            self.candidates <= 1 || (self.probe_epochs > 0 && self.probe_epochs <= self.epochs),
            "probe_epochs",
            format!("{}: must be in 1..=epochs ({}) with several candidates", self.probe_epochs, self.epochs),
        )?;
        if let Some([w, h]) = self.input_size {
            check(
                w > 0 && h > 0 && w % 2 == 0 && h % 2 == 0,
                "input_size",
                format!("[{w}, {h}]: both sides must be even and positive"),
            )?;
        }
        Ok(())
    }

    /// The detector's frame for a feature source's frame of `frame` = `[w, h]`: `input_size`,
    /// else `frame`.
    pub fn frame(&self, frame: [usize; 2]) -> [usize; 2] {
        self.input_size.unwrap_or(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_goal_settings_name_their_key() {
        for (cfg, key) in [
            (GoalConfig { width: 0, ..GoalConfig::default() }, "width"),
            (GoalConfig { depth: 9, ..GoalConfig::default() }, "depth"),
            (GoalConfig { batch_size: 0, ..GoalConfig::default() }, "batch_size"),
            (GoalConfig { lr: f64::NAN, ..GoalConfig::default() }, "lr"),
            (GoalConfig { sigma: 0.0, ..GoalConfig::default() }, "sigma"),
            (GoalConfig { candidates: 0, ..GoalConfig::default() }, "candidates"),
            (GoalConfig { candidates: 2, probe_epochs: 31, ..GoalConfig::default() }, "probe_epochs"),
            (GoalConfig { candidates: 2, probe_epochs: 0, ..GoalConfig::default() }, "probe_epochs"),
            (GoalConfig { input_size: Some([97, 56]), ..GoalConfig::default() }, "input_size"),
        ] {
            assert_eq!(cfg.validate().unwrap_err().field, key);
            let features = FeatureConfig { goal: GoalConfig { enabled: true, ..cfg }, ..Default::default() };
            assert_eq!(features.validate().unwrap_err().field, format!("goal.{key}"));
        }
        assert!(GoalConfig::default().validate().is_ok());
    }

    #[test]
    fn finetune_stages_need_mobilenet_v2_and_at_most_its_stages() {
        let mobilenet = FeatureConfig {
            source: FeatureKind::MobilenetV2,
            input_size: [384, 224],
            finetune_stages: 7,
            ..Default::default()
        };
        assert!(mobilenet.validate().is_ok());
        let e = FeatureConfig { finetune_stages: 8, ..mobilenet.clone() }.validate().unwrap_err();
        assert_eq!(e.field, "finetune_stages");
        assert!(e.msg.contains("7 stages before the stride32 tap"), "{}", e.msg);
        let e = FeatureConfig { tap: madiff_vision::backbones::Tap::Stride16, ..mobilenet.clone() }
            .validate()
            .unwrap_err();
        assert!(e.msg.contains("5 stages before the stride16 tap"), "{}", e.msg);
        let e = FeatureConfig { finetune_stages: 1, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.field, "finetune_stages");
        assert!(e.msg.contains("mobilenet_v2 only"), "{}", e.msg);
    }
}
