//! Flat objects lying on the workspace plane: shapes as signed distance functions, colours,
//! the target's marker, shading and drop shadows. Everything here lives on the plane, so a
//! frame → canvas homography maps objects exactly.

use serde::{Deserialize, Serialize};

/// Object outline (sizes in metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A disc of radius `r` (cups, plates seen from above).
    Disc {
        /// Radius.
        r: f64,
    },
    /// A rounded rectangle of half sizes `hx`, `hy` (boxes, books, bars).
    Box {
        /// Half width along the object's x axis.
        hx: f64,
        /// Half height along the object's y axis.
        hy: f64,
    },
    /// An equilateral triangle of inradius `r` (unseen family).
    Triangle {
        /// Inradius.
        r: f64,
    },
    /// A plus sign: two crossed bars, half length `half`, half width `arm` (unseen family).
    Cross {
        /// Half length of each bar.
        half: f64,
        /// Half width of each bar.
        arm: f64,
    },
}

impl Shape {
    /// Signed distance (m) in the object's own frame: negative inside.
    pub fn sdf(&self, p: [f64; 2]) -> f64 {
        match *self {
            Shape::Disc { r } => (p[0] * p[0] + p[1] * p[1]).sqrt() - r,
            Shape::Box { hx, hy } => rounded_box(p, hx, hy, 0.006f64.min(hx.min(hy) * 0.5)),
            Shape::Triangle { r } => {
                // Intersection of three half-planes at distance r from the centre.
                (0..3)
                    .map(|i| {
                        let a = std::f64::consts::FRAC_PI_2 + i as f64 * std::f64::consts::TAU / 3.0;
                        p[0] * a.cos() + p[1] * a.sin() - r
                    })
                    .fold(f64::MIN, f64::max)
            }
            Shape::Cross { half, arm } => {
                rounded_box(p, half, arm, 0.003).min(rounded_box(p, arm, half, 0.003))
            }
        }
    }

    /// Radius of a disc around the centre containing the whole shape.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            Shape::Disc { r } => r,
            Shape::Box { hx, hy } => (hx * hx + hy * hy).sqrt(),
            Shape::Triangle { r } => 2.0 * r,
            Shape::Cross { half, arm } => (half * half + arm * arm).sqrt(),
        }
    }

    /// The same outline scaled by `f`.
    pub fn scaled(&self, f: f64) -> Shape {
        match *self {
            Shape::Disc { r } => Shape::Disc { r: r * f },
            Shape::Box { hx, hy } => Shape::Box { hx: hx * f, hy: hy * f },
            Shape::Triangle { r } => Shape::Triangle { r: r * f },
            Shape::Cross { half, arm } => Shape::Cross { half: half * f, arm: arm * f },
        }
    }

    /// The shape family (`disc`, `box`, `triangle`, `cross`): outlines of one family differ
    /// only in size and proportions.
    pub fn family(&self) -> &'static str {
        match self {
            Shape::Disc { .. } => "disc",
            Shape::Box { .. } => "box",
            Shape::Triangle { .. } => "triangle",
            Shape::Cross { .. } => "cross",
        }
    }

    /// Radius of the largest disc around the centre inside the shape (marker size).
    pub fn inner_radius(&self) -> f64 {
        match *self {
            Shape::Disc { r } => r,
            Shape::Box { hx, hy } => hx.min(hy),
            Shape::Triangle { r } => r,
            Shape::Cross { arm, .. } => arm,
        }
    }
}

fn rounded_box(p: [f64; 2], hx: f64, hy: f64, round: f64) -> f64 {
    let qx = p[0].abs() - (hx - round);
    let qy = p[1].abs() - (hy - round);
    let outside = (qx.max(0.0).powi(2) + qy.max(0.0).powi(2)).sqrt();
    outside + qx.max(qy).min(0.0) - round
}

/// A visible decoration identifying (or not) an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Marker {
    /// Plain surface.
    None,
    /// A darker stripe across the object (distractors).
    Stripe,
    /// A white ring with a dark centre dot: only the target carries it.
    TargetRing,
}

/// One object on the plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Outline.
    pub shape: Shape,
    /// Base colour, 0–255 RGB.
    pub colour: [f32; 3],
    /// Centre on the plane (m), at the clip start.
    pub centre: [f64; 2],
    /// Rotation about the plane normal (rad).
    pub angle: f64,
    /// Decoration.
    pub marker: Marker,
}

