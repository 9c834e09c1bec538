//! The egocentric world's behaviours: look-alike candidate objects with no marker on the target,
//! gaze-led head turns, glances and walking, hands entering from the border and occluded, two
//! hands, varied speeds, pauses and mid-reach target switches.
//!
//! [`EgoBehaviour`] holds one switch per property (`None` = off). [`EgoBehaviour::egocentric`]
//! turns all of them on with defaults from the literature on egocentric hand–object
//! interaction (see `docs/synth.md`); [`EgoBehaviour::none`] turns all off, so tests can turn
//! one on at a time. Every draw of the egocentric world comes from a second per-clip stream,
//! split into one sub-stream per property whether the property is on or off, so turning one
//! property on or off leaves the draws of the others (and all of the classic world's) alone.

use crate::error::SynthError;
use crate::reach::min_jerk;
use serde::{Deserialize, Serialize};

/// A world preset: which kind of clips [`crate::SynthConfig`] describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldPreset {
    /// The table-top world: one marked target, head motion unrelated to it (the default).
    #[default]
    Classic,
    /// The egocentric world: every [`EgoBehaviour`] property on with its literature default.
    Egocentric,
}

impl WorldPreset {
    /// The behaviours of the preset: `None` for the classic world.
    pub fn behaviour(self) -> Option<EgoBehaviour> {
        match self {
            WorldPreset::Classic => None,
            WorldPreset::Egocentric => Some(EgoBehaviour::egocentric()),
        }
    }

    /// The label (`classic`, `egocentric`).
    pub fn label(self) -> &'static str {
        match self {
            WorldPreset::Classic => "classic",
            WorldPreset::Egocentric => "egocentric",
        }
    }

    /// Parse `classic` or `egocentric`.
    pub fn parse(s: &str) -> Result<Self, SynthError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "classic" => Ok(WorldPreset::Classic),
            "egocentric" | "ego" => Ok(WorldPreset::Egocentric),
            _ => Err(SynthError::Config(format!("--world {s:?}: expected classic or egocentric"))),
        }
    }
}

/// Several candidate objects of one look (same shape family, same colour), the target one of
/// them at random, and no marker on any of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Candidates {
    /// Number of look-alike candidates, the target included (2–6; fewer when the clip has
    /// fewer objects).
    pub count: usize,
    /// Relative size spread of the candidates (each is the target's shape scaled by a factor
    /// in `[1 − size_jitter, 1]`, shrunk further only to keep clear of its neighbours), 0–0.5.
    pub size_jitter: f64,
}

/// The head turning toward the target before the hand moves (gaze leads the hand).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GazeLead {
    /// Range of the lead of the head turn's onset over the hand's movement onset (s).
    pub lead_s: [f64; 2],
    /// Range of the fraction of the angle to the target that the head turns (the eyes do the
    /// rest), 0–1.
    pub fraction: [f64; 2],
    /// Duration of the head turn (s).
    pub turn_s: f64,
}

/// A brief head turn toward another object and back (a look-ahead or checking glance).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Glance {
    /// Share of clips with a glance, 0–1.
    pub probability: f64,
    /// Range of the dwell time on the other object (s).
    pub dwell_s: [f64; 2],
    /// Fraction of the angle to the other object that the head turns, 0–1.
    pub fraction: f64,
    /// Duration of each of the two turns (s).
    pub turn_s: f64,
}

/// A slow walking (stepping) translation of the head over the whole clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Walk {
    /// Share of clips in which the wearer steps along, 0–1.
    pub probability: f64,
    /// Range of the horizontal speed (m/s).
    pub speed_mps: [f64; 2],
}

/// The tracked hand entering the view from the lower image border.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Enter {
    /// Share of clips in which the palm starts outside the image, 0–1.
    pub probability: f64,
    /// Range of the start's distance below the lower border, as a fraction of the image
    /// height.
    pub below: [f64; 2],
}

/// A standing object (a bottle or cup) the tracked hand passes behind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Occluder {
    /// Share of clips with a standing occluder placed over the reach path, 0–1.
    pub probability: f64,
    /// Range of its height (m).
    pub height_m: [f64; 2],
    /// Range of its radius (m).
    pub radius_m: [f64; 2],
}

