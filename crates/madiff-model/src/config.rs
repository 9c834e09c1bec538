//! Model configuration: widths, depths, the MDSS variant and the ablation switches (denoiser
//! kind, egomotion fusion, visual input), with the `official`, `paper` and `small` sizes.

use serde::de::{DeserializeOwned, IntoDeserializer};
use serde::{Deserialize, Serialize};

/// Parses a unit variant of a serde enum from its serialised name, so names are spelled once (in
/// the serde attributes); the error lists the known names.
pub(crate) fn from_name<T: DeserializeOwned>(name: &str) -> Result<T, String> {
    let de: serde::de::value::StrDeserializer<'_, serde::de::value::Error> = name.into_deserializer();
    T::deserialize(de).map_err(|e| e.to_string())
}

/// Direction of the selective scan inside every Mamba mixer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScanDirection {
    /// Causal, past → future (MDSS as published and released).
    Forward,
    /// Forward plus a second, anti-causal branch with its own parameters (paper ablation v4).
    Bidirectional,
}

/// How the encoded egomotion μ enters the denoiser's Mamba blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionFusion {
    /// `u = concat(h[..H], μ)` before every block, Mamba width 2H (MDSS, Eq. mdss3).
    Concat,
    /// `h ← h + Mixer(RMSNorm(h + μ))`, Mamba width H (paper ablation v3).
    Sum,
    /// No egomotion at all: vanilla selective scan, Mamba width H (paper ablation v1).
    None,
    /// μ fused once into the denoiser's input latents, h0 = LN(P + x_t + e) + μ, then plain
    /// blocks of width H (paper ablation v2, "early feature merging" instead of MDSS guidance).
    ///
    /// The paper merges μ with the fusion module's output before the diffusion; here it is added
    /// to the latents as they enter the denoiser, so the diffusion target stays F and anchoring
    /// and CDC are unchanged. Either way μ enters once, before any block, not at every block.
    Early,
}

/// Which network denoises the latents (paper "Ablation Study on the Number of Mamba Blocks":
/// 0 (MLP) and 0 (trans) baselines in place of Mamba).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DenoiserKind {
    /// HOIMamba, the motion-aware Mamba denoiser (MADiff; official names and numerics).
    #[default]
    Mamba,
    /// Per-frame residual MLP blocks on [x_t, μ, time embedding], with an optional causal
    /// mean-pool temporal mixing ([`ModelConfig::mlp_temporal_mix`]).
    Mlp,
    /// Pre-norm Transformer in the Diff-IP2D style: self-attention over frames, cross-attention
    /// to the encoded homographies, feed-forward.
    Transformer,
}

/// Which slots' clean latents carry the encoded visual token g.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisualSlots {
    /// Every slot (official): each frame's own map, or one keyframe map held over every slot.
    #[default]
    All,
    /// The observed slots only: PreEncoder's visual half is zero on future and padding slots.
    Observed,
}

impl VisualSlots {
    /// Whether this is the official `All`.
    pub fn is_all(&self) -> bool {
        *self == VisualSlots::All
    }
}