/// Direction the light comes from, as the plane offset of a shadow per metre of height.
const SHADOW_OFFSET: [f64; 2] = [0.35, -0.25];
/// Height of the flat objects (m), sets the drop shadow length.
const OBJECT_HEIGHT: f64 = 0.03;

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Object {
    /// The point `p` (world plane) in this object's frame, with the object displaced by `shift`.
    fn local(&self, p: [f64; 2], shift: [f64; 2], turn: f64) -> [f64; 2] {
        let d = [p[0] - self.centre[0] - shift[0], p[1] - self.centre[1] - shift[1]];
        let (s, c) = (self.angle + turn).sin_cos();
        [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
    }

    /// Signed distance of world plane point `p` to the object displaced by `shift`, turned by
    /// `turn`.
    pub fn sdf(&self, p: [f64; 2], shift: [f64; 2], turn: f64) -> f64 {
        self.shape.sdf(self.local(p, shift, turn))
    }

    /// Radius (m) of the plane disc around the (displaced) centre outside which [`Self::shade`]
    /// leaves the plane colour unchanged, for a pixel footprint up to `footprint`.
    pub fn influence_radius(&self, footprint: f64) -> f64 {
        self.shape.bounding_radius() + OBJECT_HEIGHT * 0.5 + footprint + 0.02
    }

    /// Composite this object (displaced by `shift`, turned by `turn`) and its drop shadow over
    /// the plane colour `under` at plane point `p`; `footprint` is the pixel size on the plane
    /// (m), used as the anti-aliasing width.
    pub fn shade(
        &self,
        p: [f64; 2],
        footprint: f64,
        shift: [f64; 2],
        turn: f64,
        under: [f32; 3],
    ) -> [f32; 3] {
        let reach = self.influence_radius(footprint);
        let dx = p[0] - self.centre[0] - shift[0];
        let dy = p[1] - self.centre[1] - shift[1];
        if dx * dx + dy * dy > reach * reach {
            return under;
        }
        let aa = footprint.max(1e-4);
        // Drop shadow: the outline moved away from the light, soft-edged.
        let sp = [p[0] - SHADOW_OFFSET[0] * OBJECT_HEIGHT, p[1] - SHADOW_OFFSET[1] * OBJECT_HEIGHT];
        let sd = self.sdf(sp, shift, turn);
        let shadow = 1.0 - 0.45 * (1.0 - smoothstep(-0.004, 0.008 + aa, sd));
        let mut out = [under[0] * shadow as f32, under[1] * shadow as f32, under[2] * shadow as f32];
        let q = self.local(p, shift, turn);
        let d = self.shape.sdf(q);
        let cover = 1.0 - smoothstep(-aa * 0.5, aa * 0.5, d);
        if cover <= 0.0 {
            return out;
        }
        // Bevelled rim: darker toward the outline, lit from the light side.
        let bevel = 0.65 + 0.35 * smoothstep(0.0, 0.006, -d);
        let lit = 1.0
            + 0.12
                * (-(q[0] * SHADOW_OFFSET[0] + q[1] * SHADOW_OFFSET[1]) / self.shape.bounding_radius())
                    .clamp(-1.0, 1.0);
        let mut c = [self.colour[0] as f64, self.colour[1] as f64, self.colour[2] as f64];
        let ir = self.shape.inner_radius();
        match self.marker {
            Marker::None => {}
            Marker::Stripe => {
                let s = 1.0 - smoothstep(ir * 0.16 - aa, ir * 0.16 + aa, q[1].abs());
                for v in c.iter_mut() {
                    *v *= 1.0 - 0.45 * s;
                }
            }
            Marker::TargetRing => {
                let r = (q[0] * q[0] + q[1] * q[1]).sqrt();
                let ring = smoothstep(ir * 0.38 - aa, ir * 0.38 + aa, r)
                    * (1.0 - smoothstep(ir * 0.62 - aa, ir * 0.62 + aa, r));
                let dot = 1.0 - smoothstep(ir * 0.2 - aa, ir * 0.2 + aa, r);
                for v in c.iter_mut() {
                    *v = *v * (1.0 - ring) + 245.0 * ring;
                    *v = *v * (1.0 - dot) + 25.0 * dot;
                }
            }
        }
        let k = (bevel * lit) as f32;
        let cover = cover as f32;
        for i in 0..3 {
            out[i] = out[i] * (1.0 - cover) + (c[i] as f32 * k).min(255.0) * cover;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sdf_signs_and_bounds() {
        let shapes = [
            Shape::Disc { r: 0.04 },
            Shape::Box { hx: 0.05, hy: 0.03 },
            Shape::Triangle { r: 0.03 },
            Shape::Cross { half: 0.05, arm: 0.015 },
        ];
        for s in shapes {
            assert!(s.sdf([0.0, 0.0]) < 0.0, "{s:?}: centre inside");
            let b = s.bounding_radius();
            for i in 0..36 {
                let a = i as f64 * 10f64.to_radians();
                assert!(s.sdf([1.01 * b * a.cos(), 1.01 * b * a.sin()]) > -1e-9, "{s:?}: outside bound");
                let ir = s.inner_radius();
                assert!(s.sdf([0.99 * ir * a.cos(), 0.99 * ir * a.sin()]) < 1e-9, "{s:?}: inner disc");
            }
        }
    }

    #[test]
    fn target_ring_is_visible_and_shifts_with_the_object() {
        let o = Object {
            shape: Shape::Disc { r: 0.04 },
            colour: [200.0, 30.0, 30.0],
            centre: [0.1, 0.4],
            angle: 0.0,
            marker: Marker::TargetRing,
        };
        let under = [100.0, 100.0, 100.0];
        let ring = o.shade([0.1 + 0.02, 0.4], 0.001, [0.0, 0.0], 0.0, under);
        assert!(ring[1] > 200.0, "white ring {ring:?}");
        let body = o.shade([0.1 + 0.035, 0.4], 0.001, [0.0, 0.0], 0.0, under);
        assert!(body[0] > 2.0 * body[1], "red body {body:?}");
        let moved = o.shade([0.2 + 0.02, 0.4], 0.001, [0.1, 0.0], 0.0, under);
        assert_eq!(ring, moved);
        assert_eq!(o.shade([0.6, 0.9], 0.001, [0.0, 0.0], 0.0, under), under);
    }
}
