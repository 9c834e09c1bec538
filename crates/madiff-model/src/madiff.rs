//! The whole MADiff network: encoders, denoiser and decoder, built from one config.

use crate::config::{ModelConfig, VisualSlots};
use crate::denoiser::SharedHoiMamba;
use crate::denoisers::Denoiser;
use crate::diffusion::{
    LatentDenoiser, LatentDiffusionModel, Precision, Prepared, PreparedCached, PreparedDenoiser, Tiling,
};
use crate::encoders::{GlipEncoder, LocEncoder, MotionEncoder, PostEncoder, PreEncoder};
use crate::error::{Error, Result};
use crate::mamba::PrefixCache;
use crate::params::ParamStore;
use candle_core::{Device, Tensor};

/// Per-batch inputs, as the official loaders produce them (centred, normalised waypoints).
#[derive(Debug, Clone)]
pub struct Batch {
    /// (B, L, 2) waypoints, zeros on padding.
    pub traj: Tensor,
    /// (B, L, C, h, w) visual feature maps; ignored (any shape) by a trajectory-only model
    /// (`ModelConfig::use_visual` false).
    pub visual: Tensor,
    /// (B, L, 3, 3) homographies frame → canvas (zeros on padding).
    pub motion: Tensor,
    /// Valid frames per clip (n ≤ L).
    pub n_valid: Vec<usize>,
}

impl Batch {
    /// Errors naming the first field (`traj`, `visual`, `motion`) holding a non-finite value.
    /// Copies every tensor to the host, so it is not part of [`Madiff::encode`]; data loaders
    /// check their values where they are read.
    pub fn check_finite(&self) -> Result<()> {
        for (name, t) in [("traj", &self.traj), ("visual", &self.visual), ("motion", &self.motion)] {
            let v = t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            if let Some(i) = v.iter().position(|v| !v.is_finite()) {
                return Err(Error::input(name, format!("non-finite value at flat index {i}")));
            }
        }
        Ok(())
    }
}

/// The observation masks of a batch (float 0/1, shape (B, L)).
#[derive(Debug, Clone)]
pub struct Masks {
    /// 1 for observed frames l < n_obs.
    pub obs: Tensor,
    /// 1 for future frames n_obs ≤ l < n.
    pub future: Tensor,
    /// 1 for all valid frames l < n.
    pub valid: Tensor,
    /// Observed frames per clip: floor(0.6·n).
    pub n_obs: Vec<usize>,
    /// Valid frames per clip.
    pub n_valid: Vec<usize>,
}

/// Observed frames for a clip of `n` valid frames at the official ratio 0.6.
pub fn observed_frames(n: usize) -> usize {
    (n as f64 * 0.6).floor() as usize
}

impl Masks {
    /// Masks for clips of `n_valid` frames padded to `len`, with n_obs = floor(0.6·n).
    pub fn new(n_valid: &[usize], len: usize, device: &Device) -> Result<Self> {
        let n_obs: Vec<usize> = n_valid.iter().map(|&n| observed_frames(n)).collect();
        Self::with_observed(n_valid, &n_obs, len, device)
    }

    /// Masks with explicit observed counts.
    pub fn with_observed(n_valid: &[usize], n_obs: &[usize], len: usize, device: &Device) -> Result<Self> {
        let b = n_valid.len();
        let (mut o, mut u) = (vec![0f32; b * len], vec![0f32; b * len]);
        for (i, (&n, &no)) in n_valid.iter().zip(n_obs).enumerate() {
            if n > len || no > n {
                return Err(Error::input(
                    "n_valid",
                    format!("clip {i}: n = {n}, n_obs = {no}, padded length {len}"),
                ));
            }
            o[i * len..i * len + no].fill(1.0);
            u[i * len + no..i * len + n].fill(1.0);
        }
        let obs = Tensor::from_vec(o, (b, len), device)?;
        let future = Tensor::from_vec(u, (b, len), device)?;
        let valid = (&obs + &future)?;
        Ok(Self { obs, future, valid, n_obs: n_obs.to_vec(), n_valid: n_valid.to_vec() })
    }
}

/// The encoded batch: egomotion m, visual g, location p and the clean latent f = x0.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// MotionEncoder output (B, L, H), the denoiser's guidance; zeros for a model without
    /// egomotion; plus g with `ModelConfig::visual_guidance`.
    pub motion: Tensor,
    /// GLIPEncoder output (B, L, H) as PreEncoder sees it; zeros for a trajectory-only model,
    /// and on future and padding slots with `VisualSlots::Observed`.
    pub visual: Tensor,
    /// LocEncoder output of traj·mask_valid (B, L, H).
    pub loc: Tensor,
    /// PreEncoder output f (B, L, H): the diffusion latent x0.
    pub latent: Tensor,
}