/// Every size and switch of a MADiff network. Widths follow the official state-dict shapes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Latent width H (official 512). The Mamba width is 2H with `Concat` fusion.
    pub hidden: usize,
    /// Number of residual Mamba blocks (official 6).
    pub n_layers: usize,
    /// Mamba expansion factor: d_inner = expand · d_model.
    pub expand: usize,
    /// Depthwise causal convolution width.
    pub d_conv: usize,
    /// State size N of the selective scan.
    pub d_state: usize,
    /// Rank of the Δ projection; `None` means ceil(d_model / 16) as in the official code.
    #[serde(default)]
    pub dt_rank: Option<usize>,
    /// Channels of the visual feature map (GLIP: 256).
    #[serde(alias = "glip_channels")]
    pub visual_channels: usize,
    /// Height of the visual feature map (GLIP P7: 7).
    #[serde(alias = "glip_h")]
    pub visual_h: usize,
    /// Width of the visual feature map (GLIP P7: 12).
    #[serde(alias = "glip_w")]
    pub visual_w: usize,
    /// Hidden width of LocEncoder (official 256).
    pub loc_mid: usize,
    /// First hidden width of PostEncoder (official 256).
    pub post_h1: usize,
    /// Second hidden width of PostEncoder (official 64).
    pub post_h2: usize,
    /// Rows of the learned position table (official 1000).
    #[serde(default = "default_max_positions")]
    pub max_positions: usize,
    /// Scan direction (forward = MDSS).
    #[serde(default = "default_scan")]
    pub scan: ScanDirection,
    /// Egomotion fusion inside the denoiser.
    #[serde(default = "default_fusion")]
    pub motion_fusion: MotionFusion,
    /// Epsilon of the RMSNorm before each mixer.
    #[serde(default = "default_eps")]
    pub rms_eps: f64,
    /// Epsilon of the shared LayerNorm.
    #[serde(default = "default_eps")]
    pub ln_eps: f64,
    /// The denoiser network (Mamba = MADiff; MLP and Transformer are ablation baselines).
    #[serde(default)]
    pub denoiser: DenoiserKind,
    /// Whether visual features enter the latent. `false` is the trajectory-only ablation: no
    /// GLIPEncoder is built, `Batch::visual` is ignored and PreEncoder sees zeros in its visual
    /// half, so F = W_loc·p + b is a location-only fusion with unchanged parameter shapes.
    #[serde(default = "default_true")]
    pub use_visual: bool,
    /// Attention heads of the Transformer denoiser (must divide `hidden`); `None` means
    /// [`ModelConfig::attn_heads`]'s automatic choice (head width 64, at most 8 heads).
    #[serde(default)]
    pub attn_heads: Option<usize>,
    /// Feed-forward width of the MLP and Transformer denoisers, as a multiple of `hidden`.
    #[serde(default = "default_ff_mult")]
    pub ff_mult: usize,
    /// MLP denoiser only: add a causal temporal mixing (a linear map of the running mean of the
    /// previous frames) to every block; without it every frame is denoised on its own.
    #[serde(default = "default_true")]
    pub mlp_temporal_mix: bool,
    /// Whether the encoded visual token g also joins the egomotion μ that guides every block
    /// (μ + g), so the cue reaches the noised future slots directly. `false` (official): g enters
    /// only the clean latent f, so the future slots read it through the anchored past. Written
    /// to checkpoints only when on.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub visual_guidance: bool,
    /// Which slots' clean latents carry g (official: all). Written to checkpoints only when not
    /// the official `all`.
    #[serde(default, skip_serializing_if = "VisualSlots::is_all")]
    pub visual_slots: VisualSlots,
}

fn default_max_positions() -> usize {
    1000
}
fn default_scan() -> ScanDirection {
    ScanDirection::Forward
}
fn default_fusion() -> MotionFusion {
    MotionFusion::Concat
}
fn default_eps() -> f64 {
    1e-5
}
fn default_true() -> bool {
    true
}
fn default_ff_mult() -> usize {
    4
}

impl ModelConfig {
    /// The released configuration (width 2H = 1024, expand 2, d_conv 4, d_state 16, 6 blocks).
    pub fn official() -> Self {
        Self {
            hidden: 512,
            n_layers: 6,
            expand: 2,
            d_conv: 4,
            d_state: 16,
            dt_rank: None,
            visual_channels: 256,
            visual_h: 7,
            visual_w: 12,
            loc_mid: 256,
            post_h1: 256,
            post_h2: 64,
            max_positions: 1000,
            scan: ScanDirection::Forward,
            motion_fusion: MotionFusion::Concat,
            rms_eps: 1e-5,
            ln_eps: 1e-5,
            denoiser: DenoiserKind::Mamba,
            use_visual: true,
            attn_heads: None,
            ff_mult: default_ff_mult(),
            mlp_temporal_mix: true,
            visual_guidance: false,
            visual_slots: VisualSlots::All,
        }
    }

