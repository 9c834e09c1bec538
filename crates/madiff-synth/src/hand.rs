//! The rendered hand and forearm: a skeleton of 3D capsules placed from the palm state and the
//! shoulder, projected through the frame's camera and drawn shaded, with a soft shadow on the
//! plane.

use crate::camera::{CameraPose, Intrinsics};
use crate::linalg::{self, Vec3};
use crate::reach::HandState;

/// Which side of the body a hand belongs to: `+1` right, `−1` left.
pub type Side = f64;

/// One limb segment: a cone-capped cylinder between two world points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// First end (world, m).
    pub a: Vec3,
    /// Second end (world, m).
    pub b: Vec3,
    /// Radius at `a` (m).
    pub ra: f64,
    /// Radius at `b` (m).
    pub rb: f64,
    /// Colour, 0–255 RGB.
    pub colour: [f32; 3],
}

/// Appearance of one wearer's hands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandLook {
    /// Skin colour, 0–255 RGB.
    pub skin: [f32; 3],
    /// Sleeve colour over the upper forearm, when the wearer has sleeves.
    pub sleeve: Option<[f32; 3]>,
}

/// Resting height of the palm centre above the plane (m).
pub const PALM_HEIGHT: f64 = 0.014;

/// Build the capsules of one hand and forearm. `shoulder` is the shoulder joint in world
/// coordinates; the palm faces down with its centre above `state.palm`.
pub fn skeleton(state: &HandState, shoulder: Vec3, side: Side, look: &HandLook) -> Vec<Capsule> {
    let p = state.palm;
    let h = PALM_HEIGHT + state.lift;
    let to = [p[0] - shoulder[0], p[1] - shoulder[1]];
    let n = (to[0] * to[0] + to[1] * to[1]).sqrt().max(1e-6);
    let f = [to[0] / n, to[1] / n];
    let l = [-f[1], f[0]];
    let at = |along: f64, lateral: f64, z: f64| -> Vec3 {
        [p[0] + f[0] * along + l[0] * lateral, p[1] + f[1] * along + l[1] * lateral, z]
    };
    let skin = look.skin;
    let mut caps = Vec::with_capacity(8);
    let wrist = at(-0.055, 0.0, h + 0.008);
    let toward_shoulder = linalg::unit(linalg::sub(shoulder, wrist));
    let elbow = linalg::add(wrist, linalg::scale(toward_shoulder, 0.30));
    match look.sleeve {
        Some(cloth) => {
            let mid = linalg::add(wrist, linalg::scale(toward_shoulder, 0.12));
            caps.push(Capsule { a: mid, b: elbow, ra: 0.038, rb: 0.048, colour: cloth });
            caps.push(Capsule { a: wrist, b: mid, ra: 0.027, rb: 0.033, colour: skin });
        }
        None => caps.push(Capsule { a: wrist, b: elbow, ra: 0.027, rb: 0.04, colour: skin }),
    }
    caps.push(Capsule { a: at(-0.03, 0.0, h), b: at(0.022, 0.0, h), ra: 0.034, rb: 0.036, colour: skin });
    // The thumb sits on the inner side: the wearer's left for the right hand, palm down.
    let thumb = side;
    caps.push(Capsule {
        a: at(-0.005, thumb * 0.028, h - 0.004),
        b: at(0.045, thumb * 0.058, h - 0.01),
        ra: 0.012,
        rb: 0.009,
        colour: skin,
    });
    for (lat, len) in [(0.024, 0.068), (0.008, 0.076), (-0.008, 0.071), (-0.024, 0.058)] {
        let base = at(0.048, thumb * lat, h);
        let tip = at(0.048 + len, thumb * lat * 1.1, (h - 0.012).max(0.008));
        caps.push(Capsule { a: base, b: tip, ra: 0.0095, rb: 0.0078, colour: skin });
    }
    caps
}

/// The shoulder joint of `side` for a head at `head` with yaw `yaw` (rad).
pub fn shoulder(head: Vec3, yaw: f64, side: Side) -> Vec3 {
    let local = [side * 0.19, -0.06, -0.3];
    let r = linalg::rot_z(yaw);
    linalg::add(head, linalg::matvec(&r, local))
}

/// Light direction (towards the scene) as plane offset of a shadow per metre of height;
/// the same light as the objects' drop shadows.
const SHADOW_OFFSET: [f64; 2] = [0.35, -0.25];