/// Reaches of varied speed: the movement's durations scaled per clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Speed {
    /// Range of the movement-time factor (1 = the classic timing; > 1 slower).
    pub time_factor: [f64; 2],
}

/// A full stop of the hand during the reach.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pause {
    /// Share of clips whose reach pauses, 0–1.
    pub probability: f64,
    /// Range of the time the hand stands still (s).
    pub hold_s: [f64; 2],
    /// Duration of the slow-down into and out of the stop (s).
    pub ramp_s: f64,
}

/// The hand first heads fully for another object, then switches to the final target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Retarget {
    /// Share of clips whose reach changes target, 0–1.
    pub probability: f64,
    /// Range of the share of the first movement completed when the correction starts, 0–1.
    pub switch_at: [f64; 2],
}

/// The switches of the egocentric world; `None` turns a property off.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EgoBehaviour {
    /// Look-alike candidates, no marker on the target.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidates: Option<Candidates>,
    /// Gaze-led head turn toward the target.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaze: Option<GazeLead>,
    /// A glance toward another object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glance: Option<Glance>,
    /// A slow walking translation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walk: Option<Walk>,
    /// The hand entering from the lower border.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enter: Option<Enter>,
    /// A standing occluder over the reach path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub occluder: Option<Occluder>,
    /// Share of clips with a second (untracked) hand, replacing the classic 0.3, 0–1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub two_hands: Option<f64>,
    /// Varied reach speeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<Speed>,
    /// Pauses during the reach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pause: Option<Pause>,
    /// Mid-reach target switches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub retarget: Option<Retarget>,
}

impl EgoBehaviour {
    /// Every property off (an egocentric world that still looks classic, for turning one
    /// property on at a time).
    pub fn none() -> Self {
        Self::default()
    }

    /// Every property on with its default (the sources are in `docs/synth.md`).
    pub fn egocentric() -> Self {
        Self {
            candidates: Some(Candidates { count: 3, size_jitter: 0.1 }),
            gaze: Some(GazeLead { lead_s: [0.5, 1.0], fraction: [0.3, 0.7], turn_s: 0.4 }),
            glance: Some(Glance { probability: 0.3, dwell_s: [0.2, 0.4], fraction: 0.5, turn_s: 0.2 }),
            walk: Some(Walk { probability: 0.2, speed_mps: [0.05, 0.2] }),
            enter: Some(Enter { probability: 0.5, below: [0.05, 0.25] }),
            occluder: Some(Occluder { probability: 0.35, height_m: [0.12, 0.22], radius_m: [0.025, 0.04] }),
            two_hands: Some(0.5),
            speed: Some(Speed { time_factor: [0.75, 1.33] }),
            pause: Some(Pause { probability: 0.25, hold_s: [0.1, 0.3], ramp_s: 0.08 }),
            retarget: Some(Retarget { probability: 0.2, switch_at: [0.3, 0.6] }),
        }
    }

    /// The property names, in field order (for [`EgoBehaviour::only`]).
    pub const PROPERTIES: [&'static str; 10] = [
        "candidates",
        "gaze",
        "glance",
        "walk",
        "enter",
        "occluder",
        "two_hands",
        "speed",
        "pause",
        "retarget",
    ];

