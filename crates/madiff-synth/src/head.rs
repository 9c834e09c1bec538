//! Smooth head motion of the camera wearer: a base pose plus per-axis sums of sinusoids and a
//! slow drift, with speeds drawn per clip (nearly still, moderate, fast-turning).

use crate::camera::CameraPose;
use crate::ego::HeadTurn;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// How much the head moves in a clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadSpeed {
    /// Almost still: sub-degree, millimetre motion.
    Still,
    /// Natural small motion while looking at the table.
    Moderate,
    /// Fast yaw turns (tens of degrees per second) with some pitch and roll.
    FastTurn,
}

/// One smooth scalar signal: `rate·t + Σ a·sin(2π f t + φ)`, zero at `t = 0` by construction.
#[derive(Debug, Clone, PartialEq)]
struct Wave {
    rate: f64,
    terms: Vec<(f64, f64, f64)>,
}

impl Wave {
    fn draw(rng: &mut impl Rng, amplitude: f64, max_freq: f64, rate: f64) -> Self {
        let terms = (0..2)
            .map(|i| {
                let a = amplitude * rng.random_range(0.4..1.0) / (i as f64 + 1.0);
                let f = rng.random_range(0.15..max_freq.max(0.2));
                (a, f, rng.random_range(0.0..std::f64::consts::TAU))
            })
            .collect();
        Self { rate: rate * rng.random_range(-1.0..1.0), terms }
    }

    fn at(&self, t: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        self.rate * t
            + self.terms.iter().map(|&(a, f, p)| a * ((tau * f * t + p).sin() - p.sin())).sum::<f64>()
    }
}

/// A head trajectory: pose at any time `t` (seconds from the clip start).
#[derive(Debug, Clone, PartialEq)]
pub struct HeadMotion {
    /// The speed class drawn for this clip.
    pub speed: HeadSpeed,
    base: [f64; 6],
    waves: [Wave; 6],
    /// Egocentric head turns (toward the target, glances) added to yaw and pitch.
    turns: Vec<HeadTurn>,
    /// Egocentric walking velocity of the head on the plane (m/s).
    walk: [f64; 2],
}

impl HeadMotion {
    /// Draw a head motion: camera 0.45–0.62 m above the table, looking down 50–66°,
    /// speed class 20 % still, 50 % moderate, 30 % fast-turning.
    pub fn draw(rng: &mut impl Rng) -> Self {
        Self::draw_with(rng, false)
    }

