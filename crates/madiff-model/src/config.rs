//! Model configuration: widths, depths and the MDSS variant, with the `official` and `paper` presets.

use serde::{Deserialize, Serialize};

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
    pub glip_channels: usize,
    /// Height of the visual feature map (GLIP P7: 7).
    pub glip_h: usize,
    /// Width of the visual feature map (GLIP P7: 12).
    pub glip_w: usize,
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
            glip_channels: 256,
            glip_h: 7,
            glip_w: 12,
            loc_mid: 256,
            post_h1: 256,
            post_h2: 64,
            max_positions: 1000,
            scan: ScanDirection::Forward,
            motion_fusion: MotionFusion::Concat,
            rms_eps: 1e-5,
            ln_eps: 1e-5,
        }
    }

    /// The paper's stated configuration (expand 1, d_conv 2, d_state 16, 6 blocks).
    pub fn paper() -> Self {
        Self { expand: 1, d_conv: 2, ..Self::official() }
    }

    /// A named network preset: `official`, `paper`, or `small` (tests and the demo).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "official" => Some(Self::official()),
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// A small configuration for tests and the embedded demo (same structure, tiny widths).
    pub fn small() -> Self {
        Self {
            hidden: 32,
            n_layers: 2,
            glip_channels: 8,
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
            MotionFusion::Sum | MotionFusion::None => self.hidden,
        }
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
    pub fn glip_cells(&self) -> usize {
        self.glip_h * self.glip_w
    }

    /// Checks that every size is usable, naming the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("hidden", self.hidden),
            ("n_layers", self.n_layers),
            ("expand", self.expand),
            ("d_conv", self.d_conv),
            ("d_state", self.d_state),
            ("glip_channels", self.glip_channels),
            ("glip_h", self.glip_h),
            ("glip_w", self.glip_w),
            ("loc_mid", self.loc_mid),
            ("post_h1", self.post_h1),
            ("post_h2", self.post_h2),
            ("max_positions", self.max_positions),
            ("dt_rank", self.dt_rank()),
        ];
        for (name, v) in fields {
            if v == 0 {
                return Err(format!("model config field `{name}` must be positive"));
            }
        }
        if !(self.rms_eps > 0.0 && self.ln_eps > 0.0) {
            return Err("model config fields `rms_eps` and `ln_eps` must be positive".into());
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
        assert_eq!(c.glip_cells(), 84);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let mut v = serde_json::to_value(ModelConfig::small()).unwrap();
        v["hiden"] = 3.into();
        let err = serde_json::from_value::<ModelConfig>(v).unwrap_err().to_string();
        assert!(err.contains("hiden"), "{err}");
    }

    #[test]
    fn paper_preset_differs_only_in_mixer() {
        let p = ModelConfig::paper();
        assert_eq!((p.expand, p.d_conv, p.d_state, p.n_layers), (1, 2, 16, 6));
        assert_eq!(p.d_inner(), 1024);
    }
}