/// MADiff: GLIP/Loc/Pre/Motion encoders, the denoiser (HOIMamba, or an ablation baseline) and
/// the PostEncoder decoder.
#[derive(Debug, Clone)]
pub struct Madiff {
    /// The configuration the network was built from.
    pub cfg: ModelConfig,
    /// `glip_encoder.*`; absent in the trajectory-only ablation (`use_visual` false).
    pub glip_encoder: Option<GlipEncoder>,
    /// `loc_encoder.*`
    pub loc_encoder: LocEncoder,
    /// `pre_encoder.*`
    pub pre_encoder: PreEncoder,
    /// `motion_encoder.*`; absent without egomotion (ablation v1).
    pub motion_encoder: Option<MotionEncoder>,
    /// `post_encoder.*`
    pub post_encoder: PostEncoder,
    /// `model_denoise.*`: the network `cfg.denoiser` selects.
    pub denoiser: Denoiser,
}

impl Madiff {
    /// Builds every module, creating its parameters in `store` under the official names.
    pub fn new(cfg: &ModelConfig, store: &ParamStore) -> Result<Self> {
        cfg.validate().map_err(Error::Config)?;
        let s = store.root();
        Ok(Self {
            cfg: cfg.clone(),
            glip_encoder: match cfg.use_visual {
                true => Some(GlipEncoder::new(cfg, &s.pp("glip_encoder"))?),
                false => None,
            },
            loc_encoder: LocEncoder::new(cfg, &s.pp("loc_encoder"))?,
            pre_encoder: PreEncoder::new(cfg, &s.pp("pre_encoder"))?,
            motion_encoder: match cfg.uses_motion() {
                true => Some(MotionEncoder::new(cfg, &s.pp("motion_encoder"))?),
                false => None,
            },
            post_encoder: PostEncoder::new(cfg, &s.pp("post_encoder"))?,
            denoiser: Denoiser::new(cfg, &s.pp("model_denoise"))?,
        })
    }

    /// Checks a batch's shapes and its `n_valid` against them, naming the first bad field
    /// (`visual` only when the model uses visual features). Reads dimensions only, so the tensors
    /// may stay on the device; [`Batch::check_finite`] checks the values.
    pub fn check_batch(&self, b: &Batch) -> Result<()> {
        let (bs, l, _) = match b.traj.dims() {
            &[bs, l, 2] => (bs, l, 2),
            d => return Err(Error::input("traj", format!("shape {d:?}, expected (B, L, 2)"))),
        };
        let c = &self.cfg;
        let mut checks: Vec<(&str, &Tensor, Vec<usize>)> = vec![("motion", &b.motion, vec![bs, l, 3, 3])];
        if c.use_visual {
            // One map per slot, or one map per clip shared by every slot (L = 1).
            let gl = if b.visual.dims().get(1) == Some(&1) { 1 } else { l };
            checks.insert(0, ("visual", &b.visual, vec![bs, gl, c.visual_channels, c.visual_h, c.visual_w]));
        }
        for (name, t, want) in checks {
            if t.dims() != want.as_slice() {
                return Err(Error::input(name, format!("shape {:?}, expected {:?}", t.dims(), want)));
            }
        }
        if b.n_valid.len() != bs {
            return Err(Error::input("n_valid", format!("{} entries for a batch of {bs}", b.n_valid.len())));
        }
        if let Some((i, n)) = b.n_valid.iter().enumerate().find(|(_, &n)| n > l) {
            return Err(Error::input("n_valid", format!("clip {i}: n = {n}, padded length {l}")));
        }
        Ok(())
    }

    /// Encodes a batch as the official model does. LocEncoder sees traj·mask_valid.
    pub fn encode(&self, b: &Batch, masks: &Masks) -> Result<Encoded> {
        self.check_batch(b)?;
        let loc = self.loc_encoder.forward(&b.traj.broadcast_mul(&masks.valid.unsqueeze(2)?)?)?;
        let visual = match &self.glip_encoder {
            // A per-clip map (L = 1) is encoded once and shared by every slot.
            Some(enc) if b.visual.dim(1)? == 1 && loc.dim(1)? > 1 => {
                enc.forward(&b.visual)?.broadcast_as(loc.shape())?.contiguous()?
            }
            Some(enc) => enc.forward(&b.visual)?,
            // Trajectory-only: PreEncoder's visual half sees zeros, a location-only fusion.
            None => loc.zeros_like()?,
        };
        let motion = match &self.motion_encoder {
            Some(enc) => enc.forward(&b.motion)?,
            // Unused by a denoiser without egomotion; zeros keep the shapes uniform.
            None => loc.zeros_like()?,
        };
        // Optional departures from the official structure (off by default): g beside μ in every
        // block, and g kept out of the future slots' latents.
        let motion = match self.cfg.visual_guidance {
            true => (motion + &visual)?,
            false => motion,
        };
        let visual = match self.cfg.visual_slots {
            VisualSlots::All => visual,
            VisualSlots::Observed => visual.broadcast_mul(&masks.obs.unsqueeze(2)?)?,
        };
        let latent = self.pre_encoder.forward(&visual, &loc)?;
        Ok(Encoded { motion, visual, loc, latent })
    }

