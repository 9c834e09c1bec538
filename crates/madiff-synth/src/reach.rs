//! Hand motion on the plane: a reach built from overlapping minimum-jerk sub-movements (first
//! toward a decoy direction, then a corrective one to the target), smooth noise, occasional
//! hesitation, then a verb-specific manipulation of the target.
//!
//! Minimum-jerk position profile: `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` (Flash & Hogan 1985); a corrected
//! reach is the superposition of two such sub-movements (Flash & Henis 1991).

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Verb-like motion families, with the label written to the manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verb {
    /// Reach and hold the target.
    Reach,
    /// Grasp the target and slide it to another place.
    Put,
    /// Grasp the target and drag it toward the body.
    Pull,
    /// Grasp the target and shake it side to side.
    Shake,
    /// Saw back and forth along the forearm direction on the target (it stays).
    Cut,
}

impl Verb {
    /// Every verb, in label order.
    pub const ALL: [Verb; 5] = [Verb::Reach, Verb::Put, Verb::Pull, Verb::Shake, Verb::Cut];

    /// The manifest label.
    pub fn label(&self) -> &'static str {
        match self {
            Verb::Reach => "reach",
            Verb::Put => "put",
            Verb::Pull => "pull",
            Verb::Shake => "shake",
            Verb::Cut => "cut",
        }
    }
}

/// Minimum-jerk normalised position `s(τ)`, clamped to 0 before and 1 after the movement.
pub fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

/// Where the hand and the target are at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandState {
    /// Palm centre projected vertically onto the plane (m): the tracked point.
    pub palm: [f64; 2],
    /// Extra palm height above its resting height (m), e.g. while shaking.
    pub lift: f64,
    /// Displacement of the target object from its initial centre (m).
    pub object_shift: [f64; 2],
    /// Rotation of the target object from its initial angle (rad).
    pub object_turn: f64,
}

/// After-contact motion parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Manipulation {
    vector: [f64; 2],
    duration: f64,
    amplitude: f64,
    freq: f64,
}

/// A complete hand plan for one clip; times in seconds from the clip start.
#[derive(Debug, Clone, PartialEq)]
pub struct ReachPlan {
    /// The motion family.
    pub verb: Verb,
    start: [f64; 2],
    aim: [f64; 2],
    goal: [f64; 2],
    sub1: (f64, f64),
    sub2: (f64, f64),
    /// `(start, width, depth)` of a slow-down of the movement clock.
    hesitation: Option<(f64, f64, f64)>,
    /// `(start, ramp, hold)` of a full stop of the movement clock (egocentric world).
    pause: Option<(f64, f64, f64)>,
    noise: [Vec<(f64, f64, f64)>; 2],
    manip: Manipulation,
    moves_object: bool,
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn unit(v: [f64; 2]) -> [f64; 2] {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt().max(1e-9);
    [v[0] / n, v[1] / n]
}

impl ReachPlan {
    /// Draw a plan: from `start`, first heading to `aim` (a decoy direction), then corrected to
    /// `goal` (the grasp point on the target) so that contact happens at 66–84 % of a
    /// `clip_s`-second clip; 30 % of plans hesitate.
    pub fn draw(
        rng: &mut impl Rng,
        verb: Verb,
        start: [f64; 2],
        aim: [f64; 2],
        goal: [f64; 2],
        clip_s: f64,
    ) -> Self {
        let t = clip_s;
        let t1 = rng.random_range(0.0..0.08) * t;
        let end1 = rng.random_range(0.52..0.72) * t;
        let t2 = rng.random_range(0.38..0.56) * t;
        let contact = rng.random_range(0.66..0.84) * t;
        let hesitation = if rng.random_bool(0.3) {
            let width = rng.random_range(0.12..0.22) * t;
            let depth = rng.random_range(0.3..0.5);
            Some((rng.random_range(0.12..0.45) * t, width, depth))
        } else {
            None
        };
        let noise = [0, 1].map(|_| {
            (0..3)
                .map(|_| {
                    (
                        rng.random_range(0.001..0.004),
                        rng.random_range(1.0..4.5),
                        rng.random_range(0.0..std::f64::consts::TAU),
                    )
                })
                .collect()
        });
        let forward = unit(sub(goal, start));
        let side = [-forward[1], forward[0]];
        let side_sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let manip = match verb {
            Verb::Reach => Manipulation {
                vector: [forward[0] * 0.012, forward[1] * 0.012],
                duration: 0.3,
                amplitude: 0.0,
                freq: 0.0,
            },
            Verb::Put => {
                let d = rng.random_range(0.10..0.20);
                let dir =
                    unit([side[0] * side_sign + forward[0] * 0.3, side[1] * side_sign + forward[1] * 0.3]);
                Manipulation {
                    vector: [dir[0] * d, dir[1] * d],
                    duration: rng.random_range(0.5..0.8),
                    amplitude: 0.0,
                    freq: 0.0,
                }
            }
            Verb::Pull => {
                let d = rng.random_range(0.08..0.16);
                Manipulation {
                    vector: [-forward[0] * d, -forward[1] * d],
                    duration: rng.random_range(0.4..0.6),
                    amplitude: 0.0,
                    freq: 0.0,
                }
            }
            Verb::Shake => Manipulation {
                vector: side,
                duration: 0.15,
                amplitude: rng.random_range(0.02..0.035),
                freq: rng.random_range(3.0..4.5),
            },
            Verb::Cut => Manipulation {
                vector: forward,
                duration: 0.0,
                amplitude: rng.random_range(0.025..0.04),
                freq: rng.random_range(1.8..2.8),
            },
        };
        Self {
            verb,
            start,
            aim,
            goal,
            sub1: (t1, (end1 - t1).max(0.2 * t)),
            sub2: (t2, (contact - t2).max(0.1 * t)),
            hesitation,
            pause: None,
            noise,
            manip,
            moves_object: matches!(verb, Verb::Put | Verb::Pull | Verb::Shake),
        }
    }