    /// Only the named properties on, with their defaults: `names` is a comma-separated list of
    /// [`EgoBehaviour::PROPERTIES`], e.g. `gaze,retarget`.
    pub fn only(names: &str) -> Result<Self, SynthError> {
        let all = Self::egocentric();
        let mut out = Self::none();
        for name in names.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "candidates" => out.candidates = all.candidates,
                "gaze" => out.gaze = all.gaze,
                "glance" => out.glance = all.glance,
                "walk" => out.walk = all.walk,
                "enter" => out.enter = all.enter,
                "occluder" => out.occluder = all.occluder,
                "two_hands" => out.two_hands = all.two_hands,
                "speed" => out.speed = all.speed,
                "pause" => out.pause = all.pause,
                "retarget" => out.retarget = all.retarget,
                _ => {
                    return Err(SynthError::Config(format!(
                        "--ego {names:?}: unknown property {name:?} (expected some of {})",
                        Self::PROPERTIES.join(",")
                    )))
                }
            }
        }
        Ok(out)
    }

    /// Check every value; the error names the field (`ego.gaze.lead_s`, …).
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |field: &str, why: String| Err(SynthError::Config(format!("ego.{field}: {why}")));
        let prob = |field: &str, p: f64| {
            if p.is_finite() && (0.0..=1.0).contains(&p) {
                Ok(())
            } else {
                bad(field, format!("{p} is not a probability in 0..=1"))
            }
        };
        let range = |field: &str, r: [f64; 2], lo: f64, hi: f64| {
            if r.iter().all(|v| v.is_finite() && *v >= lo && *v <= hi) && r[0] <= r[1] {
                Ok(())
            } else {
                bad(field, format!("[{}, {}] must be a range min <= max inside {lo}..={hi}", r[0], r[1]))
            }
        };
        let value = |field: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                bad(field, format!("{v} must be in {lo}..={hi}"))
            }
        };
        if let Some(c) = &self.candidates {
            if !(2..=6).contains(&c.count) {
                return bad("candidates.count", format!("{} must be in 2..=6", c.count));
            }
            value("candidates.size_jitter", c.size_jitter, 0.0, 0.5)?;
        }
        if let Some(g) = &self.gaze {
            range("gaze.lead_s", g.lead_s, 0.0, 3.0)?;
            range("gaze.fraction", g.fraction, 0.0, 1.0)?;
            value("gaze.turn_s", g.turn_s, 0.05, 2.0)?;
        }
        if let Some(g) = &self.glance {
            prob("glance.probability", g.probability)?;
            range("glance.dwell_s", g.dwell_s, 0.0, 2.0)?;
            value("glance.fraction", g.fraction, 0.0, 1.0)?;
            value("glance.turn_s", g.turn_s, 0.05, 1.0)?;
        }
        if let Some(w) = &self.walk {
            prob("walk.probability", w.probability)?;
            range("walk.speed_mps", w.speed_mps, 0.0, 0.5)?;
        }
        if let Some(e) = &self.enter {
            prob("enter.probability", e.probability)?;
            range("enter.below", e.below, 0.0, 0.5)?;
        }
        if let Some(o) = &self.occluder {
            prob("occluder.probability", o.probability)?;
            range("occluder.height_m", o.height_m, 0.03, 0.3)?;
            range("occluder.radius_m", o.radius_m, 0.01, 0.06)?;
        }
        if let Some(p) = self.two_hands {
            prob("two_hands", p)?;
        }
        if let Some(s) = &self.speed {
            range("speed.time_factor", s.time_factor, 0.25, 4.0)?;
        }
        if let Some(p) = &self.pause {
            prob("pause.probability", p.probability)?;
            range("pause.hold_s", p.hold_s, 0.0, 1.0)?;
            value("pause.ramp_s", p.ramp_s, 0.01, 0.5)?;
        }
        if let Some(r) = &self.retarget {
            prob("retarget.probability", r.probability)?;
            range("retarget.switch_at", r.switch_at, 0.0, 1.0)?;
        }
        Ok(())
    }
}

/// A smooth head rotation event: the head's yaw and pitch move by `(d_yaw, d_pitch)` with a
/// minimum-jerk profile from `start` over `turn` seconds and, when `back` is set, return over
/// `turn` seconds starting `back` seconds after `start`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeadTurn {
    /// Onset (s from the clip start).
    pub start: f64,
    /// Duration of the turn (s).
    pub turn: f64,
    /// Yaw change (rad, left positive).
    pub d_yaw: f64,
    /// Pitch change (rad, looking further down positive).
    pub d_pitch: f64,
    /// Time from the onset to the start of the return (s), for a glance.
    pub back: Option<f64>,
}

impl HeadTurn {
    /// The share of the turn done at time `t` (0 → 1, and back to 0 for a glance).
    pub fn profile(&self, t: f64) -> f64 {
        let out = min_jerk((t - self.start) / self.turn);
        match self.back {
            Some(b) => out - min_jerk((t - self.start - b) / self.turn),
            None => out,
        }
    }

    /// `(yaw, pitch)` offset at time `t`.
    pub fn offset(&self, t: f64) -> (f64, f64) {
        let s = self.profile(t);
        (self.d_yaw * s, self.d_pitch * s)
    }
}