    /// Decodes latents (B, L, H) to centred waypoints (B, L, 2).
    pub fn decode(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.post_encoder.forward(x)?)
    }

    /// Re-encodes waypoints (B, L, 2) and fuses them with visual features g (B, L, H): the
    /// discrete → continuous half of the CDC operation.
    pub fn reencode(&self, traj: &Tensor, visual: &Tensor) -> Result<Tensor> {
        Ok(self.pre_encoder.forward(visual, &self.loc_encoder.forward(traj)?)?)
    }
}

impl LatentDenoiser for Madiff {
    /// The denoiser `cfg.denoiser` selects, under the encoded egomotion m.
    fn denoise(&self, x_t: &Tensor, t: &[usize], cond: &Encoded) -> Result<Tensor> {
        let t: Vec<f32> = t.iter().map(|&v| v as f32).collect();
        self.denoiser.forward(x_t, &t, &cond.motion)
    }

    fn decode(&self, x: &Tensor) -> Result<Tensor> {
        Madiff::decode(self, x)
    }

    /// PreEncoder(g, LocEncoder(traj)) with the encoded visual features g.
    fn reencode(&self, traj: &Tensor, cond: &Encoded) -> Result<Tensor> {
        Madiff::reencode(self, traj, &cond.visual)
    }

    /// HOIMamba with concatenated egomotion and causal scans, on f32 CPU tensors:
    /// [`SharedHoiMamba`] (the motion half once per run, the shared prefix once per clip), in
    /// bf16 where asked; other denoisers and devices take the plain path in f32.
    fn prepare<'a>(&'a self, cond: &Encoded, tiling: Tiling, precision: Precision) -> Prepared<'a> {
        let m = &cond.motion;
        let bf16 = precision == Precision::Bf16;
        match &self.denoiser {
            Denoiser::Mamba(d)
                if SharedHoiMamba::supports(d)
                    && m.device().is_cpu()
                    && m.dtype() == candle_core::DType::F32 =>
            {
                let (k, p) = (tiling.samples, tiling.shared_prefix);
                Ok(Some(Box::new(SharedHoiMamba::new(d, m, k, p, bf16)?)))
            }
            _ if bf16 => {
                Err(Error::input("precision", "bf16 runs HOIMamba with concatenated egomotion on the CPU"))
            }
            _ => Ok(None),
        }
    }

    /// HOIMamba with concatenated egomotion and causal scans, on f32 CPU tensors: the run
    /// computes the past tokens after the reused ones and the future tokens only, the latter in
    /// bf16 where asked; other denoisers and devices take the ordinary path.
    fn prepare_cached<'a>(
        &'a self,
        cond: &Encoded,
        n_obs: usize,
        timesteps: &[usize],
        precision: Precision,
        cache: &'a mut PrefixCache,
    ) -> PreparedCached<'a> {
        let f32_cpu = |t: &Tensor| t.device().is_cpu() && t.dtype() == candle_core::DType::F32;
        match &self.denoiser {
            Denoiser::Mamba(d)
                if PrefixCache::supports(d) && f32_cpu(&cond.motion) && f32_cpu(&cond.latent) =>
            {
                let (run, stats) = cache.start(d, cond, n_obs, timesteps, precision == Precision::Bf16)?;
                Ok(Some((Box::new(run), stats)))
            }
            _ => Ok(None),
        }
    }
}

impl PreparedDenoiser for SharedHoiMamba<'_> {
    fn denoise(&self, x_t: &Tensor, t: usize) -> Result<Tensor> {
        self.forward(x_t, t as f32)
    }
}

impl LatentDiffusionModel for Madiff {
    fn encode(&self, batch: &Batch, masks: &Masks) -> Result<Encoded> {
        Madiff::encode(self, batch, masks)
    }
}

/// The test-time hold of future egomotion of the official test loaders:
/// motion[n_obs..n] ← motion[n_obs − 1] per clip. Padding stays as it is.
pub fn hold_future_motion(motion: &Tensor, masks: &Masks) -> Result<Tensor> {
    let (b, l, _, _) = motion.dims4()?;
    let mut v = motion.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    for i in 0..b {
        let no = masks.n_obs[i];
        if no == 0 {
            continue;
        }
        let src = (i * l + no - 1) * 9;
        let last: Vec<f32> = v[src..src + 9].to_vec();
        for j in no..masks.n_valid[i] {
            v[(i * l + j) * 9..(i * l + j + 1) * 9].copy_from_slice(&last);
        }
    }
    Ok(Tensor::from_vec(v, (b, l, 3, 3), motion.device())?)
}
