//! Assembling clips: the per-dataset world (photos, table textures per scene, the split plan)
//! and the generation of one clip's ground truth and frames from its own seeded stream.

use crate::camera::{self, CameraPose, Intrinsics};
use crate::config::SynthConfig;
use crate::ego::{Cylinder, EgoTruth, GazeTruth, GlanceTruth, HeadTurn};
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

/// Uniform draw in `[r[0], r[1]]` from `u ∈ [0, 1)`.
fn lerp_range(r: [f64; 2], u: f64) -> f64 {
    r[0] + (r[1] - r[0]) * u
}

/// Angle difference `a − b` wrapped into `(−π, π]`.
fn wrap(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let w = a.rem_euclid(tau);
    if w > std::f64::consts::PI {
        w - tau
    } else {
        w
    }
}

/// The egocentric behaviours' own random streams: one per property, all drawn from the clip's
/// egocentric stream whether the property is on or not, so properties do not shift each
/// other's draws (and none shifts the classic stream).
struct EgoStreams([u64; 10]);

impl EgoStreams {
    const CANDIDATES: usize = 0;
    const GAZE: usize = 1;
    const GLANCE: usize = 2;
    const WALK: usize = 3;
    const ENTER: usize = 4;
    const OCCLUDER: usize = 5;
    const SPEED: usize = 7;
    const PAUSE: usize = 8;
    const RETARGET: usize = 9;

    fn new(seed: u64, index: usize) -> Self {
        let mut rng = StdRng::seed_from_u64(hash3(index as i64, 2, seed ^ 0xE60_C1F));
        Self(std::array::from_fn(|_| rng.random()))
    }

    fn get(&self, i: usize) -> StdRng {
        StdRng::seed_from_u64(self.0[i])
    }
}

/// Make the look-alike candidates: the target (0), then the similar-direction distractors,
/// then the others, up to `count`; each takes the target's shape (scaled by `1 − jitter·u`,
/// shrunk further until it keeps clear of its neighbours) and colour, and no marker. Returns
/// their indices.
fn make_candidates(
    rng: &mut impl Rng,
    objects: &mut [Object],
    similar: &[usize],
    c: &crate::ego::Candidates,
) -> Vec<usize> {
    let mut pool: Vec<usize> = similar.to_vec();
    pool.extend((1..objects.len()).filter(|i| !similar.contains(i)));
    let mut chosen = vec![0];
    chosen.extend(pool.into_iter().take(c.count.saturating_sub(1)));
    let proto = objects[0].clone();
    objects[0].marker = Marker::None;
    for &i in &chosen[1..] {
        let mut f = 1.0 - c.size_jitter * rng.random_range(0.0..1.0);
        let clear = |objects: &[Object], shape: &Shape| {
            objects.iter().enumerate().all(|(j, o)| {
                j == i
                    || dist(o.centre, objects[i].centre)
                        > o.shape.bounding_radius() + shape.bounding_radius() + 0.01
            })
        };
        while !clear(objects, &proto.shape.scaled(f)) && f > 0.3 {
            f *= 0.9;
        }
        objects[i].shape = proto.shape.scaled(f);
        objects[i].colour = proto.colour;
        objects[i].marker = Marker::None;
    }
    chosen
}

/// Try to place a standing occluder that hides the palm's plane point for some frames of the
/// reach without standing in its path; `None` when no placement is found.
#[allow(clippy::too_many_arguments)]
fn place_occluder(
    rng: &mut impl Rng,
    o: &crate::ego::Occluder,
    palms: &[[f64; 2]],
    eyes: &[[f64; 3]],
    reach_frames: &[usize],
    objects: &[Object],
    pose0: &CameraPose,
    k: &Intrinsics,
    size: (u32, u32),
) -> Option<Cylinder> {
    if reach_frames.is_empty() {
        return None;
    }
    let n = palms.len();
    let target = objects[0].centre;
    for _ in 0..80 {
        let j = reach_frames[rng.random_range(0..reach_frames.len())];
        let radius = lerp_range(o.radius_m, rng.random_range(0.0..1.0));
        let height = lerp_range(o.height_m, rng.random_range(0.0..1.0));
        let back = rng.random_range(radius + 0.07..radius + 0.2);
        let lateral = rng.random_range(-1.0..1.0) * radius;
        let colour =
            [rng.random_range(30.0..230.0), rng.random_range(30.0..230.0), rng.random_range(30.0..230.0)];
        let (p, e) = (palms[j], eyes[j]);
        let g = [p[0] - e[0], p[1] - e[1]];
        let gn = g[0].hypot(g[1]).max(1e-9);
        let g = [g[0] / gn, g[1] / gn];
        let base = [p[0] - g[0] * back - g[1] * lateral, p[1] - g[1] * back + g[0] * lateral];
        let cyl = Cylinder { base, radius, height, colour };
        if palms.iter().any(|q| dist(*q, base) < radius + 0.06)
            || objects.iter().any(|ob| dist(ob.centre, base) < ob.shape.bounding_radius() + radius + 0.01)
            || cyl.hides(eyes[0], [target[0], target[1], 0.0])
            || !visible(pose0, k, base, size, (0.02, 0.98), (0.02, 0.98))
        {
            continue;
        }
        let hidden = (0..n).filter(|&i| cyl.hides(eyes[i], [palms[i][0], palms[i][1], 0.0])).count();
        if hidden >= 1 && hidden <= n / 2 {
            return Some(cyl);
        }
    }
    None
}