/// The head yaw and pitch (rad) that look from `eye` straight at the plane point `p`
/// (the camera conventions of [`crate::CameraPose::from_head`]).
pub fn look_at(eye: [f64; 3], p: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (p[0] - eye[0], p[1] - eye[1]);
    ((-dx).atan2(dy), eye[2].atan2(dx.hypot(dy)))
}

/// The camera's yaw and pitch (rad) recovered from its optical axis.
pub fn yaw_pitch(pose: &crate::CameraPose) -> (f64, f64) {
    let f = pose.forward();
    ((-f[0]).atan2(f[1]), (-f[2]).atan2(f[0].hypot(f[1])))
}

/// A standing cylinder (a bottle or cup) on the plane: exact ray casting for rendering and
/// for the visibility ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cylinder {
    /// Centre of its base on the plane (m).
    pub base: [f64; 2],
    /// Radius (m).
    pub radius: f64,
    /// Height (m).
    pub height: f64,
    /// Colour, 0–255 RGB.
    pub colour: [f32; 3],
}

/// Where a ray hits a [`Cylinder`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderHit {
    /// Ray parameter of the hit (distance in units of the ray direction).
    pub t: f64,
    /// Outward surface normal at the hit (world).
    pub normal: [f64; 3],
}

impl Cylinder {
    /// First hit of the ray `o + t·d` (`t > 0`) with the side or the top disc.
    pub fn hit(&self, o: [f64; 3], d: [f64; 3]) -> Option<CylinderHit> {
        let mut best: Option<CylinderHit> = None;
        let mut keep = |t: f64, normal: [f64; 3]| {
            if t > 1e-9 && best.is_none_or(|b| t < b.t) {
                best = Some(CylinderHit { t, normal });
            }
        };
        // Side: |(o + t d)_xy − base|² = r².
        let (ox, oy) = (o[0] - self.base[0], o[1] - self.base[1]);
        let a = d[0] * d[0] + d[1] * d[1];
        if a > 1e-18 {
            let b = ox * d[0] + oy * d[1];
            let c = ox * ox + oy * oy - self.radius * self.radius;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / a;
                let z = o[2] + t * d[2];
                if (0.0..=self.height).contains(&z) {
                    let (x, y) = (ox + t * d[0], oy + t * d[1]);
                    keep(t, [x / self.radius, y / self.radius, 0.0]);
                }
            }
        }
        // Top disc at z = height.
        if d[2].abs() > 1e-18 {
            let t = (self.height - o[2]) / d[2];
            let (x, y) = (ox + t * d[0], oy + t * d[1]);
            if x * x + y * y <= self.radius * self.radius {
                keep(t, [0.0, 0.0, 1.0]);
            }
        }
        best
    }

    /// Whether the cylinder hides the world point `p` from the camera centre `eye` (it lies on
    /// the segment between them).
    pub fn hides(&self, eye: [f64; 3], p: [f64; 3]) -> bool {
        let d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
        self.hit(eye, d).is_some_and(|h| h.t < 1.0)
    }
}