    /// The paper's stated configuration (expand 1, d_conv 2, d_state 16, 6 blocks).
    pub fn paper() -> Self {
        Self { expand: 1, d_conv: 2, ..Self::official() }
    }

    /// A small configuration for tests and the embedded demo (same structure, tiny widths).
    pub fn small() -> Self {
        Self {
            hidden: 32,
            n_layers: 2,
            visual_channels: 8,
            loc_mid: 16,
            post_h1: 16,
            post_h2: 8,
            ..Self::official()
        }
    }

    /// Width of each Mamba block's input (2H with concatenated motion, else H).
    pub fn d_model(&self) -> usize {
        match self.motion_fusion {
            MotionFusion::Concat => 2 * self.hidden,
            MotionFusion::Sum | MotionFusion::None | MotionFusion::Early => self.hidden,
        }
    }

    /// Whether the network has a MotionEncoder (every fusion but `None`).
    pub fn uses_motion(&self) -> bool {
        self.motion_fusion != MotionFusion::None
    }

    /// Heads of the Transformer denoiser: the configured number, else the largest divisor of
    /// `hidden` not above min(8, hidden/64) (Vaswani et al.'s head width 64; at least 1).
    pub fn attn_heads(&self) -> usize {
        self.attn_heads.unwrap_or_else(|| {
            let most = (self.hidden / 64).clamp(1, 8);
            (1..=most).rev().find(|h| self.hidden % h == 0).unwrap_or(1)
        })
    }

    /// Inner width of the mixer: expand · d_model.
    pub fn d_inner(&self) -> usize {
        self.expand * self.d_model()
    }

    /// Rank of the Δ projection (official `auto`: ceil(d_model / 16)).
    pub fn dt_rank(&self) -> usize {
        self.dt_rank.unwrap_or_else(|| self.d_model().div_ceil(16))
    }

    /// Spatial cells of the visual feature map (7·12 = 84 for GLIP P7).
    pub fn visual_cells(&self) -> usize {
        self.visual_h * self.visual_w
    }