    /// A resting hand: stays near `start` with small noise (the second, untracked hand).
    pub fn resting(rng: &mut impl Rng, start: [f64; 2], clip_s: f64) -> Self {
        let drift = [rng.random_range(-0.03..0.03), rng.random_range(0.0..0.05)];
        let goal = [start[0] + drift[0], start[1] + drift[1]];
        let mut plan = Self::draw(rng, Verb::Reach, start, goal, goal, clip_s);
        plan.manip.vector = [0.0, 0.0];
        plan
    }

    /// The movement clock: real time slowed inside the hesitation window,
    /// `τ(t) = t − a·W·s((t − t_h)/W)`, whose rate `1 − a·s'(·)` stays positive for `a ≤ 0.5`.
    fn clock(&self, t: f64) -> f64 {
        let t = match self.pause {
            Some((start, ramp, hold)) => crate::ego::pause_clock(t, start, ramp, hold),
            None => t,
        };
        match self.hesitation {
            Some((th, w, a)) => t - a * w * min_jerk((t - th) / w),
            None => t,
        }
    }

    /// Time of contact with the target (end of the corrective sub-movement), in clock time.
    pub fn contact_clock(&self) -> f64 {
        self.sub2.0 + self.sub2.1
    }

    /// Onset of the reach (s): the start of the first sub-movement (the clock runs at real
    /// time until then).
    pub fn onset(&self) -> f64 {
        self.sub1.0
    }

    /// Contact time in real time (s): when the clock reaches [`Self::contact_clock`].
    pub fn contact_time(&self) -> f64 {
        let mut t = self.contact_clock();
        if let Some((_, ramp, hold)) = self.pause {
            t += ramp + hold;
        }
        // The hesitation slows the clock; find its real time by bisection (the clock is
        // monotone).
        let (mut lo, mut hi) = (0.0, t + 10.0);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if self.clock(mid) < self.contact_clock() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        hi
    }

    /// Move the reach to start at `onset` (s) with every duration scaled by `factor`
    /// (> 1 slower): times `t` of the plan become `onset + (t − t₁)·factor`.
    pub fn retime(&mut self, onset: f64, factor: f64) {
        let t1 = self.sub1.0;
        let map = |t: f64| onset + (t - t1) * factor;
        self.sub1 = (onset, self.sub1.1 * factor);
        self.sub2 = (map(self.sub2.0), self.sub2.1 * factor);
        if let Some((th, w, a)) = self.hesitation {
            self.hesitation = Some((map(th), w * factor, a));
        }
    }

    /// Stop the hand: the clock slows to a halt over `ramp` s from `start`, stands for `hold`
    /// s and speeds back up over `ramp` s (see [`crate::ego::pause_clock`]).
    pub fn set_pause(&mut self, start: f64, ramp: f64, hold: f64) {
        self.pause = Some((start, ramp, hold));
    }

