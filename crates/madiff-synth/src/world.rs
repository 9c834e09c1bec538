//! Assembling clips: the per-dataset world (photos, table textures per scene, the split plan)
//! and the generation of one clip's ground truth and frames from its own seeded stream.

use crate::camera::{self, CameraPose, Intrinsics};
use crate::config::SynthConfig;
use crate::error::SynthError;
use crate::hand::{self, HandLook};
use crate::head::HeadMotion;
use crate::layout::{self, Split};
use crate::noise::hash3;
use crate::objects::{Marker, Object, Shape};
use crate::reach::{ReachPlan, Verb};
use crate::render::{self, FrameScene, TableLight};
use crate::texture::{PlaneTexture, TableKind};
use crate::SynthClip;
use image::RgbImage;
use madiff_data::Hand;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Where one clip sits in the dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipSlot {
    /// 0-based clip index (the clip id is `index + 1`).
    pub index: usize,
    /// Its split.
    pub split: Split,
    /// Scene id (1–15).
    pub scene: u32,
    /// Record number inside the scene.
    pub record: u32,
}

/// Shared, read-only state of one dataset: the split plan and one table texture per scene.
pub struct World {
    cfg: SynthConfig,
    k: Intrinsics,
    slots: Vec<ClipSlot>,
    textures: BTreeMap<u32, PlaneTexture>,
}

/// scikit-image sample photos that look like surfaces; others (faces,
/// cells, text) are ignored.
pub const TEXTURE_PHOTOS: [&str; 6] = ["brick", "gravel", "grass", "coffee", "moon", "rocket"];

/// Load the texture-like photos of `dir` as RGB, in [`TEXTURE_PHOTOS`] order; a missing
/// folder gives none, an unreadable file is skipped with a warning (photos are optional).
pub fn load_photos(dir: Option<&Path>) -> Vec<RgbImage> {
    let Some(dir) = dir else { return Vec::new() };
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut paths: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png") || x.eq_ignore_ascii_case("jpg"))
        })
        .collect();
    let rank = |p: &std::path::PathBuf| {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        (TEXTURE_PHOTOS.iter().position(|t| *t == stem).unwrap_or(usize::MAX), stem)
    };
    paths.sort_by_key(rank);
    paths.retain(|p| rank(p).0 != usize::MAX);
    paths
        .iter()
        .filter_map(|p| match image::open(p) {
            Ok(img) if img.width() >= 64 && img.height() >= 64 => Some(img.to_rgb8()),
            Ok(_) => None,
            Err(e) => {
                tracing::warn!("skipping photo {}: {e}", p.display());
                None
            }
        })
        .collect()
}

/// The table of a scene: seen scenes cycle wood / cloth / photo, unseen scenes use tiles,
/// marble and the other half of the photos, so `test_unseen` looks different.
fn table_kind(scene: u32, seed: u64, n_photos: usize) -> TableKind {
    let h = hash3(scene as i64, 99, seed) as usize;
    let seen = scene <= 12;
    // Even-indexed photos for seen scenes, odd-indexed for unseen ones.
    let photo = |parity: usize| {
        let n = (n_photos + 1 - parity) / 2;
        (n > 0).then(|| TableKind::Photo(2 * (h % n) + parity))
    };
    match (seen, scene % 3) {
        (true, 0) => TableKind::Wood,
        (true, 1) => TableKind::Cloth,
        (true, _) => photo(0).unwrap_or(TableKind::Wood),
        (false, 0) => TableKind::Tiles,
        (false, 1) => TableKind::Marble,
        (false, _) => photo(1).unwrap_or(TableKind::Tiles),
    }
}

