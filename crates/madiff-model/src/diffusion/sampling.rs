//! The settings of a sampling run (reverse update, gap, η, CDC grid, temperature), the sources
//! of its Gaussian draws and its result; the loop itself is the
//! [`SamplingPipeline`](super::pipeline::SamplingPipeline).

use super::schedule::NoiseSchedule;
use super::scheduler::{Ddim, Scheduler, SkippedDdpm};
use crate::error::Result;
use crate::params::standard_normal;
use candle_core::{Device, Tensor};
use rand::{rngs::StdRng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Which reverse update is applied at each listed timestep (`ddpm` or `ddim` by name).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// The official loop, [`SkippedDdpm`]: at each listed t an ordinary DDPM step t → t−1 with
    /// that t's posterior coefficients, the result fed to the next listed t unchanged.
    #[default]
    Ddpm,
    /// [`Ddim`] between consecutive listed timesteps, with the run's η.
    Ddim,
}

impl SamplerKind {
    /// The scheduler of this kind over `schedule`, visiting T−1, T−1−gap, …; `eta` is DDIM's
    /// stochasticity (unused by DDPM).
    pub fn scheduler(self, schedule: &NoiseSchedule, gap: usize, eta: f64) -> Box<dyn Scheduler> {
        match self {
            Self::Ddpm => Box::new(SkippedDdpm::new(schedule, gap)),
            Self::Ddim => Box::new(Ddim::new(schedule, gap, eta)),
        }
    }
}

impl std::str::FromStr for SamplerKind {
    type Err = String;

    /// Parses the serialised name (`ddpm` or `ddim`).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        crate::config::from_name(s)
    }
}

/// The pixel grid of the canvas for CDC rounding: normalised = pixel / size · scale − offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CdcGrid {
    /// Image width in pixels.
    pub width: f32,
    /// Image height in pixels.
    pub height: f32,
    /// Scale of the normalisation (1 for EgoPAT3D's [−0.5, 0.5], 2 for H2O's [−1, 1]).
    pub scale: f32,
    /// Offset of the normalisation (0.5 for EgoPAT3D, 1 for H2O).
    pub offset: f32,
}

impl CdcGrid {
    /// EgoPAT3D-DT clips: 960×540, coordinates x/960 − 0.5.
    pub fn egopat3d() -> Self {
        Self { width: 960.0, height: 540.0, scale: 1.0, offset: 0.5 }
    }

    /// Rounds centred waypoints (…, 2) to the nearest pixel centre of the grid.
    pub fn round(&self, traj: &Tensor) -> candle_core::Result<Tensor> {
        let size = Tensor::new(&[self.width / self.scale, self.height / self.scale], traj.device())?;
        let px = (traj + self.offset as f64)?.broadcast_mul(&size)?.round()?;
        px.broadcast_div(&size)? - self.offset as f64
    }
}

/// Options of a sampling run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleOptions {
    /// Stride through the T timesteps (333 → 999, 666, 333, 0).
    pub gap: usize,
    /// Reverse update.
    pub kind: SamplerKind,
    /// DDIM stochasticity η (0: deterministic); unused by DDPM.
    pub eta: f64,
    /// CDC between steps (paper preset), or none (official release).
    pub cdc: Option<CdcGrid>,
    /// Scale of every Gaussian draw (start state and step noise): 1 samples the learned
    /// distribution (official); below 1 concentrates the samples around its mode, trading
    /// diversity for accuracy under mean-over-samples metrics.
    pub temperature: f64,
}

impl SampleOptions {
    /// The official EgoPAT3D-DT sampler: gap 333, skipped DDPM, no CDC.
    pub fn official() -> Self {
        Self { gap: 333, kind: SamplerKind::Ddpm, eta: 0.0, cdc: None, temperature: 1.0 }
    }

    /// The scheduler these options select over `schedule`.
    pub fn scheduler(&self, schedule: &NoiseSchedule) -> Box<dyn Scheduler> {
        self.kind.scheduler(schedule, self.gap, self.eta)
    }
}

/// Where the Gaussian draws of a sampling run come from: one draw for the start state, then
/// one per listed timestep (also at t = 0, where it is unused, so sources stay aligned).
pub trait NoiseSource {
    /// A standard-normal tensor of `shape`.
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor>;
}

/// Standard-normal draws from a seeded generator: the same seed gives the same samples.
pub struct SeededNoise(StdRng);

impl SeededNoise {
    /// A source seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(StdRng::seed_from_u64(seed))
    }
}

impl NoiseSource for SeededNoise {
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| standard_normal(&mut self.0)).collect();
        Ok(Tensor::from_vec(v, shape, device)?)
    }
}

/// Given tensors, handed out in order (golden-file replay).
pub struct GivenNoise(pub std::collections::VecDeque<Tensor>);

impl NoiseSource for GivenNoise {
    fn draw(&mut self, shape: &[usize], _device: &Device) -> Result<Tensor> {
        let t = self
            .0
            .pop_front()
            .ok_or_else(|| crate::Error::input("noise", "ran out of given noise tensors"))?;
        if t.dims() != shape {
            return Err(crate::Error::input("noise", format!("given {:?}, needed {:?}", t.dims(), shape)));
        }
        Ok(t)
    }
}

/// The result of a sampling run.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// The listed timesteps, in the order applied.
    pub steps: Vec<usize>,
    /// The latent state after each step (past anchored), (B, L, H) each.
    pub states: Vec<Tensor>,
    /// Decoded waypoints of the final state (B, L, 2), centred coordinates.
    pub waypoints: Tensor,
}