fn generate_clip(world: &World, slot: &ClipSlot) -> SynthClip {
    let cfg = &world.cfg;
    let k = world.k;
    let size = (cfg.width, cfg.height);
    let mut rng = StdRng::seed_from_u64(hash3(slot.index as i64, 1, cfg.seed ^ 0xC11F));
    let clip_s = cfg.clip_seconds();
    let ego = cfg.ego.as_ref();
    let streams = EgoStreams::new(cfg.seed, slot.index);
    let mut truth = EgoTruth { time_factor: 1.0, ..Default::default() };
    let mut head = HeadMotion::draw_with(&mut rng, cfg.low_texture);
    let pose0 = head.pose(0.0);
    let unseen = slot.split == Split::TestUnseen;
    let hand = if rng.random_bool(0.6) { Hand::Right } else { Hand::Left };
    let side = if hand == Hand::Right { 1.0 } else { -1.0 };
    let start_x = |s: f64| if s > 0.0 { (0.55, 0.85) } else { (0.15, 0.45) };
    let mut start = plane_point_in_view(&mut rng, &pose0, &k, size, start_x(side), (0.84, 0.96));
    if let Some(e) = ego.and_then(|e| e.enter) {
        // The palm starts below the lower border, under the same image column.
        let mut r = streams.get(EgoStreams::ENTER);
        let (on, u) = (r.random_bool(e.probability), r.random_range(0.0..1.0));
        let column = camera::project(&pose0, &k, [start[0], start[1], 0.0]).map(|q| q[0]);
        let below = size.1 as f64 * (1.0 + lerp_range(e.below, u));
        if let (true, Some(x)) = (on, column) {
            if let Some(p) = camera::backproject_to_plane(&pose0, &k, [x, below]) {
                start = p;
                truth.entered = true;
            }
        }
    }
    let (mut objects, similar) = place_objects(&mut rng, &pose0, &k, size, start, unseen);
    if let Some(c) = ego.and_then(|e| e.candidates) {
        let mut r = streams.get(EgoStreams::CANDIDATES);
        truth.candidates = make_candidates(&mut r, &mut objects, &similar, &c);
        // The target is one of the look-alikes at random.
        let j = truth.candidates[r.random_range(0..truth.candidates.len())];
        objects.swap(0, j);
    }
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
    let mut plan = ReachPlan::draw(&mut rng, verb, start, aim, grasp, clip_s);
    let mut first_target: Option<usize> = None;
    if let Some(rt) = ego.and_then(|e| e.retarget) {
        let mut r = streams.get(EgoStreams::RETARGET);
        let (on, share, pick) = (
            r.random_bool(rt.probability),
            lerp_range(rt.switch_at, r.random_range(0.0..1.0)),
            r.random::<u32>(),
        );
        let heading = |p: [f64; 2]| (p[1] - start[1]).atan2(p[0] - start[0]);
        let final_dir = heading(grasp);
        // The first target: another object at least 10° off the final direction, a look-alike
        // when one qualifies.
        let qualifies = |i: &usize| {
            let c = objects[*i].centre;
            wrap(heading(c) - final_dir).abs() >= 10f64.to_radians() && dist(c, start) > 0.1
        };
        let looks: Vec<usize> =
            truth.candidates.iter().copied().filter(|&i| i != 0).filter(qualifies).collect();
        let any: Vec<usize> = (1..objects.len()).filter(qualifies).collect();
        let from = if looks.is_empty() { any } else { looks };
        if on && !from.is_empty() {
            let i = from[pick as usize % from.len()];
            plan.retarget(objects[i].centre, share);
            first_target = Some(i);
            truth.first_target = Some(objects[i].centre);
        }
    }
    // Timing: a gaze-led onset, a movement-time factor and a pause.
    let gaze = ego.and_then(|e| e.gaze).map(|g| {
        let mut r = streams.get(EgoStreams::GAZE);
        let onset = clip_s * (0.03 + 0.09 * r.random_range(0.0..1.0));
        let lead = lerp_range(g.lead_s, r.random_range(0.0..1.0)).min(0.45 * clip_s);
        let fraction = lerp_range(g.fraction, r.random_range(0.0..1.0));
        (GazeTruth { onset_s: onset, lead_s: lead, fraction }, g.turn_s)
    });
    let factor = ego.and_then(|e| e.speed).map(|s| {
        let mut r = streams.get(EgoStreams::SPEED);
        let (a, b) = (s.time_factor[0].ln(), s.time_factor[1].ln());
        (a + (b - a) * r.random_range(0.0..1.0)).exp()
    });
    let mut pause = ego.and_then(|e| e.pause).and_then(|p| {
        let mut r = streams.get(EgoStreams::PAUSE);
        let (on, hold, at) = (
            r.random_bool(p.probability),
            lerp_range(p.hold_s, r.random_range(0.0..1.0)),
            r.random_range(0.2..0.6),
        );
        on.then_some((p.ramp_s, hold, at))
    });
    if gaze.is_some() || factor.is_some() || pause.is_some() {
        let onset = gaze.map_or(plan.onset(), |(g, _)| g.onset_s + g.lead_s);
        let span = (plan.contact_clock() - plan.onset()).max(1e-6);
        let room = |delay: f64| (0.9 * clip_s - delay - onset) / span;
        if pause.is_some_and(|(ramp, hold, _)| room(ramp + hold) < 0.5) {
            pause = None;
        }
        let delay = pause.map_or(0.0, |(ramp, hold, _)| ramp + hold);
        let f = factor.unwrap_or(1.0).min(room(delay)).max(0.2);
        plan.retime(onset, f);
        truth.time_factor = f;
        if let Some((ramp, hold, at)) = pause {
            let start = onset + (plan.contact_clock() - onset) * at;
            plan.set_pause(start, ramp, hold);
            truth.pause = Some([start, ramp + hold]);
        }
    }
    truth.hand_onset_s = plan.onset();
    // A second, untracked hand in 30 % of clips (the egocentric world's share when set):
    // reaching for another object or resting.
    let p_other = ego.and_then(|e| e.two_hands).unwrap_or(0.3);
    let other = if rng.random_bool(p_other) {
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
    truth.second_hand = other.is_some();
    let skin = lerp([241.0, 194.0, 160.0], [112.0, 72.0, 48.0], rng.random_range(0.0..1.0));
    let sleeve = rng.random_bool(0.5).then(|| {
        [rng.random_range(20.0..200.0), rng.random_range(20.0..200.0), rng.random_range(20.0..200.0)]
    });
    let look = HandLook { skin, sleeve };
    let light = record_light(cfg.seed, slot.scene, slot.record);
    let texture = &world.textures[&slot.scene];

    // The egocentric head: walking, the gaze-led turn(s), a glance.
    if let Some(w) = ego.and_then(|e| e.walk) {
        let mut r = streams.get(EgoStreams::WALK);
        let (on, u, sideways, a) = (
            r.random_bool(w.probability),
            r.random_range(0.0..1.0),
            r.random_bool(0.5),
            r.random_range(-0.5..0.5),
        );
        if on {
            let v = lerp_range(w.speed_mps, u);
            let dir = if sideways { a } else { std::f64::consts::PI + a };
            let vel = [v * dir.cos(), v * dir.sin()];
            head.set_walk(vel);
            truth.walk_mps = Some(vel);
        }
    }
    let look_from = |head: &HeadMotion, t: f64, p: [f64; 2]| {
        let (y, pt) = head.free_yaw_pitch(t);
        let (ty, tp) = crate::ego::look_at(head.pose(t).centre, p);
        (wrap(ty - y), tp - pt)
    };
    if let Some((g, turn_s)) = gaze {
        let first = first_target.map_or(objects[0].centre, |i| objects[i].centre);
        let (dy, dp) = look_from(&head, g.onset_s, first);
        head.add_turn(HeadTurn {
            start: g.onset_s,
            turn: turn_s,
            d_yaw: g.fraction * dy,
            d_pitch: g.fraction * dp,
            back: None,
        });
        if first_target.is_some() {
            // Then toward the final target, leading the correction when there is room.
            let t2 = (plan.correction_clock() - g.lead_s).max(g.onset_s + turn_s);
            let (ay, ap) = look_from(&head, t2, first);
            let (by, bp) = look_from(&head, t2, objects[0].centre);
            head.add_turn(HeadTurn {
                start: t2,
                turn: turn_s,
                d_yaw: g.fraction * wrap(by - ay),
                d_pitch: g.fraction * (bp - ap),
                back: None,
            });
        }
        truth.gaze = Some(g);
    }
    if let Some(gl) = ego.and_then(|e| e.glance) {
        let mut r = streams.get(EgoStreams::GLANCE);
        let (on, u_dwell, u_start, pick) = (
            r.random_bool(gl.probability),
            r.random_range(0.0..1.0),
            r.random_range(0.0..1.0),
            r.random::<u32>(),
        );
        let others: Vec<usize> = (1..objects.len()).filter(|&i| Some(i) != first_target).collect();
        if on && !others.is_empty() {
            let i = others[pick as usize % others.len()];
            let dwell = lerp_range(gl.dwell_s, u_dwell);
            let start = (clip_s - 2.0 * gl.turn_s - dwell).max(0.0) * u_start;
            let (dy, dp) = look_from(&head, start, objects[i].centre);
            head.add_turn(HeadTurn {
                start,
                turn: gl.turn_s,
                d_yaw: gl.fraction * dy,
                d_pitch: gl.fraction * dp,
                back: Some(gl.turn_s + dwell),
            });
            truth.glance = Some(GlanceTruth { onset_s: start, object: i, object_plane: objects[i].centre });
        }
    }
    let n = cfg.frames;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / cfg.fps).collect();
    let occluder = ego.and_then(|e| e.occluder).and_then(|o| {
        let mut r = streams.get(EgoStreams::OCCLUDER);
        if !r.random_bool(o.probability) {
            return None;
        }
        let palms: Vec<[f64; 2]> = times.iter().map(|&t| plan.state(t).palm).collect();
        let eyes: Vec<[f64; 3]> = times.iter().map(|&t| head.pose(t).centre).collect();
        let (on, off) = (plan.onset(), plan.contact_time());
        let reach: Vec<usize> = (0..n).filter(|&i| times[i] >= on && times[i] <= off).collect();
        place_occluder(&mut r, &o, &palms, &eyes, &reach, &objects, &pose0, &k, size)
    });
    truth.occluder = occluder;
    let target = &objects[0];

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
        objects: objects.clone(),
        visible: None,
        ego: None,
    };
    let mut visible = Vec::with_capacity(n);
    let mut prev_pose = pose0;
    for (i, &t) in times.iter().enumerate() {
        let pose = head.pose(t);
        let state = plan.state(t);
        let palm = [state.palm[0], state.palm[1], 0.0];
        let (head_c, yaw) = head.centre_and_yaw(t);
        let tracked = hand::skeleton(&state, hand::shoulder(head_c, yaw, side), side, &look);
        let tracked_depth = pose.to_camera(palm)[2];
        let mut hands = vec![(tracked_depth, tracked)];
        let mut on_top: Option<Vec<hand::Capsule>> = None;
        if let Some(p) = &other {
            let s = p.state(t);
            let depth = pose.to_camera([s.palm[0], s.palm[1], 0.0])[2];
            let caps = hand::skeleton(&s, hand::shoulder(head_c, yaw, -side), -side, &look);
            // Drawn farther first (a stable sort: at equal depth the other hand goes on top).
            if ego.is_some() && tracked_depth >= depth {
                on_top = Some(caps.clone());
            }
            hands.push((depth, caps));
        }
        hands.sort_by(|a, b| b.0.total_cmp(&a.0));
        let scene = FrameScene {
            texture,
            light,
            objects: &objects,
            target: 0,
            target_motion: (state.object_shift, state.object_turn),
            hands: hands.into_iter().map(|h| h.1).collect(),
            occluder,
        };
        clip.frames.push(render::render(&scene, &pose, &k, cfg.width, cfg.height));
        // Ground truth: the tracked point lies on the plane, so its canvas position is both its
        // projection in frame 0 and H_{i→0} applied to its local position.
        let nan = [f64::NAN, f64::NAN];
        let local = camera::project(&pose, &k, palm).unwrap_or(nan);
        if ego.is_some() {
            let (w, h) = (size.0 as f64 - 1.0, size.1 as f64 - 1.0);
            let inside = (0.0..=w).contains(&local[0]) && (0.0..=h).contains(&local[1]);
            let hidden = occluder.is_some_and(|c| c.hides(pose.centre, palm))
                || on_top.as_ref().is_some_and(|caps| hand::covers(&pose, &k, caps, local));
            truth.occluded.push(inside && hidden);
            visible.push(inside && !hidden);
        }
        clip.hands_local.push(local);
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
    if ego.is_some() {
        clip.visible = Some(visible);
        clip.ego = Some(truth);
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