    /// Head first for `first` (the whole way), then correct to the goal once `share` of the
    /// first sub-movement is done: a target switch (the double-step reach of Flash & Henis
    /// 1991). The correction keeps its end (contact) time unless that would leave it shorter
    /// than half the first sub-movement.
    pub fn retarget(&mut self, first: [f64; 2], share: f64) {
        let contact = self.contact_clock();
        self.aim = first;
        let start2 = self.sub1.0 + share * self.sub1.1;
        self.sub2 = (start2, (contact - start2).max(0.5 * self.sub1.1));
    }

    /// Where the first sub-movement heads (a decoy point, or the first target of a switch).
    pub fn aim(&self) -> [f64; 2] {
        self.aim
    }

    /// Start of the corrective sub-movement, in clock time (s).
    pub fn correction_clock(&self) -> f64 {
        self.sub2.0
    }

    /// The grasp point on the target.
    pub fn goal(&self) -> [f64; 2] {
        self.goal
    }

    /// Whether the manipulation carries the target along.
    pub fn moves_object(&self) -> bool {
        self.moves_object
    }

    /// Hand and target state at time `t` seconds.
    pub fn state(&self, t: f64) -> HandState {
        let tau = self.clock(t);
        let s1 = min_jerk((tau - self.sub1.0) / self.sub1.1);
        let s2 = min_jerk((tau - self.sub2.0) / self.sub2.1);
        let a = sub(self.aim, self.start);
        let b = sub(self.goal, self.aim);
        let mut palm = [self.start[0] + a[0] * s1 + b[0] * s2, self.start[1] + a[1] * s1 + b[1] * s2];
        let tau_c = tau - self.contact_clock();
        let (mut shift, mut lift, mut turn) = ([0.0, 0.0], 0.0, 0.0);
        if tau_c > 0.0 {
            let m = &self.manip;
            let tau2pi = std::f64::consts::TAU;
            let offset = match self.verb {
                Verb::Reach => {
                    [m.vector[0] * min_jerk(tau_c / m.duration), m.vector[1] * min_jerk(tau_c / m.duration)]
                }
                Verb::Put | Verb::Pull => {
                    let s = min_jerk((tau_c - 0.08) / m.duration);
                    if self.verb == Verb::Put {
                        lift = 0.03 * (std::f64::consts::PI * s).sin();
                    }
                    [m.vector[0] * s, m.vector[1] * s]
                }
                Verb::Shake => {
                    let ramp = min_jerk(tau_c / m.duration);
                    let o = m.amplitude * ramp * (tau2pi * m.freq * tau_c).sin();
                    lift = 0.03 * ramp;
                    turn = 0.25 * ramp * (tau2pi * m.freq * tau_c).sin();
                    [m.vector[0] * o, m.vector[1] * o]
                }
                Verb::Cut => {
                    let o = m.amplitude * (tau2pi * m.freq * tau_c).sin();
                    [m.vector[0] * o, m.vector[1] * o]
                }
            };
            palm = [palm[0] + offset[0], palm[1] + offset[1]];
            if self.moves_object {
                shift = offset;
            } else {
                turn = 0.0;
            }
        }
        // Smooth physiological noise (a few mm) on top of the planned path.
        for (axis, terms) in self.noise.iter().enumerate() {
            palm[axis] +=
                terms.iter().map(|&(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin()).sum::<f64>();
        }
        HandState { palm, lift, object_shift: shift, object_turn: turn }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn min_jerk_is_a_bell_shaped_s_curve() {
        assert_eq!(min_jerk(-1.0), 0.0);
        assert_eq!(min_jerk(2.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-12);
        // Peak velocity 1.875 at the midpoint.
        let v = (min_jerk(0.5 + 1e-6) - min_jerk(0.5 - 1e-6)) / 2e-6;
        assert!((v - 1.875).abs() < 1e-6);
    }

    #[test]
    fn reach_arrives_at_the_goal_and_decelerates() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let clip = 40.0 / 30.0;
        for _ in 0..50 {
            let verb = Verb::Reach;
            let p = ReachPlan::draw(&mut rng, verb, [0.1, 0.05], [0.0, 0.3], [0.05, 0.35], clip);
            // At contact the palm is within the noise amplitude of the goal.
            let tc = (0..4000)
                .map(|i| i as f64 * clip / 4000.0)
                .find(|&t| p.clock(t) >= p.contact_clock())
                .unwrap_or(clip);
            let s = p.state(tc);
            let d = ((s.palm[0] - 0.05).powi(2) + (s.palm[1] - 0.35).powi(2)).sqrt();
            assert!(d < 0.025, "palm {:?} {d} m from the goal", s.palm);
            // Speed just before contact is well below the peak speed.
            let speed = |t: f64| {
                let (a, b) = (p.state(t), p.state(t + 1e-3));
                ((b.palm[0] - a.palm[0]).powi(2) + (b.palm[1] - a.palm[1]).powi(2)).sqrt() / 1e-3
            };
            let peak = (0..100).map(|i| speed(i as f64 * clip / 100.0)).fold(0.0, f64::max);
            assert!(speed(tc - 0.02) < 0.6 * peak);
        }
    }

    #[test]
    fn hesitation_clock_is_monotone() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        for _ in 0..30 {
            let p = ReachPlan::draw(&mut rng, Verb::Cut, [0.0, 0.0], [0.1, 0.2], [0.0, 0.3], 1.3);
            let mut prev = f64::MIN;
            for i in 0..1000 {
                let c = p.clock(i as f64 * 0.0013);
                assert!(c >= prev);
                prev = c;
            }
        }
    }

    #[test]
    fn retiming_scales_the_reach_and_a_pause_stops_the_clock() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let p = ReachPlan::draw(&mut rng, Verb::Reach, [0.0, 0.0], [0.1, 0.2], [0.0, 0.3], 2.0);
        let mut q = p.clone();
        q.retime(0.5, 1.5);
        assert_eq!(q.onset(), 0.5);
        let (a, b) = (p.contact_clock() - p.onset(), q.contact_clock() - q.onset());
        assert!((b - 1.5 * a).abs() < 1e-12);
        // The retimed plan at its own time is the original plan at the mapped time (up to the
        // tremor, which runs in real time).
        let mut r = q.clone();
        r.noise = [Vec::new(), Vec::new()];
        let mut o = p.clone();
        o.noise = [Vec::new(), Vec::new()];
        o.hesitation = None;
        r.hesitation = None;
        for i in 0..50 {
            let t = i as f64 * 0.04;
            if t >= p.contact_clock() {
                break;
            }
            let (x, y) = (o.state(t).palm, r.state(0.5 + (t - p.onset()) * 1.5).palm);
            assert!((x[0] - y[0]).abs() < 1e-12 && (x[1] - y[1]).abs() < 1e-12);
        }
        let mut s = r.clone();
        s.set_pause(0.8, 0.05, 0.2);
        let hold = [0.86, 0.9, 0.95, 1.0];
        let first = s.state(hold[0]).palm;
        for t in hold {
            let q = s.state(t).palm;
            assert!(
                (q[0] - first[0]).abs() + (q[1] - first[1]).abs() < 1e-12,
                "the hand moves during the pause"
            );
        }
        assert!((s.contact_time() - r.contact_time() - 0.25).abs() < 1e-6);
    }