    /// As [`HeadMotion::draw`]; with `slow` the class is 40 % still, 60 % moderate (never
    /// fast-turning), drawn from the same first number.
    pub fn draw_with(rng: &mut impl Rng, slow: bool) -> Self {
        let speed = match rng.random_range(0.0..1.0) {
            u if slow && u < 0.4 => HeadSpeed::Still,
            _ if slow => HeadSpeed::Moderate,
            u if u < 0.2 => HeadSpeed::Still,
            u if u < 0.7 => HeadSpeed::Moderate,
            _ => HeadSpeed::FastTurn,
        };
        let deg = std::f64::consts::PI / 180.0;
        let base = [
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.08..0.0),
            rng.random_range(0.45..0.62),
            rng.random_range(-8.0..8.0) * deg,
            rng.random_range(50.0..66.0) * deg,
            rng.random_range(-4.0..4.0) * deg,
        ];
        // (translation amplitude m, rotation amplitude rad, max frequency Hz, drift per s)
        let (ta, ra, fmax, drift) = match speed {
            HeadSpeed::Still => (0.002, 0.4 * deg, 0.5, 0.1 * deg),
            HeadSpeed::Moderate => (0.015, 3.0 * deg, 0.9, 2.0 * deg),
            HeadSpeed::FastTurn => (0.03, 6.0 * deg, 1.2, 5.0 * deg),
        };
        let yaw_amp = match speed {
            HeadSpeed::FastTurn => rng.random_range(10.0..16.0) * deg,
            _ => ra * 1.5,
        };
        let waves = [
            Wave::draw(rng, ta, fmax, ta * 0.5),
            Wave::draw(rng, ta, fmax, ta * 0.5),
            Wave::draw(rng, ta * 0.6, fmax, ta * 0.2),
            Wave::draw(rng, yaw_amp, fmax, drift),
            Wave::draw(rng, ra, fmax, drift * 0.5),
            Wave::draw(rng, ra * 0.6, fmax, drift * 0.3),
        ];
        Self { speed, base, waves, turns: Vec::new(), walk: [0.0, 0.0] }
    }

    /// Camera pose at time `t` seconds.
    pub fn pose(&self, t: f64) -> CameraPose {
        let mut v: Vec<f64> = (0..6).map(|i| self.base[i] + self.waves[i].at(t)).collect();
        // The egocentric additions (absent in the classic world, which stays bit-identical).
        if self.walk != [0.0, 0.0] {
            v[0] += self.walk[0] * t;
            v[1] += self.walk[1] * t;
        }
        for turn in &self.turns {
            let (dy, dp) = turn.offset(t);
            v[3] += dy;
            v[4] += dp;
        }
        // Keep the gaze on the table: pitch stays between 42° and 75° below the horizon.
        let pitch = v[4].clamp(42f64.to_radians(), 75f64.to_radians());
        CameraPose::from_head([v[0], v[1], v[2].max(0.3)], v[3], pitch, v[5])
    }

    /// Yaw and pitch (rad) at time `t` without the egocentric head turns (and before the
    /// pitch is kept on the table).
    pub fn free_yaw_pitch(&self, t: f64) -> (f64, f64) {
        (self.base[3] + self.waves[3].at(t), self.base[4] + self.waves[4].at(t))
    }

    /// Add a head turn (egocentric world): its yaw and pitch offsets add to the motion.
    pub fn add_turn(&mut self, turn: HeadTurn) {
        self.turns.push(turn);
    }

    /// Set the walking velocity of the head on the plane (m/s; egocentric world).
    pub fn set_walk(&mut self, velocity: [f64; 2]) {
        self.walk = velocity;
    }

    /// The head turns added to this motion.
    pub fn turns(&self) -> &[HeadTurn] {
        &self.turns
    }

    /// The head (camera centre) at time `t`, and its yaw, for placing the shoulders (the
    /// body's yaw: the egocentric head turns do not move the shoulders).
    pub fn centre_and_yaw(&self, t: f64) -> ([f64; 3], f64) {
        let p = self.pose(t);
        (p.centre, self.base[3] + self.waves[3].at(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn fast_heads_turn_more_than_still_heads() {
        let mut still = Vec::new();
        let mut fast = Vec::new();
        for s in 0..200 {
            let mut rng = rand::rngs::StdRng::seed_from_u64(s);
            let h = HeadMotion::draw(&mut rng);
            let a = h.centre_and_yaw(0.0).1;
            let peak = (1..40).map(|i| (h.centre_and_yaw(i as f64 / 30.0).1 - a).abs()).fold(0.0, f64::max);
            match h.speed {
                HeadSpeed::Still => still.push(peak),
                HeadSpeed::FastTurn => fast.push(peak),
                HeadSpeed::Moderate => {}
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(!still.is_empty() && !fast.is_empty());
        assert!(mean(&fast) > 10.0 * mean(&still), "{} vs {}", mean(&fast), mean(&still));
        assert!(mean(&still) < 1f64.to_radians());
    }

    #[test]
    fn motion_is_smooth() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let h = HeadMotion::draw(&mut rng);
        let dt = 1.0 / 300.0;
        for i in 0..400 {
            let a = h.pose(i as f64 * dt);
            let b = h.pose((i + 1) as f64 * dt);
            let d = crate::linalg::norm(crate::linalg::sub(a.centre, b.centre));
            assert!(d < 0.01, "jump of {d} m");
        }
    }
}