    /// Checks that every size is usable, naming the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("hidden", self.hidden),
            ("n_layers", self.n_layers),
            ("expand", self.expand),
            ("d_conv", self.d_conv),
            ("d_state", self.d_state),
            ("visual_channels", self.visual_channels),
            ("visual_h", self.visual_h),
            ("visual_w", self.visual_w),
            ("loc_mid", self.loc_mid),
            ("post_h1", self.post_h1),
            ("post_h2", self.post_h2),
            ("max_positions", self.max_positions),
            ("dt_rank", self.dt_rank()),
            ("attn_heads", self.attn_heads()),
            ("ff_mult", self.ff_mult),
        ];
        for (name, v) in fields {
            if v == 0 {
                return Err(format!("model config field `{name}` must be positive"));
            }
        }
        if !(self.rms_eps > 0.0 && self.ln_eps > 0.0) {
            return Err("model config fields `rms_eps` and `ln_eps` must be positive".into());
        }
        if self.denoiser == DenoiserKind::Transformer && self.hidden % self.attn_heads() != 0 {
            return Err(format!(
                "model config field `attn_heads` ({}) must divide `hidden` ({})",
                self.attn_heads(),
                self.hidden
            ));
        }
        if self.visual_guidance && !(self.use_visual && self.uses_motion()) {
            return Err("model config field `visual_guidance` needs `use_visual = true` and a \
                `motion_fusion` other than `none` (g joins the egomotion μ)"
                .into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_sizes_match_the_state_dict() {
        let c = ModelConfig::official();
        assert_eq!(c.d_model(), 1024);
        assert_eq!(c.d_inner(), 2048);
        assert_eq!(c.dt_rank(), 64);
        assert_eq!(c.visual_cells(), 84);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let mut v = serde_json::to_value(ModelConfig::small()).unwrap();
        v["hiden"] = 3.into();
        let err = serde_json::from_value::<ModelConfig>(v).unwrap_err().to_string();
        assert!(err.contains("hiden"), "{err}");
    }

    #[test]
    fn configs_without_the_ablation_fields_read_as_the_default_model() {
        let mut v = serde_json::to_value(ModelConfig::small()).unwrap();
        let obj = v.as_object_mut().unwrap();
        // The structure options off by default are not written at all, so a checkpoint of the
        // official structure reads in versions that predate them.
        assert!(obj.get("visual_guidance").is_none() && obj.get("visual_slots").is_none());
        for k in ["denoiser", "use_visual", "attn_heads", "ff_mult", "mlp_temporal_mix"] {
            assert!(obj.remove(k).is_some(), "{k} is serialised");
        }
        assert_eq!(serde_json::from_value::<ModelConfig>(v).unwrap(), ModelConfig::small());
    }

    #[test]
    fn ablation_switches_parse_by_name() {
        let mut v = serde_json::to_value(ModelConfig::small()).unwrap();
        v["denoiser"] = "transformer".into();
        v["motion_fusion"] = "early".into();
        v["use_visual"] = false.into();
        let c: ModelConfig = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(
            (c.denoiser, c.motion_fusion, c.use_visual),
            (DenoiserKind::Transformer, MotionFusion::Early, false)
        );
        assert_eq!(c.d_model(), c.hidden);
        v["denoiser"] = "rnn".into();
        assert!(serde_json::from_value::<ModelConfig>(v).is_err());
    }

    #[test]
    fn visual_guidance_needs_the_cue_and_the_egomotion() {
        let c = ModelConfig { visual_guidance: true, ..ModelConfig::small() };
        assert!(c.validate().is_ok());
        for bad in [
            ModelConfig { use_visual: false, ..c.clone() },
            ModelConfig { motion_fusion: MotionFusion::None, ..c.clone() },
        ] {
            assert!(bad.validate().unwrap_err().contains("visual_guidance"));
        }
        let written = serde_json::to_value(&c).unwrap();
        assert_eq!(written["visual_guidance"], true);
        assert_eq!(serde_json::from_value::<ModelConfig>(written).unwrap(), c);
        let mut v = serde_json::to_value(ModelConfig::small()).unwrap();
        v["visual_slots"] = "observed".into();
        let c: ModelConfig = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(c.visual_slots, VisualSlots::Observed);
        v["visual_slots"] = "future".into();
        assert!(serde_json::from_value::<ModelConfig>(v).is_err());
    }

    #[test]
    fn heads_must_divide_the_width_of_a_transformer() {
        let c =
            ModelConfig { denoiser: DenoiserKind::Transformer, attn_heads: Some(5), ..ModelConfig::small() };
        assert!(c.validate().unwrap_err().contains("attn_heads"));
        assert_eq!(ModelConfig::official().attn_heads(), 8);
        assert_eq!(ModelConfig::small().attn_heads(), 1);
        assert_eq!(ModelConfig { hidden: 192, ..ModelConfig::small() }.attn_heads(), 3);
        assert_eq!(ModelConfig { hidden: 320, ..ModelConfig::small() }.attn_heads(), 5);
        // Irrelevant to the Mamba denoiser.
        assert!(ModelConfig { attn_heads: Some(5), ..ModelConfig::small() }.validate().is_ok());
    }

    #[test]
    fn paper_preset_differs_only_in_mixer() {
        let p = ModelConfig::paper();
        assert_eq!((p.expand, p.d_conv, p.d_state, p.n_layers), (1, 2, 16, 6));
        assert_eq!(p.d_inner(), 1024);
    }
}