    #[test]
    fn a_switched_reach_heads_for_the_first_target() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let mut p = ReachPlan::draw(&mut rng, Verb::Reach, [0.0, 0.0], [0.1, 0.2], [-0.1, 0.3], 1.5);
        p.hesitation = None;
        p.noise = [Vec::new(), Vec::new()];
        p.retarget([0.15, 0.25], 0.6);
        assert_eq!(p.aim(), [0.15, 0.25]);
        assert!(p.correction_clock() > p.onset());
        // Before the correction the palm lies on the segment start → first target.
        let t = 0.5 * (p.onset() + p.correction_clock());
        let q = p.state(t).palm;
        assert!((q[0] * 0.25 - q[1] * 0.15).abs() < 1e-12 && q[0] > 0.0);
        let end = p.state(p.contact_time() + 1e-3).palm;
        assert!((end[0] + 0.1).abs() < 1e-3 && (end[1] - 0.3).abs() < 1e-3);
    }

    #[test]
    fn only_carrying_verbs_move_the_object() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for verb in Verb::ALL {
            let p = ReachPlan::draw(&mut rng, verb, [0.0, 0.0], [0.1, 0.2], [0.0, 0.3], 2.0);
            let s = p.state(1.99);
            let moved = s.object_shift[0].abs() + s.object_shift[1].abs() > 1e-4;
            assert_eq!(moved, p.moves_object(), "{verb:?}");
        }
    }
}