/// The movement clock of a pause: real time with a full stop,
/// `τ(t) = t − r·[F((t − t_p)/r) − F((t − t_p − r − h)/r)]`, where `F` is the integral of the
/// minimum-jerk profile (`F(x) = 2.5x⁴ − 3x⁵ + x⁶` on `[0, 1]`, `x − 0.5` beyond): the clock's
/// rate falls smoothly from 1 to 0 over `r`, stays 0 for `h`, and rises back over `r`. The
/// total delay is `r + h`.
pub fn pause_clock(t: f64, start: f64, ramp: f64, hold: f64) -> f64 {
    let f = |x: f64| {
        if x <= 0.0 {
            0.0
        } else if x >= 1.0 {
            x - 0.5
        } else {
            x * x * x * x * (2.5 + x * (-3.0 + x))
        }
    };
    t - ramp * (f((t - start) / ramp) - f((t - start - ramp - hold) / ramp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_bad_values_name_their_field() {
        assert!(EgoBehaviour::egocentric().validate().is_ok());
        assert!(EgoBehaviour::none().validate().is_ok());
        let mut b = EgoBehaviour::egocentric();
        b.gaze.as_mut().unwrap().lead_s = [1.0, 0.5];
        assert!(b.validate().unwrap_err().to_string().contains("ego.gaze.lead_s"));
        let mut b = EgoBehaviour::egocentric();
        b.two_hands = Some(f64::NAN);
        assert!(b.validate().unwrap_err().to_string().contains("ego.two_hands"));
        let mut b = EgoBehaviour::egocentric();
        b.candidates.as_mut().unwrap().count = 9;
        assert!(b.validate().unwrap_err().to_string().contains("ego.candidates.count"));
        assert!(WorldPreset::parse("nope").is_err());
        let only = EgoBehaviour::only("gaze, retarget").unwrap();
        assert!(only.gaze.is_some() && only.retarget.is_some() && only.candidates.is_none());
        assert!(EgoBehaviour::only("gaze,teleport").unwrap_err().to_string().contains("teleport"));
        assert_eq!(WorldPreset::parse("Egocentric").unwrap(), WorldPreset::Egocentric);
    }

    #[test]
    fn pause_clock_stops_and_delays_by_ramp_plus_hold() {
        let (s, r, h) = (0.3, 0.08, 0.2);
        assert_eq!(pause_clock(0.1, s, r, h), 0.1);
        let mid = s + r + h / 2.0;
        let rate = (pause_clock(mid + 1e-4, s, r, h) - pause_clock(mid - 1e-4, s, r, h)) / 2e-4;
        assert!(rate.abs() < 1e-9);
        assert!((pause_clock(2.0, s, r, h) - (2.0 - r - h)).abs() < 1e-12);
        let mut prev = f64::MIN;
        for i in 0..2000 {
            let c = pause_clock(i as f64 * 1e-3, s, r, h);
            assert!(c >= prev - 1e-15);
            prev = c;
        }
    }

    #[test]
    fn cylinder_hides_points_behind_it() {
        let c = Cylinder { base: [0.0, 0.3], radius: 0.03, height: 0.2, colour: [0.0; 3] };
        let eye = [0.0, 0.0, 0.5];
        assert!(c.hides(eye, [0.0, 0.45, 0.0]));
        assert!(!c.hides(eye, [0.0, 0.2, 0.0]));
        assert!(!c.hides(eye, [0.2, 0.45, 0.0]));
        let (yaw, pitch) = look_at(eye, [0.0, 0.5]);
        assert!(yaw.abs() < 1e-12 && (pitch - 45f64.to_radians()).abs() < 1e-12);
    }
}

/// The head turn toward the target in one clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GazeTruth {
    /// Onset of the head turn (s).
    pub onset_s: f64,
    /// Its lead over the hand's movement onset (s): the drawn lead, capped at 45 % of the clip.
    pub lead_s: f64,
    /// Share of the angle to the target the head turns.
    pub fraction: f64,
}

/// A glance of one clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GlanceTruth {
    /// Onset of the turn away (s).
    pub onset_s: f64,
    /// Index of the glanced-at object in [`crate::SynthClip::objects`].
    pub object: usize,
    /// The glanced-at object's centre on the plane (m).
    pub object_plane: [f64; 2],
}

/// What the egocentric behaviours did in one clip (absent in the classic world).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EgoTruth {
    /// Per frame: the tracked point is inside the image but hidden by the occluder or by the
    /// other hand drawn over it.
    pub occluded: Vec<bool>,
    /// Indices of the look-alike candidates in [`crate::SynthClip::objects`] (the target, 0,
    /// first); empty without [`EgoBehaviour::candidates`].
    pub candidates: Vec<usize>,
    /// Onset of the reach (s).
    pub hand_onset_s: f64,
    /// The gaze-led head turn.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaze: Option<GazeTruth>,
    /// The glance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub glance: Option<GlanceTruth>,
    /// The walking velocity (m/s on the plane).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walk_mps: Option<[f64; 2]>,
    /// The palm started below the lower border.
    pub entered: bool,
    /// The standing occluder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub occluder: Option<Cylinder>,
    /// A second hand is drawn.
    pub second_hand: bool,
    /// Movement-time factor applied to the reach (1 = classic timing).
    pub time_factor: f64,
    /// `[start, delay]` of the pause (s): the clock stops around `start`, delaying the reach
    /// by `delay`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pause: Option<[f64; 2]>,
    /// The first target's centre on the plane (m), when the reach switched target.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_target: Option<[f64; 2]>,
}
