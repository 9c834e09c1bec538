//! The per-frame encoders and the decoder around the denoiser, as in the official code.

use crate::config::ModelConfig;
use crate::error::Result;
use crate::linear::Linear;
use crate::params::{Init, Scope};
use candle_core::Tensor;

/// GLIPEncoder: 1×1 conv C→H without bias, then a learned (h·w)→1 spatial pooling.
#[derive(Debug, Clone)]
pub struct GlipEncoder {
    conv: Tensor,
    pool: Tensor,
    channels: usize,
    cells: usize,
}

impl GlipEncoder {
    /// Creates `glip_encoder.conv1x1.weight` (H, C, 1, 1) and `glip_encoder.feat_embed.0.weight`.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let (c, h, cells) = (cfg.visual_channels, cfg.hidden, cfg.visual_cells());
        let conv = s.pp("conv1x1").param("weight", &[h, c, 1, 1], Init::Uniform(1.0 / (c as f32).sqrt()))?;
        let pool =
            s.pp("feat_embed.0").param("weight", &[1, cells], Init::Uniform(1.0 / (cells as f32).sqrt()))?;
        Ok(Self { conv, pool, channels: c, cells })
    }

    /// (B, L, C, h, w) feature maps → (B, L, H).
    ///
    /// Conv and pooling are both linear and per cell, so pooling first (C·84 → C) and then
    /// projecting (C → H) computes the same map with 84× fewer operations.
    pub fn forward(&self, visual: &Tensor) -> candle_core::Result<Tensor> {
        let dims = visual.dims();
        let (b, l) = (dims[0], dims[1]);
        let pooled = visual.reshape((b * l * self.channels, self.cells))?.matmul(&self.pool.t()?)?;
        let h = self.conv.dim(0)?;
        let w = self.conv.reshape((h, self.channels))?;
        pooled.reshape((b * l, self.channels))?.matmul(&w.t()?)?.reshape((b, l, h))
    }
}

/// LocEncoder: Linear 2→mid → GELU (erf) → Linear mid→H.
#[derive(Debug, Clone)]
pub struct LocEncoder {
    fc1: Linear,
    fc2: Linear,
}

impl LocEncoder {
    /// Creates `loc_encoder.fc1.*` and `loc_encoder.fc2.*`.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        Ok(Self {
            fc1: Linear::new(&s.pp("fc1"), 2, cfg.loc_mid, true)?,
            fc2: Linear::new(&s.pp("fc2"), cfg.loc_mid, cfg.hidden, true)?,
        })
    }

    /// (B, L, 2) centred waypoints → (B, L, H).
    pub fn forward(&self, traj: &Tensor) -> candle_core::Result<Tensor> {
        self.fc2.forward(&self.fc1.forward(traj)?.gelu_erf()?)
    }
}

/// PreEncoder (the fusion module): Linear 2H→H with bias over concat[visual, location].
#[derive(Debug, Clone)]
pub struct PreEncoder {
    lin: Linear,
}

impl PreEncoder {
    /// Creates `pre_encoder.feat_embed.0.*`.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        Ok(Self { lin: Linear::new(&s.pp("feat_embed.0"), 2 * cfg.hidden, cfg.hidden, true)? })
    }

    /// f = Linear(concat[g, p]): the clean diffusion latent x0 (B, L, H).
    pub fn forward(&self, visual: &Tensor, loc: &Tensor) -> candle_core::Result<Tensor> {
        self.lin.forward(&Tensor::cat(&[visual, loc], 2)?)
    }
}

/// MotionEncoder: Linear 9→H without bias over the row-major flattened homography.
#[derive(Debug, Clone)]
pub struct MotionEncoder {
    lin: Linear,
}

impl MotionEncoder {
    /// Creates `motion_encoder.feat_embed.0.weight`.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        Ok(Self { lin: Linear::new(&s.pp("feat_embed.0"), 9, cfg.hidden, false)? })
    }

    /// (B, L, 3, 3) homographies (raw pixel units, as official) → (B, L, H).
    pub fn forward(&self, motion: &Tensor) -> candle_core::Result<Tensor> {
        let (b, l) = (motion.dim(0)?, motion.dim(1)?);
        self.lin.forward(&motion.reshape((b, l, 9))?)
    }
}

/// PostEncoder (trajectory decoder): Linear H→h1→h2→2, no bias, no activation.
#[derive(Debug, Clone)]
pub struct PostEncoder {
    layers: [Linear; 3],
}

impl PostEncoder {
    /// Creates `post_encoder.feat_embed.{0,1,2}.weight`.
    pub fn new(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        let f = s.pp("feat_embed");
        Ok(Self {
            layers: [
                Linear::new(&f.pp("0"), cfg.hidden, cfg.post_h1, false)?,
                Linear::new(&f.pp("1"), cfg.post_h1, cfg.post_h2, false)?,
                Linear::new(&f.pp("2"), cfg.post_h2, 2, false)?,
            ],
        })
    }

    /// (B, L, H) latents → (B, L, 2) centred waypoints.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.layers.iter().try_fold(x.clone(), |h, l| l.forward(&h))
    }
}
