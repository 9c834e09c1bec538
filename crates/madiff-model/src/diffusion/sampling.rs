//! The settings of a sampling run (reverse update, gap, η, CDC grid, temperature), the sources
//! of its Gaussian draws and its result; the loop itself is the
//! [`SamplingPipeline`](super::pipeline::SamplingPipeline).

use super::schedule::NoiseSchedule;
use super::scheduler::{Ddim, Scheduler, SkippedDdpm};
use crate::error::Result;
use crate::params::standard_normal;
use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha12Rng;
use rayon::prelude::*;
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
/// one per listed timestep (also where the scheduler uses none, as at DDPM's t = 0: that draw
/// is skipped, [`NoiseSource::skip`], so sources stay aligned).
pub trait NoiseSource {
    /// A standard-normal tensor of `shape`.
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor>;

    /// Moves past a draw of `shape` that nothing reads, as [`NoiseSource::draw`] would.
    fn skip(&mut self, shape: &[usize], device: &Device) -> Result<()> {
        self.draw(shape, device).map(drop)
    }

    /// A draw of `shape` of which only the rows (runs of the last dimension) flagged in `used`
    /// are read: those rows are [`NoiseSource::draw`]'s, the others may hold anything (a
    /// source may leave them zero instead of computing them), and the source moves past the
    /// whole draw.
    fn draw_rows(&mut self, shape: &[usize], used: &[bool], device: &Device) -> Result<Tensor> {
        let _ = used;
        self.draw(shape, device)
    }
}

/// Standard-normal draws from a seeded generator (rand's `StdRng`, ChaCha12): the same seed
/// gives the same samples. Large draws are split over the threads, each part from its own
/// position in the generator's stream, so they equal the sequential draws bit for bit.
pub struct SeededNoise(ChaCha12Rng);

/// Generator words per standard-normal value: two u64 draws ([`standard_normal`]).
const WORDS_PER_NORMAL: u128 = 4;

/// Values per parallel part of a draw.
const PART: usize = 16_384;

impl SeededNoise {
    /// A source seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(ChaCha12Rng::seed_from_u64(seed))
    }

    /// The next `n` standard-normal values of the sequence, in rows of `row` values; with
    /// `used` (one flag per row) only the flagged rows are computed and the others left zero.
    fn values(&mut self, n: usize, row: usize, used: Option<&[bool]>) -> Vec<f32> {
        let start = self.0.get_word_pos();
        let mut v = vec![0f32; n];
        let from = &self.0;
        let rows_per_part = (PART / row.max(1)).max(1);
        v.par_chunks_mut(rows_per_part * row.max(1)).enumerate().for_each(|(i, part)| {
            let mut rng = from.clone();
            let first = i * rows_per_part;
            let mut at = None;
            for (r, vals) in part.chunks_mut(row.max(1)).enumerate() {
                if used.is_some_and(|u| !u.get(first + r).copied().unwrap_or(true)) {
                    continue;
                }
                let index = (first + r) * row;
                if at != Some(index) {
                    rng.set_word_pos(start + WORDS_PER_NORMAL * index as u128);
                }
                for x in vals.iter_mut() {
                    *x = standard_normal(&mut rng);
                }
                at = Some(index + vals.len());
            }
        });
        self.0.set_word_pos(start + WORDS_PER_NORMAL * n as u128);
        v
    }
}

impl NoiseSource for SeededNoise {
    fn draw(&mut self, shape: &[usize], device: &Device) -> Result<Tensor> {
        let n = shape.iter().product();
        Ok(Tensor::from_vec(self.values(n, shape.last().copied().unwrap_or(1), None), shape, device)?)
    }

    fn draw_rows(&mut self, shape: &[usize], used: &[bool], device: &Device) -> Result<Tensor> {
        let (n, row) = (shape.iter().product::<usize>(), shape.last().copied().unwrap_or(1));
        if used.len() * row != n {
            return Err(crate::Error::input(
                "noise",
                format!("{} row flags for a draw of {shape:?}", used.len()),
            ));
        }
        Ok(Tensor::from_vec(self.values(n, row, Some(used)), shape, device)?)
    }

    fn skip(&mut self, shape: &[usize], _device: &Device) -> Result<()> {
        let n: usize = shape.iter().product();
        self.0.set_word_pos(self.0.get_word_pos() + WORDS_PER_NORMAL * n as u128);
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;

    #[test]
    fn parallel_draws_equal_the_sequential_stream_bit_for_bit() {
        let dev = Device::Cpu;
        let mut reference = StdRng::seed_from_u64(9);
        let mut next =
            |n: usize| -> Vec<u32> { (0..n).map(|_| standard_normal(&mut reference).to_bits()).collect() };
        let mut noise = SeededNoise::new(9);
        for n in [1, 5, PART - 1, PART + 3, 3 * PART + 7, 2] {
            let got = noise.draw(&[n], &dev).unwrap().to_vec1::<f32>().unwrap();
            let got: Vec<u32> = got.iter().map(|x| x.to_bits()).collect();
            assert_eq!(got, next(n), "a draw of {n}");
        }
        // Drawn rows equal the draw's rows; the others are zero, and the stream moves past all.
        let used = [true, false, false, true, true, false, true];
        let got = noise.draw_rows(&[7, 2 * PART / 5], &used, &dev).unwrap().to_vec2::<f32>().unwrap();
        for (r, row) in got.iter().enumerate() {
            let want = next(row.len());
            match used[r] {
                true => assert_eq!(row.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), want, "row {r}"),
                false => assert!(row.iter().all(|&x| x == 0.0), "row {r}"),
            }
        }
        assert!(noise.draw_rows(&[7, 3], &used[..6], &dev).is_err());
        // A skipped draw moves past exactly the values a draw would have taken.
        noise.skip(&[3, PART], &dev).unwrap();
        next(3 * PART);
        let got = noise.draw(&[4], &dev).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), next(4));
    }
}
