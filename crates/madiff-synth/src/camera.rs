//! Pinhole camera over the workspace plane, and the exact plane-induced homographies between
//! its frames.
//!
//! World frame: the workspace plane is `z = 0`, `x` right, `y` away from the wearer, `z` up.
//! Camera frame (OpenCV / EgoPAT3D-DT `traj3d`): `X` right, `Y` down,
//! `Z` forward.

use crate::linalg::{self, Mat3, Vec3};
use madiff_linalg::homography;

/// Pinhole intrinsics in pixels; [`Intrinsics::egopat_scaled`] gives the synthetic frames the
/// field of view of EgoPAT3D-DT's camera.
pub use madiff_data::usst::Intrinsics;

/// A camera pose: world → camera rotation and the camera centre in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Rotation taking world vectors into camera coordinates (`p_c = R (P − C)`).
    pub world_to_cam: Mat3,
    /// Camera centre `C` in world coordinates (metres).
    pub centre: Vec3,
}

/// Camera axes when looking horizontally along world `+y`: rows are camera X, Y, Z in world
/// coordinates (X = world x, Y = −world z, Z = world y).
const LEVEL_LOOK: Mat3 = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];

impl CameraPose {
    /// A head camera at `centre` with yaw (left turn positive, about world `z`), pitch (looking
    /// down positive, about the camera's X axis) and roll (about its optical axis), radians.
    pub fn from_head(centre: Vec3, yaw: f64, pitch: f64, roll: f64) -> Self {
        // Camera-to-world: yaw the level camera about world z, then pitch about its own X axis
        // (a positive rotation about camera X turns Z toward −Y, i.e. up, so look down = −pitch),
        // then roll about its own Z axis.
        let cam_to_world = linalg::matmul(
            &linalg::rot_z(yaw),
            &linalg::matmul(
                &linalg::transpose(&LEVEL_LOOK),
                &linalg::matmul(&linalg::rot_x(-pitch), &linalg::rot_z(roll)),
            ),
        );
        Self { world_to_cam: linalg::transpose(&cam_to_world), centre }
    }