/// An RGB float frame being rendered.
pub struct Canvas<'a> {
    /// Width in pixels.
    pub w: usize,
    /// Height in pixels.
    pub h: usize,
    /// Row-major pixels, 0–255 floats.
    pub px: &'a mut [[f32; 3]],
}

/// A capsule projected into the image (pixel centres at integer coordinates).
#[derive(Debug, Clone, Copy)]
struct Projected {
    a: [f64; 2],
    b: [f64; 2],
    ra: f64,
    rb: f64,
}

/// Clip the segment to the camera's near plane and project it; `None` when fully behind.
fn project_capsule(
    pose: &CameraPose,
    k: &Intrinsics,
    a: Vec3,
    b: Vec3,
    ra: f64,
    rb: f64,
) -> Option<Projected> {
    const NEAR: f64 = 0.05;
    let (mut ca, mut cb) = (pose.to_camera(a), pose.to_camera(b));
    let (mut ra, mut rb) = (ra, rb);
    if ca[2] < NEAR && cb[2] < NEAR {
        return None;
    }
    if ca[2] < NEAR || cb[2] < NEAR {
        let t = (NEAR - ca[2]) / (cb[2] - ca[2]);
        let cut = linalg::add(ca, linalg::scale(linalg::sub(cb, ca), t));
        let rcut = ra + (rb - ra) * t;
        if ca[2] < NEAR {
            ca = cut;
            ra = rcut;
        } else {
            cb = cut;
            rb = rcut;
        }
    }
    let px = |c: Vec3| [k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy];
    Some(Projected { a: px(ca), b: px(cb), ra: ra * k.fx / ca[2], rb: rb * k.fx / cb[2] })
}

/// Visit the pixels a projected capsule may touch: `f(index, distance vector to the axis, radius)`.
fn for_each_pixel(c: &Projected, w: usize, h: usize, grow: f64, mut f: impl FnMut(usize, [f64; 2], f64)) {
    let r = c.ra.max(c.rb) * grow + 1.5;
    let x0 = (c.a[0].min(c.b[0]) - r).floor().max(0.0) as i64;
    let x1 = (c.a[0].max(c.b[0]) + r).ceil().min(w as f64 - 1.0) as i64;
    let y0 = (c.a[1].min(c.b[1]) - r).floor().max(0.0) as i64;
    let y1 = (c.a[1].max(c.b[1]) + r).ceil().min(h as f64 - 1.0) as i64;
    if x0 > x1 || y0 > y1 {
        return;
    }
    let d = [c.b[0] - c.a[0], c.b[1] - c.a[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-12);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let q = [x as f64 - c.a[0], y as f64 - c.a[1]];
            let t = ((q[0] * d[0] + q[1] * d[1]) / len2).clamp(0.0, 1.0);
            let off = [q[0] - d[0] * t, q[1] - d[1] * t];
            f(y as usize * w + x as usize, off, c.ra + (c.rb - c.ra) * t);
        }
    }
}

/// Whether the capsules, drawn as [`draw_capsules`] draws them, cover the image point `px`
/// (its distance to a projected capsule's axis is below the capsule's radius there: the pixel
/// there would be more than half covered).
pub fn covers(pose: &CameraPose, k: &Intrinsics, capsules: &[Capsule], px: [f64; 2]) -> bool {
    capsules.iter().any(|c| {
        project_capsule(pose, k, c.a, c.b, c.ra, c.rb).is_some_and(|pc| {
            let d = [pc.b[0] - pc.a[0], pc.b[1] - pc.a[1]];
            let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-12);
            let q = [px[0] - pc.a[0], px[1] - pc.a[1]];
            let t = ((q[0] * d[0] + q[1] * d[1]) / len2).clamp(0.0, 1.0);
            let off = [q[0] - d[0] * t, q[1] - d[1] * t];
            (off[0] * off[0] + off[1] * off[1]).sqrt() < pc.ra + (pc.rb - pc.ra) * t
        })
    })
}