impl World {
    /// Plan the dataset of `cfg` and build the table textures it needs.
    pub fn new(cfg: &SynthConfig) -> Result<Self, SynthError> {
        cfg.validate()?;
        let k = Intrinsics::egopat_scaled(cfg.width, cfg.height);
        let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x5EED_5A17);
        let splits = layout::assign_splits(cfg.clips, cfg.split_mix.weights(), &mut rng);
        let slots: Vec<ClipSlot> = splits
            .into_iter()
            .enumerate()
            .map(|(index, split)| {
                let (scene, record) = layout::draw_scene_record(split, &mut rng);
                ClipSlot { index, split, scene, record }
            })
            .collect();
        let photos = load_photos(cfg.photo_dir.as_deref());
        let mut scenes: Vec<u32> = slots.iter().map(|s| s.scene).collect();
        scenes.sort_unstable();
        scenes.dedup();
        // A texel a bit finer than the nearest pixel footprint (≈ 0.37 m / fx).
        let texel = (0.37 / k.fx).max(0.0012);
        let textures = scenes
            .par_iter()
            .map(|&scene| {
                let kind = if cfg.low_texture {
                    TableKind::Plain
                } else {
                    table_kind(scene, cfg.seed, photos.len())
                };
                let photo = match kind {
                    TableKind::Photo(i) => photos.get(i),
                    _ => None,
                };
                (scene, PlaneTexture::build(kind, hash3(scene as i64, 7, cfg.seed), texel, photo))
            })
            .collect();
        Ok(Self { cfg: cfg.clone(), k, slots, textures })
    }

    /// The clip slots, in clip order.
    pub fn slots(&self) -> &[ClipSlot] {
        &self.slots
    }

    /// Generate the clip of `slot` (deterministic: its own random stream).
    pub fn clip(&self, slot: &ClipSlot) -> SynthClip {
        generate_clip(self, slot)
    }
}

const SEEN_COLOURS: [[f32; 3]; 7] = [
    [200.0, 40.0, 40.0],
    [40.0, 80.0, 200.0],
    [40.0, 160.0, 60.0],
    [235.0, 140.0, 30.0],
    [130.0, 60.0, 170.0],
    [30.0, 160.0, 160.0],
    [225.0, 205.0, 40.0],
];
const UNSEEN_COLOURS: [[f32; 3]; 7] = [
    [240.0, 120.0, 180.0],
    [120.0, 80.0, 50.0],
    [160.0, 220.0, 60.0],
    [30.0, 40.0, 110.0],
    [130.0, 130.0, 140.0],
    [200.0, 160.0, 60.0],
    [80.0, 200.0, 230.0],
];