    /// World point → camera coordinates (metres, X right, Y down, Z forward).
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        linalg::matvec(&self.world_to_cam, linalg::sub(p, self.centre))
    }

    /// Camera coordinates → world point.
    pub fn to_world(&self, p: Vec3) -> Vec3 {
        linalg::add(linalg::matvec(&linalg::transpose(&self.world_to_cam), p), self.centre)
    }

    /// The optical axis (camera Z) in world coordinates.
    pub fn forward(&self) -> Vec3 {
        self.world_to_cam[2]
    }

    /// Homography taking plane points `(x, y, 1)` (world `z = 0`) to homogeneous pixels:
    /// `H = K [r1 r2 t]` with `t = −R C` (Hartley & Zisserman §8.1.1, the plane-to-image
    /// homography of a pinhole camera).
    pub fn plane_to_image(&self, k: &Intrinsics) -> Mat3 {
        let r = &self.world_to_cam;
        let t = linalg::scale(linalg::matvec(r, self.centre), -1.0);
        let m = [[r[0][0], r[0][1], t[0]], [r[1][0], r[1][1], t[1]], [r[2][0], r[2][1], t[2]]];
        linalg::matmul(&k.matrix(), &m)
    }

    /// Rigid transform (4×4, row-major) taking points of camera `self` into camera `prev`:
    /// the EgoPAT3D-DT odometry convention (element t maps camera t into camera t−1).
    pub fn odometry_into(&self, prev: &CameraPose) -> [[f64; 4]; 4] {
        let r = linalg::matmul(&prev.world_to_cam, &linalg::transpose(&self.world_to_cam));
        let t = linalg::matvec(&prev.world_to_cam, linalg::sub(self.centre, prev.centre));
        [
            [r[0][0], r[0][1], r[0][2], t[0]],
            [r[1][0], r[1][1], r[1][2], t[1]],
            [r[2][0], r[2][1], r[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// Pixel of a world point, or `None` when it lies behind (or on) the camera plane.
pub fn project(pose: &CameraPose, k: &Intrinsics, p: Vec3) -> Option<[f64; 2]> {
    let c = pose.to_camera(p);
    if c[2] <= 1e-6 {
        return None;
    }
    Some([k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy])
}

/// The plane point `(x, y)` seen at pixel `px`, or `None` when that ray misses the plane
/// (points at or above the horizon).
pub fn backproject_to_plane(pose: &CameraPose, k: &Intrinsics, px: [f64; 2]) -> Option<[f64; 2]> {
    let inv = homography::invert(&pose.plane_to_image(k))?;
    let q = linalg::matvec(&inv, [px[0], px[1], 1.0]);
    if q[2] <= 1e-12 {
        return None;
    }
    Some([q[0] / q[2], q[1] / q[2]])
}

/// Homography mapping pixels of frame `k` into frame 0 (the canvas), exactly, for points on the
/// plane: `H_{k→0} = H_0 · H_k⁻¹` with `H_i` the plane-to-image map of frame `i` — the same
/// matrix as `K (R − t nᵀ/d) K⁻¹` for the relative pose. Normalised to `H[2][2] = 1`; the
/// direction matches the official motion features (frame → canvas).
pub fn frame_to_canvas(canvas: &CameraPose, frame: &CameraPose, k: &Intrinsics) -> Option<Mat3> {
    let inv = homography::invert(&frame.plane_to_image(k))?;
    Some(homography::scale_to_unit_corner(&linalg::matmul(&canvas.plane_to_image(k), &inv)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use madiff_linalg::homography::apply as apply_homography;

    fn pose_a() -> CameraPose {
        CameraPose::from_head([0.02, -0.05, 0.55], 0.05, 0.95, 0.03)
    }
    fn pose_b() -> CameraPose {
        CameraPose::from_head([0.06, -0.02, 0.52], -0.12, 0.85, -0.02)
    }

    #[test]
    fn looking_down_means_forward_axis_points_down() {
        let p = CameraPose::from_head([0.0, 0.0, 0.5], 0.0, 0.9, 0.0);
        let f = p.forward();
        assert!(f[2] < -0.7 && f[1] > 0.5, "{f:?}");
        // Camera Y (down in the image) has a negative world z component.
        assert!(p.world_to_cam[1][2] < 0.0);
    }

    #[test]
    fn plane_homography_equals_projection() {
        let k = Intrinsics::egopat_scaled(320, 180);
        let pose = pose_a();
        let h = pose.plane_to_image(&k);
        for p in [[0.0, 0.3], [0.12, 0.5], [-0.2, 0.25]] {
            let a = project(&pose, &k, [p[0], p[1], 0.0]).unwrap();
            let b = apply_homography(&h, p).unwrap();
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
            let back = backproject_to_plane(&pose, &k, a).unwrap();
            assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
        }
    }

    #[test]
    fn frame_to_canvas_maps_the_same_plane_point() {
        let k = Intrinsics::egopat_scaled(320, 180);
        let (a, b) = (pose_a(), pose_b());
        let h = frame_to_canvas(&a, &b, &k).unwrap();
        let p = [0.07, 0.4, 0.0];
        let in_b = project(&b, &k, p).unwrap();
        let in_a = project(&a, &k, p).unwrap();
        let mapped = apply_homography(&h, in_b).unwrap();
        assert!((mapped[0] - in_a[0]).abs() < 1e-8 && (mapped[1] - in_a[1]).abs() < 1e-8);
    }

    #[test]
    fn odometry_maps_camera_points_into_previous_camera() {
        let (prev, cur) = (pose_a(), pose_b());
        let t = cur.odometry_into(&prev);
        let world = [0.1, 0.3, 0.02];
        let pc = cur.to_camera(world);
        let pp = prev.to_camera(world);
        for i in 0..3 {
            let v = t[i][0] * pc[0] + t[i][1] * pc[1] + t[i][2] * pc[2] + t[i][3];
            assert!((v - pp[i]).abs() < 1e-12);
        }
        let back = cur.to_world(pc);
        assert!(linalg::norm(linalg::sub(back, world)) < 1e-12);
    }
}
