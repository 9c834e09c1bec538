//! The rotated square a hand model looks at, in frame pixels, and the two ways MediaPipe
//! derives it: from a palm detection (wrist → middle-finger base upright, enlarged 2.6×) and
//! from the previous frame's landmarks (enlarged 2×).

use crate::crop::Affine;
use std::f32::consts::PI;

/// A rotated rectangle in frame pixels: centre, size and rotation (radians; positive turns the
/// rectangle's up axis clockwise on screen, y pointing down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    /// Centre x (pixels).
    pub cx: f32,
    /// Centre y (pixels).
    pub cy: f32,
    /// Width (pixels).
    pub width: f32,
    /// Height (pixels).
    pub height: f32,
    /// Rotation (radians).
    pub rotation: f32,
}

/// Wraps an angle into `[-π, π)`.
pub fn wrap_angle(a: f32) -> f32 {
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

/// The rotation that makes the direction `from → to` point up (MediaPipe's target angle 90°).
pub fn upright_rotation(from: (f32, f32), to: (f32, f32)) -> f32 {
    wrap_angle(PI / 2.0 - (-(to.1 - from.1)).atan2(to.0 - from.0))
}

impl Roi {
    /// Frame pixel of a point given as a fraction `(x, y)` of this rectangle (0.5, 0.5 = centre).
    pub fn to_frame(&self, x: f32, y: f32) -> (f32, f32) {
        let (s, c) = self.rotation.sin_cos();
        let (dx, dy) = ((x - 0.5) * self.width, (y - 0.5) * self.height);
        (self.cx + c * dx - s * dy, self.cy + s * dx + c * dy)
    }

    /// The map from the pixels of a `size`×`size` crop of this rectangle to frame pixels.
    pub fn crop_affine(&self, size: usize) -> Affine {
        let (s, c) = self.rotation.sin_cos();
        let (sx, sy) = (self.width / size as f32, self.height / size as f32);
        // frame = centre + R · ((u/size − ½)·w, (v/size − ½)·h)
        let (ox, oy) = (-0.5 * self.width, -0.5 * self.height);
        Affine { m: [c * sx, -s * sy, self.cx + c * ox - s * oy, s * sx, c * sy, self.cy + s * ox + c * oy] }
    }

    /// MediaPipe's rect transformation: shift along the rectangle's own axes (fractions of its
    /// size), make it square on its long side, then scale.
    pub fn transformed(&self, scale: f32, shift_x: f32, shift_y: f32) -> Roi {
        let (s, c) = self.rotation.sin_cos();
        let (dx, dy) = (self.width * shift_x, self.height * shift_y);
        let long = self.width.max(self.height);
        Roi {
            cx: self.cx + c * dx - s * dy,
            cy: self.cy + s * dx + c * dy,
            width: long * scale,
            height: long * scale,
            rotation: self.rotation,
        }
    }

    /// The axis-aligned bounds `(x0, y0, x1, y1)` of the (unrotated) rectangle, as MediaPipe's
    /// association compares them.
    pub fn bounds(&self) -> [f32; 4] {
        [
            self.cx - self.width / 2.0,
            self.cy - self.height / 2.0,
            self.cx + self.width / 2.0,
            self.cy + self.height / 2.0,
        ]
    }

    /// The landmark model's input square for a palm: the palm box with its rotation, shifted
    /// half a box towards the fingers, squared and enlarged 2.6×. `bbox` is `(x0, y0, x1, y1)`;
    /// `wrist` and `middle_base` are the detector's keypoints 0 and 2.
    pub fn from_palm(bbox: [f32; 4], wrist: (f32, f32), middle_base: (f32, f32)) -> Roi {
        let raw = Roi {
            cx: (bbox[0] + bbox[2]) / 2.0,
            cy: (bbox[1] + bbox[3]) / 2.0,
            width: bbox[2] - bbox[0],
            height: bbox[3] - bbox[1],
            rotation: upright_rotation(wrist, middle_base),
        };
        raw.transformed(2.6, 0.0, -0.5)
    }

    /// The next frame's square from this frame's 21 landmarks (pixels): the box of the palm and
    /// finger-base landmarks in the hand's own upright frame (wrist towards the finger bases
    /// pointing up), squared and enlarged 2×.
    pub fn from_landmarks(points: &[[f32; 3]; 21]) -> Roi {
        const PARTIAL: [usize; 12] = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18];
        // Direction wrist → the mean of the middle finger's base and of the index and ring
        // bases' midpoint (MediaPipe's landmarks-to-rect rotation).
        let mid = |k: usize| ((points[5][k] + points[13][k]) / 2.0 + points[9][k]) / 2.0;
        let rotation = upright_rotation((points[0][0], points[0][1]), (mid(0), mid(1)));
        let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for &i in &PARTIAL {
            x0 = x0.min(points[i][0]);
            x1 = x1.max(points[i][0]);
            y0 = y0.min(points[i][1]);
            y1 = y1.max(points[i][1]);
        }
        let (ax, ay) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        // The same points in a frame turned by −rotation about (ax, ay).
        let (s, c) = (-rotation).sin_cos();
        let (mut rx0, mut ry0, mut rx1, mut ry1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for &i in &PARTIAL {
            let (dx, dy) = (points[i][0] - ax, points[i][1] - ay);
            let (rx, ry) = (c * dx - s * dy, s * dx + c * dy);
            rx0 = rx0.min(rx);
            rx1 = rx1.max(rx);
            ry0 = ry0.min(ry);
            ry1 = ry1.max(ry);
        }
        let (mx, my) = ((rx0 + rx1) / 2.0, (ry0 + ry1) / 2.0);
        let (s, c) = rotation.sin_cos();
        let raw = Roi {
            cx: ax + c * mx - s * my,
            cy: ay + s * mx + c * my,
            width: rx1 - rx0,
            height: ry1 - ry0,
            rotation,
        };
        raw.transformed(2.0, 0.0, -0.1)
    }
}

/// Intersection over union of two axis-aligned boxes `(x0, y0, x1, y1)`.
pub fn iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_hand_pointing_up_needs_no_rotation() {
        assert!(upright_rotation((10.0, 50.0), (10.0, 20.0)).abs() < 1e-6);
        // Fingers to the right: the square turns by +90° (clockwise on screen).
        assert!((upright_rotation((10.0, 50.0), (40.0, 50.0)) - PI / 2.0).abs() < 1e-6);
    }

    #[test]
    fn the_crop_map_agrees_with_to_frame() {
        let r = Roi { cx: 100.0, cy: 80.0, width: 60.0, height: 60.0, rotation: 0.7 };
        let a = r.crop_affine(224);
        for (u, v) in [(0.0, 0.0), (224.0, 0.0), (112.0, 112.0), (30.0, 200.0)] {
            let (x, y) = a.apply(u, v);
            let (ex, ey) = r.to_frame(u / 224.0, v / 224.0);
            assert!((x - ex).abs() < 1e-3 && (y - ey).abs() < 1e-3);
        }
    }

    #[test]
    fn the_shift_follows_the_rotation() {
        // Shifting by half the height towards the square's own top lands on its top edge's
        // midpoint, wherever the rotation turned that edge.
        let r = Roi { cx: 0.0, cy: 0.0, width: 10.0, height: 10.0, rotation: PI / 2.0 };
        let t = r.transformed(1.0, 0.0, -0.5);
        let (ux, uy) = r.to_frame(0.5, 0.0);
        assert!((t.cx - ux).abs() < 1e-4 && (t.cy - uy).abs() < 1e-4);
    }

    proptest! {
        #[test]
        fn angles_wrap_into_range(a in -100.0f32..100.0) {
            let n = wrap_angle(a);
            prop_assert!((-PI..PI + 1e-5).contains(&n));
            prop_assert!(((n - a) / (2.0 * PI)).fract().abs() < 1e-3 || ((n - a) / (2.0 * PI)).fract().abs() > 1.0 - 1e-3);
        }

        #[test]
        fn landmark_rois_contain_their_hand(cx in 50.0f32..500.0, cy in 50.0f32..500.0,
                                            rot in -3.0f32..3.0, size in 10.0f32..100.0) {
            // A synthetic hand: points on a grid, wrist below the middle-finger base.
            let mut pts = [[0f32; 3]; 21];
            let (s, c) = rot.sin_cos();
            for (i, p) in pts.iter_mut().enumerate() {
                let (gx, gy) = (((i % 5) as f32 - 2.0) * size / 4.0, -((i / 5) as f32) * size / 4.0 + size / 2.0);
                *p = [cx + c * gx - s * gy, cy + s * gx + c * gy, 0.0];
            }
            let roi = Roi::from_landmarks(&pts);
            prop_assert!(roi.width >= size * 0.9 && (roi.width - roi.height).abs() < 1e-3);
            for p in &pts {
                prop_assert!(((p[0] - roi.cx).powi(2) + (p[1] - roi.cy).powi(2)).sqrt() <= roi.width);
            }
        }

        #[test]
        fn iou_is_symmetric_and_bounded(a in proptest::array::uniform4(0.0f32..100.0), b in proptest::array::uniform4(0.0f32..100.0)) {
            let fix = |v: [f32; 4]| [v[0].min(v[2]), v[1].min(v[3]), v[0].max(v[2]) + 1.0, v[1].max(v[3]) + 1.0];
            let (a, b) = (fix(a), fix(b));
            let (x, y) = (iou(a, b), iou(b, a));
            prop_assert!((x - y).abs() < 1e-6 && (0.0..=1.0 + 1e-6).contains(&x));
            prop_assert!((iou(a, a) - 1.0).abs() < 1e-5);
        }
    }
}
