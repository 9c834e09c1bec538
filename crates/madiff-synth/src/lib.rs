//! A synthetic egocentric world: rendered reaching clips with true homographies, written in the
//! EgoPAT3D-DT layout.
//!
//! What it is for: data to learn and test hand-trajectory prediction on when the real
//! benchmarks are not at hand, hard in the ways the real data is hard — a head-mounted camera
//! that moves (so the hand's per-frame pixel track mixes hand and head motion), a hand that
//! decelerates and turns toward a target that is marked in the image but not predictable from
//! the past track (distractors lie in similar directions), verb-specific manipulation after
//! contact. Every clip carries exact ground truth: per-frame (local) and first-frame (canvas)
//! palm positions, the true plane-induced homographies frame → first frame, camera odometry,
//! the target's contact points and the verb. What it is not: a photorealistic renderer, or a
//! reader (the `madiff-data` crate reads what [`write_dataset`] writes).
//!
//! Entry points: [`generate`] (in memory), [`write_dataset`] (to disk, EgoPAT3D-DT layout plus
//! `synth_manifest.json`). See `docs/synth.md`.

#![warn(missing_docs)]

pub mod camera;
pub mod config;
pub mod ego;
pub mod error;
pub mod hand;
pub mod head;
pub mod layout;
pub mod linalg;
pub mod manifest;
pub mod noise;
pub mod objects;
pub mod reach;
pub mod render;
pub mod texture;
pub mod world;
pub mod writer;

pub use camera::{CameraPose, Intrinsics};
pub use config::{parse_size, SplitMix, SynthConfig};
pub use ego::{EgoBehaviour, EgoTruth, WorldPreset};
pub use error::SynthError;
pub use head::HeadSpeed;
pub use layout::Split;
pub use manifest::{Manifest, ManifestClip};
pub use objects::Object;
pub use reach::Verb;
pub use world::World;
pub use writer::{write_dataset, write_dataset_with_progress};

use image::RgbImage;
use madiff_data::{Hand, Homography};
use rayon::prelude::*;

/// One synthetic clip with all its ground truth.
#[derive(Debug, Clone)]
pub struct SynthClip {
    /// `<scene>/<record>/<clip>`, as the EgoPAT3D-DT adapter names clips.
    pub id: String,
    /// Scene id (1–15).
    pub scene: u32,
    /// Record folder, e.g. `kitchenCounter_3`.
    pub record: String,
    /// Clip name `c<id>_s<start>_e<end>_sx<x>_sy<y>_ex<x>_ey<y>`.
    pub name: String,
    /// Split the scene/record belongs to.
    pub split: Split,
    /// The tracked hand.
    pub hand: Hand,
    /// The motion family after contact.
    pub verb: Verb,
    /// Width and height of the frames.
    pub frame_size: (u32, u32),
    /// Frames per second.
    pub fps: f64,
    /// The rendered frames.
    pub frames: Vec<RgbImage>,
    /// Palm centre (on the plane) in each frame's own pixels.
    pub hands_local: Vec<[f64; 2]>,
    /// Palm centre in first-frame (canvas) pixels.
    pub hands_canvas: Vec<[f64; 2]>,
    /// Palm centre in each frame's camera coordinates (m; X right, Y down, Z forward).
    pub traj3d: Vec<[f64; 3]>,
    /// True homographies frame `i` → frame 0 (`H[0]` = identity).
    pub homographies: Vec<Homography>,
    /// Odometry: element `i` maps camera `i` into camera `i − 1` (element 0 = identity).
    pub odometry: Vec<[[f64; 4]; 4]>,
    /// The target's contact points, normalised `[0, 1]` canvas (frame 0) coordinates.
    pub affordance: Vec<[f64; 2]>,
    /// How fast the head moves in this clip.
    pub head_speed: HeadSpeed,
    /// Camera intrinsics of every frame.
    pub intrinsics: Intrinsics,
    /// Camera pose of every frame.
    pub poses: Vec<CameraPose>,
    /// Palm centre on the plane (m, world coordinates) per frame.
    pub palm_plane: Vec<[f64; 2]>,
    /// The target's initial centre on the plane (m).
    pub target_plane: [f64; 2],
    /// The distractors' centres on the plane (m).
    pub distractors_plane: Vec<[f64; 2]>,
    /// The flat objects at the clip start, the target first.
    pub objects: Vec<Object>,
    /// Per frame: the tracked point is inside the image and not hidden by an occluder or the
    /// other hand (egocentric world; `None` in the classic world).
    pub visible: Option<Vec<bool>>,
    /// What the egocentric behaviours did (`None` in the classic world).
    pub ego: Option<EgoTruth>,
}

/// Generate every clip of `cfg` in memory (rayon over clips). Deterministic for a config.
/// Holds all frames at once: use [`write_dataset`] for large datasets.
pub fn generate(cfg: &SynthConfig) -> Result<Vec<SynthClip>, SynthError> {
    let world = World::new(cfg)?;
    Ok(world.slots().par_iter().map(|s| world.clip(s)).collect())
}