/// Darken the plane under the hands: soft shadows of every capsule cast along the light.
pub fn draw_shadows(canvas: &mut Canvas, pose: &CameraPose, k: &Intrinsics, capsules: &[Capsule]) {
    let mut mask = vec![0f32; canvas.w * canvas.h];
    let (mut lo, mut hi) = (usize::MAX, 0usize);
    let onto_plane = |p: Vec3| [p[0] + SHADOW_OFFSET[0] * p[2], p[1] + SHADOW_OFFSET[1] * p[2], 0.0];
    for c in capsules {
        if let Some(pc) = project_capsule(pose, k, onto_plane(c.a), onto_plane(c.b), c.ra, c.rb) {
            for_each_pixel(&pc, canvas.w, canvas.h, 1.6, |i, off, r| {
                let d = (off[0] * off[0] + off[1] * off[1]).sqrt();
                let soft = (r * 0.6).max(1.0);
                let v = ((r + soft - d) / (2.0 * soft)).clamp(0.0, 1.0) as f32;
                if v > 0.0 {
                    mask[i] = mask[i].max(v);
                    lo = lo.min(i);
                    hi = hi.max(i);
                }
            });
        }
    }
    if lo > hi {
        return;
    }
    for (p, m) in canvas.px[lo..=hi].iter_mut().zip(&mask[lo..=hi]) {
        let k = 1.0 - 0.42 * m;
        p[0] *= k;
        p[1] *= k;
        p[2] *= k;
    }
}

/// Draw the capsules in order (later ones on top), shaded as lit cylinders with spherical caps.
pub fn draw_capsules(canvas: &mut Canvas, pose: &CameraPose, k: &Intrinsics, capsules: &[Capsule]) {
    // Light towards the scene from the upper left of the image, in (image x, image y, toward
    // camera) coordinates.
    let l = linalg::unit([-0.45, -0.6, 0.65]);
    for c in capsules {
        let Some(pc) = project_capsule(pose, k, c.a, c.b, c.ra, c.rb) else { continue };
        for_each_pixel(&pc, canvas.w, canvas.h, 1.0, |i, off, r| {
            let d = (off[0] * off[0] + off[1] * off[1]).sqrt();
            let cover = (r - d + 0.5).clamp(0.0, 1.0) as f32;
            if cover <= 0.0 || r <= 0.0 {
                return;
            }
            let nx = off[0] / r;
            let ny = off[1] / r;
            let nz = (1.0 - (nx * nx + ny * ny).min(1.0)).sqrt();
            let diffuse = (nx * l[0] + ny * l[1] + nz * l[2]).max(0.0);
            let spec = diffuse.powi(12) * 28.0;
            let shade = (0.38 + 0.72 * diffuse) as f32;
            let p = &mut canvas.px[i];
            for ch in 0..3 {
                let v = (c.colour[ch] * shade + spec as f32).min(255.0);
                p[ch] = p[ch] * (1.0 - cover) + v * cover;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skeleton_points_away_from_the_shoulder() {
        let state = HandState { palm: [0.1, 0.35], lift: 0.0, object_shift: [0.0; 2], object_turn: 0.0 };
        let sh = shoulder([0.0, 0.0, 0.55], 0.0, 1.0);
        let look = HandLook { skin: [200.0, 150.0, 120.0], sleeve: None };
        let caps = skeleton(&state, sh, 1.0, &look);
        let forearm = caps[0];
        // The elbow is nearer to the wearer than the wrist, and above the table.
        assert!(forearm.b[1] < forearm.a[1] && forearm.b[2] > forearm.a[2]);
        // Fingertips lie beyond the palm, away from the wearer.
        assert!(caps.last().unwrap().b[1] > 0.35);
        assert!(caps.iter().all(|c| c.a[2] > 0.0 && c.b[2] > 0.0));
    }

    #[test]
    fn capsules_cover_their_projection() {
        let k = Intrinsics::egopat_scaled(320, 180);
        let pose = CameraPose::from_head([0.0, 0.0, 0.55], 0.0, 1.0, 0.0);
        let palm = crate::camera::project(&pose, &k, [0.0, 0.35, PALM_HEIGHT]).unwrap();
        let mut px = vec![[100f32; 3]; 320 * 180];
        let mut canvas = Canvas { w: 320, h: 180, px: &mut px };
        let cap = Capsule {
            a: [-0.02, 0.35, PALM_HEIGHT],
            b: [0.02, 0.35, PALM_HEIGHT],
            ra: 0.03,
            rb: 0.03,
            colour: [220.0, 40.0, 40.0],
        };
        draw_capsules(&mut canvas, &pose, &k, &[cap]);
        let i = palm[1].round() as usize * 320 + palm[0].round() as usize;
        assert!(px[i][0] > 1.5 * px[i][1], "{:?}", px[i]);
        assert_eq!(px[0], [100.0; 3]);
    }
}