fn draw_shape(rng: &mut impl Rng, unseen: bool) -> Shape {
    match (unseen, rng.random_range(0..3)) {
        (false, 0) | (true, 0) => Shape::Disc { r: rng.random_range(0.028..0.048) },
        (false, 1) => Shape::Box { hx: rng.random_range(0.03..0.06), hy: rng.random_range(0.025..0.045) },
        (false, _) => Shape::Box { hx: rng.random_range(0.06..0.09), hy: rng.random_range(0.015..0.025) },
        (true, 1) => Shape::Triangle { r: rng.random_range(0.022..0.034) },
        (true, _) => Shape::Cross { half: rng.random_range(0.04..0.055), arm: rng.random_range(0.014..0.02) },
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Whether a plane point is seen in frame 0 inside the given fractions of the image.
fn visible(
    pose: &CameraPose,
    k: &Intrinsics,
    p: [f64; 2],
    size: (u32, u32),
    fx: (f64, f64),
    fy: (f64, f64),
) -> bool {
    camera::project(pose, k, [p[0], p[1], 0.0]).is_some_and(|q| {
        let (u, v) = (q[0] / size.0 as f64, q[1] / size.1 as f64);
        u >= fx.0 && u <= fx.1 && v >= fy.0 && v <= fy.1
    })
}

/// Plane point under a random pixel of frame 0 within the given image fractions.
fn plane_point_in_view(
    rng: &mut impl Rng,
    pose: &CameraPose,
    k: &Intrinsics,
    size: (u32, u32),
    fx: (f64, f64),
    fy: (f64, f64),
) -> [f64; 2] {
    loop {
        let u = rng.random_range(fx.0..fx.1) * size.0 as f64;
        let v = rng.random_range(fy.0..fy.1) * size.1 as f64;
        if let Some(p) = camera::backproject_to_plane(pose, k, [u, v]) {
            return p;
        }
    }
}

/// Objects of a clip: the target (index 0, with the ring marker), one or two distractors in a
/// direction from the hand start similar to the target's, and free distractors.
fn place_objects(
    rng: &mut impl Rng,
    pose: &CameraPose,
    k: &Intrinsics,
    size: (u32, u32),
    start: [f64; 2],
    unseen: bool,
) -> (Vec<Object>, Vec<usize>) {
    let mut colours = if unseen { UNSEEN_COLOURS } else { SEEN_COLOURS };
    colours.shuffle(rng);
    let n = rng.random_range(4..=6usize);
    let mut objects: Vec<Object> = Vec::with_capacity(n);
    let mut similar = Vec::new();
    let fits = |objects: &[Object], c: [f64; 2], shape: &Shape| {
        objects
            .iter()
            .all(|o| dist(o.centre, c) > o.shape.bounding_radius() + shape.bounding_radius() + 0.015)
            && dist(start, c) > 0.12
    };
    let view_x = (0.08, 0.92);
    let view_y = (0.12, 0.72);
    // The target, far enough from the hand for a real reach.
    loop {
        let shape = draw_shape(rng, unseen);
        let c = plane_point_in_view(rng, pose, k, size, (0.18, 0.82), (0.2, 0.62));
        if dist(c, start) > 0.18 || objects.is_empty() && rng.random_bool(0.05) {
            objects.push(Object {
                shape,
                colour: colours[0],
                centre: c,
                angle: rng.random_range(0.0..std::f64::consts::PI),
                marker: Marker::TargetRing,
            });
            break;
        }
    }
    let t = objects[0].centre;
    let (dx, dy) = (t[0] - start[0], t[1] - start[1]);
    let (dir_t, dist_t) = (dy.atan2(dx), (dx * dx + dy * dy).sqrt());
    let n_similar = rng.random_range(1..=2usize);
    for i in 1..n {
        for _ in 0..60 {
            let shape = draw_shape(rng, unseen);
            let c = if i <= n_similar {
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let a = dir_t + sign * rng.random_range(10.0f64..28.0).to_radians();
                let d = dist_t * rng.random_range(0.75..1.3);
                [start[0] + d * a.cos(), start[1] + d * a.sin()]
            } else {
                plane_point_in_view(rng, pose, k, size, view_x, view_y)
            };
            if fits(&objects, c, &shape) && visible(pose, k, c, size, view_x, (0.08, 0.8)) {
                let marker = if rng.random_bool(0.4) { Marker::Stripe } else { Marker::None };
                objects.push(Object {
                    shape,
                    colour: colours[i % colours.len()],
                    centre: c,
                    angle: rng.random_range(0.0..std::f64::consts::PI),
                    marker,
                });
                if i <= n_similar {
                    similar.push(objects.len() - 1);
                }
                break;
            }
        }
    }
    (objects, similar)
}

/// The decoy point the first sub-movement heads for: toward a similar-direction distractor,
/// or, without one, the target direction turned by 15–30°.
fn decoy_aim(rng: &mut impl Rng, start: [f64; 2], target: [f64; 2], decoy: Option<[f64; 2]>) -> [f64; 2] {
    let reach = rng.random_range(0.6..0.8);
    let to_t = [target[0] - start[0], target[1] - start[1]];
    let dir = match decoy {
        Some(d) => {
            let lambda = rng.random_range(0.5..1.0);
            [
                (1.0 - lambda) * to_t[0] + lambda * (d[0] - start[0]),
                (1.0 - lambda) * to_t[1] + lambda * (d[1] - start[1]),
            ]
        }
        None => {
            let a =
                rng.random_range(15.0f64..30.0).to_radians() * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let (s, c) = a.sin_cos();
            [c * to_t[0] - s * to_t[1], s * to_t[0] + c * to_t[1]]
        }
    };
    [start[0] + dir[0] * reach, start[1] + dir[1] * reach]
}

fn lerp(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// Lighting of one recording (shared by all its clips).
fn record_light(seed: u64, scene: u32, record: u32) -> TableLight {
    let mut rng = StdRng::seed_from_u64(hash3(scene as i64, record as i64, seed ^ 0x11_6475));
    TableLight {
        centre: [rng.random_range(-0.4..0.4), rng.random_range(0.1..0.8)],
        radius: rng.random_range(0.35..0.8),
        ambient: rng.random_range(0.7..0.9),
        pool: rng.random_range(0.15..0.4),
        tint: [rng.random_range(0.95..1.05), rng.random_range(0.95..1.03), rng.random_range(0.88..1.02)],
    }
}

const IDENTITY4: [[f64; 4]; 4] =
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

fn generate_clip(world: &World, slot: &ClipSlot) -> SynthClip {
    let cfg = &world.cfg;
    let k = world.k;
    let size = (cfg.width, cfg.height);
    let mut rng = StdRng::seed_from_u64(hash3(slot.index as i64, 1, cfg.seed ^ 0xC11F));
    let clip_s = cfg.clip_seconds();
    let head = HeadMotion::draw_with(&mut rng, cfg.low_texture);
    let pose0 = head.pose(0.0);
    let unseen = slot.split == Split::TestUnseen;
    let hand = if rng.random_bool(0.6) { Hand::Right } else { Hand::Left };
    let side = if hand == Hand::Right { 1.0 } else { -1.0 };
    let start_x = |s: f64| if s > 0.0 { (0.55, 0.85) } else { (0.15, 0.45) };
    let start = plane_point_in_view(&mut rng, &pose0, &k, size, start_x(side), (0.84, 0.96));
    let (objects, similar) = place_objects(&mut rng, &pose0, &k, size, start, unseen);
    let target = &objects[0];
    let ir = target.shape.inner_radius();
    let grasp = {
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let r = rng.random_range(0.0..0.25) * ir;
        [target.centre[0] + r * a.cos(), target.centre[1] + r * a.sin()]
    };
    let decoy = similar.first().map(|&i| objects[i].centre);
    let aim = decoy_aim(&mut rng, start, grasp, decoy);
    let verb = Verb::ALL[rng.random_range(0..Verb::ALL.len())];
    let plan = ReachPlan::draw(&mut rng, verb, start, aim, grasp, clip_s);
    // A second, untracked hand in 30 % of clips: reaching for another object or resting.
    let other = if rng.random_bool(0.3) {
        let s2 = plane_point_in_view(&mut rng, &pose0, &k, size, start_x(-side), (0.86, 0.98));
        let free: Vec<usize> = (1..objects.len()).filter(|i| !similar.contains(i)).collect();
        let p = match free.first() {
            Some(&i) if rng.random_bool(0.5) => {
                let g = objects[i].centre;
                let aim2 = [s2[0] + (g[0] - s2[0]) * 0.7, s2[1] + (g[1] - s2[1]) * 0.7];
                ReachPlan::draw(&mut rng, Verb::Reach, s2, aim2, g, clip_s)
            }
            _ => ReachPlan::resting(&mut rng, s2, clip_s),
        };
        Some(p)
    } else {
        None
    };
    let skin = lerp([241.0, 194.0, 160.0], [112.0, 72.0, 48.0], rng.random_range(0.0..1.0));
    let sleeve = rng.random_bool(0.5).then(|| {
        [rng.random_range(20.0..200.0), rng.random_range(20.0..200.0), rng.random_range(20.0..200.0)]
    });
    let look = HandLook { skin, sleeve };
    let light = record_light(cfg.seed, slot.scene, slot.record);
    let texture = &world.textures[&slot.scene];

    let n = cfg.frames;
    let mut clip = SynthClip {
        id: String::new(),
        scene: slot.scene,
        record: layout::record_dir(slot.scene, slot.record),
        name: String::new(),
        split: slot.split,
        hand,
        verb,
        frame_size: size,
        fps: cfg.fps,
        frames: Vec::with_capacity(n),
        hands_local: Vec::with_capacity(n),
        hands_canvas: Vec::with_capacity(n),
        traj3d: Vec::with_capacity(n),
        homographies: Vec::with_capacity(n),
        odometry: Vec::with_capacity(n),
        affordance: Vec::new(),
        head_speed: head.speed,
        intrinsics: k,
        poses: Vec::with_capacity(n),
        palm_plane: Vec::with_capacity(n),
        target_plane: target.centre,
        distractors_plane: objects[1..].iter().map(|o| o.centre).collect(),
    };
    let mut prev_pose = pose0;
    for i in 0..n {
        let t = i as f64 / cfg.fps;
        let pose = head.pose(t);
        let state = plan.state(t);
        let palm = [state.palm[0], state.palm[1], 0.0];
        let (head_c, yaw) = head.centre_and_yaw(t);
        let mut hands = vec![(
            pose.to_camera(palm)[2],
            hand::skeleton(&state, hand::shoulder(head_c, yaw, side), side, &look),
        )];
        if let Some(p) = &other {
            let s = p.state(t);
            let depth = pose.to_camera([s.palm[0], s.palm[1], 0.0])[2];
            hands.push((depth, hand::skeleton(&s, hand::shoulder(head_c, yaw, -side), -side, &look)));
        }
        hands.sort_by(|a, b| b.0.total_cmp(&a.0));
        let scene = FrameScene {
            texture,
            light,
            objects: &objects,
            target: 0,
            target_motion: (state.object_shift, state.object_turn),
            hands: hands.into_iter().map(|h| h.1).collect(),
        };
        clip.frames.push(render::render(&scene, &pose, &k, cfg.width, cfg.height));
        // Ground truth: the tracked point lies on the plane, so its canvas position is both its
        // projection in frame 0 and H_{i→0} applied to its local position.
        let nan = [f64::NAN, f64::NAN];
        clip.hands_local.push(camera::project(&pose, &k, palm).unwrap_or(nan));
        clip.hands_canvas.push(camera::project(&pose0, &k, palm).unwrap_or(nan));
        clip.traj3d.push(pose.to_camera(palm));
        // Frame 0 is the canvas: exact identities, as the formats specify.
        if i == 0 {
            clip.homographies.push(crate::linalg::IDENTITY);
            clip.odometry.push(IDENTITY4);
        } else {
            clip.homographies
                .push(camera::frame_to_canvas(&pose0, &pose, &k).unwrap_or(crate::linalg::IDENTITY));
            clip.odometry.push(pose.odometry_into(&prev_pose));
        }
        clip.poses.push(pose);
        clip.palm_plane.push(state.palm);
        prev_pose = pose;
    }
    // Contact points: the grasp point and four points around it inside the target, in the
    // canvas (frame 0, where the target has not moved yet), normalised by the frame size.
    let g = plan.goal();
    let mut pts = vec![g];
    for j in 0..4 {
        let a = j as f64 * std::f64::consts::FRAC_PI_2 + target.angle;
        pts.push([g[0] + 0.45 * ir * a.cos(), g[1] + 0.45 * ir * a.sin()]);
    }
    clip.affordance = pts
        .iter()
        .filter_map(|p| camera::project(&pose0, &k, [p[0], p[1], 0.0]))
        .map(|q| [q[0] / size.0 as f64, q[1] / size.1 as f64])
        .collect();
    let virtual_start = rng.random_range(0..5000usize);
    clip.name = layout::clip_name(
        slot.index + 1,
        virtual_start,
        virtual_start + n - 1,
        clip.hands_local[0],
        clip.hands_local[n - 1],
        size,
    );
    clip.id = format!("{}/{}/{}", slot.scene, clip.record, clip.name);
    clip
}
