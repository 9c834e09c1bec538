//! HOIMamba, the motion-aware Mamba denoiser (paper Eq. mdss_par).

use crate::config::{ModelConfig, MotionFusion};
use crate::denoisers::embedding::{BlockMotion, BlockStack, DenoiserBlock};
use crate::error::{Error, Result};
use crate::mamba::{BlockBf16, MambaBlock, SharedRows};
use crate::ops::FixedHalf;
use crate::params::Scope;
use candle_core::{DType, Tensor};
use std::sync::Arc;

pub use crate::denoisers::embedding::timestep_embedding;
pub use crate::denoisers::Denoiser;

/// The denoiser x̂0 = HOIMamba(x_t, t, m), parameters under `model_denoise.` (the official
/// names: `time_embed`, `position_embeddings`, `LayerNorm`, `mamba_encoder.layers.<i>.*`).
pub type HoiMamba = BlockStack<MambaBlock>;

impl DenoiserBlock for MambaBlock {
    const SCOPE: &'static str = "mamba_encoder.layers";

    fn build(cfg: &ModelConfig, s: &Scope) -> Result<Self> {
        MambaBlock::new(cfg, s)
    }

    fn apply(&self, h: &Tensor, motion: BlockMotion<'_>) -> candle_core::Result<Tensor> {
        match motion {
            // Motion re-injected before every block (Eq. mdss3): u = [h, μ]. The block's output
            // is u + Mixer(RMSNorm(u)), of which only the first H channels survive (the motion
            // half is replaced by μ again), so only those are computed:
            // h ← h + Mixer(RMSNorm(u))[..H], identical to the official result.
            BlockMotion::Concat(mu) => self.apply_concat(h, mu),
            BlockMotion::Sum(mu) => h + self.mix(&(h + mu)?)?,
            // Ablations v1 (no motion) and v2 (μ merged once into h0): vanilla selective scans.
            BlockMotion::Absent => self.forward(h),
        }
    }
}

/// HOIMamba bound to the egomotion of a sampling batch of `samples` sample-major copies of some
/// clips, whose first `prefix` frames are equal in every copy of a clip: the motion stream μ and
/// its share of every block's RMSNorm → in_proj are computed once, at construction; each call
/// runs the shared prefix once per clip and the other frames once per copy
/// ([`MambaBlock::apply_shared`]). Equal to [`BlockStack::forward`] on the tiled batch up to
/// the order of floating-point sums (the prefix's outputs are those of the first copy); with
/// bf16 every block's products run in bf16 on AMX tiles instead (inputs rounded to 8
/// significant bits) and its scan in fused arithmetic
/// ([`crate::diffusion::Precision::Bf16`]).
#[derive(Debug)]
pub struct SharedHoiMamba<'a> {
    model: &'a HoiMamba,
    fixed: Vec<FixedHalf>,
    /// Packed weights per block where the products run in bf16; empty for f32.
    bf16: Vec<Arc<BlockBf16>>,
    rows: SharedRows,
}

impl<'a> SharedHoiMamba<'a> {
    /// Whether `model` can run shared: concatenated egomotion, fused kernels and causal scans.
    pub fn supports(model: &HoiMamba) -> bool {
        model.fusion() == MotionFusion::Concat && model.blocks().iter().all(MambaBlock::can_share)
    }

    /// Binds `model` to the encoded egomotion m (clips, L, H) of `samples` copies sharing their
    /// first `prefix` frames (fewer than L), in the fast inference of bf16 products with `bf16`.
    /// Needs f32 tensors on the CPU, a model that [`SharedHoiMamba::supports`] sharing and, for
    /// bf16, a CPU with AMX ([`crate::ops::bf16_available`]).
    pub fn new(model: &'a HoiMamba, m: &Tensor, samples: usize, prefix: usize, bf16: bool) -> Result<Self> {
        if !Self::supports(model) {
            return Err(Error::input(
                "denoiser",
                "shared sampling needs concatenated egomotion and causal scans",
            ));
        }
        if !m.device().is_cpu() || m.dtype() != DType::F32 {
            return Err(Error::input("m", "shared sampling runs on f32 CPU tensors"));
        }
        let (clips, len, _) = m.dims3()?;
        model.embedding().check(m, &vec![0.0; clips], m)?;
        let mu = model.embedding().motion(m)?;
        if bf16 && !crate::ops::bf16_available() {
            return Err(Error::input("precision", "bf16 needs a CPU with AMX (amx-bf16, amx-tile)"));
        }
        let bf16: Vec<Arc<BlockBf16>> = match bf16 {
            true => model
                .blocks()
                .iter()
                .map(|b| b.bf16_weights(m.dim(2)?))
                .collect::<candle_core::Result<_>>()?,
            false => Vec::new(),
        };
        let blocks = model.blocks().iter().enumerate();
        let fixed = blocks
            .map(|(i, b)| b.fixed_half(&mu, bf16.get(i).map(Arc::as_ref)))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { model, fixed, bf16, rows: SharedRows::new(clips, samples, len, prefix)? })
    }

    /// x̂0 (samples·clips, L, H) from x_t of that shape at timestep `t` (every item), whose
    /// first `prefix` frames must be equal in every copy of a clip.
    pub fn forward(&self, x_t: &Tensor, t: f32) -> Result<Tensor> {
        let emb = self.model.embedding();
        let items = x_t.dim(0)?;
        let mut h = self.rows.gather(&emb.latents(x_t, &vec![t; items])?)?;
        for (i, (blk, fixed)) in self.model.blocks().iter().zip(&self.fixed).enumerate() {
            h = blk.apply_shared(&h, fixed, &self.rows, self.bf16.get(i).map(Arc::as_ref))?;
        }
        Ok(self.rows.scatter(&emb.output(&h)?)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ScanDirection;
    use crate::params::{Kernels, ParamStore};
    use candle_core::Device;

    fn build(cfg: &ModelConfig, kernels: Kernels) -> HoiMamba {
        let store = ParamStore::new(&Device::Cpu, 3, false).with_kernels(kernels);
        HoiMamba::new(cfg, &store.root().pp("model_denoise")).unwrap()
    }

    #[test]
    fn sharing_needs_concatenated_motion_fused_kernels_and_causal_scans() {
        let small = ModelConfig::small();
        let m = Tensor::zeros((2, 8, small.hidden), DType::F32, &Device::Cpu).unwrap();
        assert!(SharedHoiMamba::supports(&build(&small, Kernels::Fused)));
        let refused = [
            build(&small, Kernels::Reference),
            build(&ModelConfig { scan: ScanDirection::Bidirectional, ..small.clone() }, Kernels::Fused),
            build(&ModelConfig { motion_fusion: MotionFusion::Sum, ..small.clone() }, Kernels::Fused),
        ];
        for model in &refused {
            assert!(!SharedHoiMamba::supports(model));
            let err = SharedHoiMamba::new(model, &m, 3, 4, false).unwrap_err().to_string();
            assert!(err.contains("shared sampling"), "{err}");
        }
        let model = build(&small, Kernels::Fused);
        assert!(SharedHoiMamba::new(&model, &m, 3, 8, false).is_err(), "a prefix as long as the clip");
        let shared = SharedHoiMamba::new(&model, &m, 3, 4, false).unwrap();
        assert!(shared
            .forward(&Tensor::zeros((5, 8, small.hidden), DType::F32, &Device::Cpu).unwrap(), 1.0)
            .is_err());
    }
}
