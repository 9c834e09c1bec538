//! `synth_manifest.json`: the dataset-wide ground truth file, written last and atomically.

use crate::ego::{EgoBehaviour, EgoTruth, WorldPreset};
use crate::error::SynthError;
use crate::objects::Object;
use crate::SynthClip;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One clip's entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestClip {
    /// `<scene>/<record>/<clip>`.
    pub id: String,
    /// `train`, `val`, `test` or `test_unseen`.
    pub split: String,
    /// `left` or `right`.
    pub hand: String,
    /// `reach`, `put`, `pull`, `shake` or `cut`.
    pub verb: String,
    /// Contact points on the target, normalised `[0, 1]` first-frame coordinates.
    pub affordance: Vec<[f64; 2]>,
    /// Number of frames.
    pub n_frames: usize,
    /// Palm centre per frame in that frame's pixels.
    pub hands_local: Vec<[f64; 2]>,
    /// Palm centre per frame in first-frame pixels.
    pub hands_canvas: Vec<[f64; 2]>,
    /// Per frame: the palm point is inside the image and not hidden by an occluder or the
    /// other hand (egocentric world only; absent in the classic world).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visible: Option<Vec<bool>>,
    /// The flat objects on the plane, the target first (egocentric world only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub objects: Option<Vec<Object>>,
    /// What the egocentric behaviours did in this clip (egocentric world only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoTruth>,
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `[width, height]` of every frame.
    pub frame_size: [u32; 2],
    /// Frames per second.
    pub fps: f64,
    /// The generating seed.
    pub seed: u64,
    /// True for a low-texture world ([`crate::SynthConfig::low_texture`]); absent when false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub low_texture: bool,
    /// The world preset (`egocentric`); absent for the classic world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world: Option<WorldPreset>,
    /// The egocentric switches the clips were made with; absent for the classic world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<EgoBehaviour>,
    /// Clips in clip-id order.
    pub clips: Vec<ManifestClip>,
}

impl ManifestClip {
    /// The entry of `clip`.
    pub fn of(clip: &SynthClip) -> Self {
        Self {
            id: clip.id.clone(),
            split: clip.split.label().to_string(),
            hand: match clip.hand {
                madiff_data::Hand::Left => "left",
                madiff_data::Hand::Right => "right",
            }
            .to_string(),
            verb: clip.verb.label().to_string(),
            affordance: clip.affordance.clone(),
            n_frames: clip.frames.len(),
            hands_local: clip.hands_local.clone(),
            hands_canvas: clip.hands_canvas.clone(),
            visible: clip.visible.clone(),
            objects: clip.ego.as_ref().map(|_| clip.objects.clone()),
            ego: clip.ego.clone(),
        }
    }
}

impl Manifest {
    /// Write as pretty JSON to `path` via a temporary file in the same folder and a rename.
    pub fn write(&self, path: &Path) -> Result<(), SynthError> {
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| SynthError::Data { path: path.to_path_buf(), message: e.to_string() })?;
        write_atomic(path, &json)
    }

    /// Read a manifest back.
    pub fn read(path: &Path) -> Result<Self, SynthError> {
        let bytes =
            std::fs::read(path).map_err(|source| SynthError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_slice(&bytes).map_err(|e| SynthError::Data {
            path: path.to_path_buf(),
            message: format!("not a synth manifest: {e}"),
        })
    }
}

/// Write `bytes` to `path` through a temporary sibling file, flushed to disk, and a rename, so
/// readers never see a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    write_via_rename(path, bytes, true)
}

/// [`write_atomic`] with the flush to disk optional: frames skip it (thousands of `fsync`s
/// dominate writing time, and the manifest, written last and flushed, marks a complete set).
/// The writer is `madiff_files::atomic::write_atomic_io`.
pub fn write_via_rename(path: &Path, bytes: &[u8], durable: bool) -> Result<(), SynthError> {
    madiff_files::atomic::write_atomic_io(path, bytes, durable)
        .map_err(|source| SynthError::Io { path: path.to_path_buf(), source })
}
