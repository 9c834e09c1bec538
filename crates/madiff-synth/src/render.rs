//! Rendering one frame: inverse-warp the table texture and the flat objects through the
//! frame's plane homography (bilinear / trilinear sampling), then cast the hands' shadows and
//! draw the hands on top (and, in the egocentric world, a standing occluder over them).

use crate::camera::{CameraPose, Intrinsics};
use crate::ego::Cylinder;
use crate::hand::{self, Canvas, Capsule};
use crate::linalg;
use crate::objects::Object;
use crate::texture::PlaneTexture;
use image::RgbImage;
use madiff_linalg::homography;

/// Per-recording lighting of the table: a broad light pool on a dim ambient, and a colour cast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableLight {
    /// Centre of the light pool on the plane (m).
    pub centre: [f64; 2],
    /// Radius of the light pool (m).
    pub radius: f64,
    /// Brightness far from the pool.
    pub ambient: f32,
    /// Extra brightness at the pool centre.
    pub pool: f32,
    /// Per-channel colour cast of the light.
    pub tint: [f32; 3],
}

impl TableLight {
    #[inline]
    fn gain(&self, x: f64, y: f64) -> f32 {
        let dx = x - self.centre[0];
        let dy = y - self.centre[1];
        // A smooth bell (1 + d²/r²)⁻², cheaper than a Gaussian and as soft.
        let q = 1.0 + (dx * dx + dy * dy) / (self.radius * self.radius);
        let g = (1.0 / (q * q)) as f32;
        self.ambient + self.pool * g
    }
}

/// Everything drawn in one frame.
pub struct FrameScene<'a> {
    /// Table texture.
    pub texture: &'a PlaneTexture,
    /// Table lighting.
    pub light: TableLight,
    /// Objects at their initial placement.
    pub objects: &'a [Object],
    /// Index of the target in `objects`.
    pub target: usize,
    /// Displacement and rotation of the target in this frame.
    pub target_motion: ([f64; 2], f64),
    /// Hand capsules, in drawing order (farther hand first).
    pub hands: Vec<Vec<Capsule>>,
    /// A standing object drawn over the hands (egocentric world).
    pub occluder: Option<Cylinder>,
}

/// Draw a standing cylinder by casting the ray of every pixel centre in its image box: a pixel
/// shows it exactly when [`Cylinder::hit`] finds it (no anti-aliasing, so the visibility
/// ground truth and the pixels agree).
fn draw_cylinder(canvas: &mut Canvas, pose: &CameraPose, k: &Intrinsics, c: &Cylinder) {
    let (w, h) = (canvas.w, canvas.h);
    let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    for i in 0..16 {
        let a = i as f64 * std::f64::consts::TAU / 16.0;
        // A circumscribed 16-gon (radius r / cos(π/16)) at the bottom and the top.
        let r = c.radius / (std::f64::consts::PI / 16.0).cos();
        for z in [0.0, c.height] {
            match crate::camera::project(pose, k, [c.base[0] + r * a.cos(), c.base[1] + r * a.sin(), z]) {
                Some(q) => b = [b[0].min(q[0]), b[1].max(q[0]), b[2].min(q[1]), b[3].max(q[1])],
                None => b = [0.0, w as f64, 0.0, h as f64],
            }
        }
    }
    let x0 = (b[0] - 1.0).floor().max(0.0) as usize;
    let y0 = (b[2] - 1.0).floor().max(0.0) as usize;
    let x1 = ((b[1] + 1.0).ceil().min(w as f64 - 1.0)).max(-1.0) as i64;
    let y1 = ((b[3] + 1.0).ceil().min(h as f64 - 1.0)).max(-1.0) as i64;
    let cam_to_world = linalg::transpose(&pose.world_to_cam);
    let light = linalg::unit([-0.35, 0.25, 1.0]);
    for y in y0 as i64..=y1 {
        for x in x0 as i64..=x1 {
            let ray_cam = [(x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0];
            let d = linalg::matvec(&cam_to_world, ray_cam);
            let Some(hit) = c.hit(pose.centre, d) else { continue };
            let diffuse = linalg::dot(hit.normal, light).max(0.0);
            let shade = (0.45 + 0.6 * diffuse) as f32;
            let p = &mut canvas.px[y as usize * w + x as usize];
            for (v, colour) in p.iter_mut().zip(c.colour) {
                *v = (colour * shade).min(255.0);
            }
        }
    }
}

/// Image-space box `[x0, x1, y0, y1]` containing the projection of the plane disc of
/// `radius` around `centre` (the whole image when part of the disc is behind the camera).
fn image_box(
    pose: &CameraPose,
    k: &Intrinsics,
    centre: [f64; 2],
    radius: f64,
    w: usize,
    h: usize,
) -> [f64; 4] {
    let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    // The projection of a disc lies inside the projection of its circumscribed square (the map
    // is projective, so convex hulls map to convex hulls in front of the camera).
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let p = [centre[0] + sx * radius, centre[1] + sy * radius, 0.0];
        match crate::camera::project(pose, k, p) {
            Some(q) => {
                b = [b[0].min(q[0]), b[1].max(q[0]), b[2].min(q[1]), b[3].max(q[1])];
            }
            None => return [0.0, w as f64, 0.0, h as f64],
        }
    }
    [b[0] - 1.0, b[1] + 1.0, b[2] - 1.0, b[3] + 1.0]
}

/// Render `scene` as seen by camera `pose` with intrinsics `k` into a `w × h` image. Pixel
/// `(i, j)` shows the ray through the continuous image point `(i, j)` (pixel centres at integer
/// coordinates, as OpenCV and the homographies assume).
pub fn render(scene: &FrameScene, pose: &CameraPose, k: &Intrinsics, w: u32, h: u32) -> RgbImage {
    let (w, h) = (w as usize, h as usize);
    let mut px = vec![[0f32; 3]; w * h];
    let to_plane = homography::invert(&pose.plane_to_image(k));
    let det = to_plane.map(|m| homography::det(&m).abs()).unwrap_or(0.0);
    let back_wall = [70.0f32, 66.0, 62.0];
    let boxes: Vec<[f64; 4]> = scene
        .objects
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let shift = if i == scene.target { scene.target_motion.0 } else { [0.0, 0.0] };
            let centre = [o.centre[0] + shift[0], o.centre[1] + shift[1]];
            image_box(pose, k, centre, o.influence_radius(0.05), w, h)
        })
        .collect();
    for (y, row) in px.chunks_mut(w).enumerate() {
        let Some(m) = to_plane else {
            row.fill(back_wall);
            continue;
        };
        // q = M (x, y, 1)ᵀ, stepped along the row by M's first column.
        let yf = y as f64;
        let active: Vec<usize> =
            (0..boxes.len()).filter(|&i| boxes[i][2] <= yf && yf <= boxes[i][3]).collect();
        let mut q = linalg::matvec(&m, [0.0, y as f64, 1.0]);
        let step = [m[0][0], m[1][0], m[2][0]];
        for (x, out) in row.iter_mut().enumerate() {
            let xf = x as f64;
            let here = q;
            q = [q[0] + step[0], q[1] + step[1], q[2] + step[2]];
            let q = here;
            if q[2] <= 1e-9 {
                *out = back_wall;
                continue;
            }
            let (pxl, pyl) = (q[0] / q[2], q[1] / q[2]);
            // Side length (m) of the plane patch this pixel covers: sqrt|det J| of the
            // projective map, |det J| = |det M| / |w|³.
            let footprint = (det / (q[2] * q[2] * q[2]).abs()).sqrt();
            let mut c = scene.texture.sample(pxl, pyl, footprint);
            for &i in &active {
                if xf < boxes[i][0] || xf > boxes[i][1] {
                    continue;
                }
                let o = &scene.objects[i];
                let (shift, turn) = if i == scene.target { scene.target_motion } else { ([0.0, 0.0], 0.0) };
                c = o.shade([pxl, pyl], footprint, shift, turn, c);
            }
            let g = scene.light.gain(pxl, pyl);
            *out = [
                c[0] * g * scene.light.tint[0],
                c[1] * g * scene.light.tint[1],
                c[2] * g * scene.light.tint[2],
            ];
        }
    }
    let mut canvas = Canvas { w, h, px: &mut px };
    let all: Vec<Capsule> = scene.hands.iter().flatten().copied().collect();
    hand::draw_shadows(&mut canvas, pose, k, &all);
    for caps in &scene.hands {
        hand::draw_capsules(&mut canvas, pose, k, caps);
    }
    if let Some(c) = &scene.occluder {
        draw_cylinder(&mut canvas, pose, k, c);
    }
    let mut img = RgbImage::new(w as u32, h as u32);
    for (dst, src) in img.pixels_mut().zip(px.iter()) {
        // Round half up (values are non-negative after the clamp).
        dst.0 = [
            (src[0].clamp(0.0, 255.0) + 0.5) as u8,
            (src[1].clamp(0.0, 255.0) + 0.5) as u8,
            (src[2].clamp(0.0, 255.0) + 0.5) as u8,
        ];
    }
    img
}
