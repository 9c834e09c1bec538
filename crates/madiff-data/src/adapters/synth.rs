//! The synthetic world's root: the EgoPAT3D-DT layout plus `synth_manifest.json`
//! (`{"frame_size": [w, h], "fps": f, "clips": [{"id": "<scene>/<record>/<clip>", "split":
//! "train|val|test|test_unseen", "hand": "left|right", "verb": "reach", "affordance": [[x, y],
//! …], "n_frames": F}, …]}`, written by `madiff-synth`). Clips and splits come from the manifest;
//! each clip is read by the EgoPAT3D-DT clip loader and gets the manifest's hand, verb and
//! affordance (normalised, first-frame canvas).

use super::egopat3d::load_clip;
use super::Split;
use crate::clip::{Clip, Hand};
use crate::error::{read_bytes, DataError};
use serde::Deserialize;
use std::path::Path;

/// The manifest's file name under the synthetic root.
pub const MANIFEST: &str = "synth_manifest.json";

/// `synth_manifest.json` (unknown fields are ignored: the synth writes more ground truth).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SynthManifest {
    /// Frame width and height in pixels.
    pub frame_size: (u32, u32),
    /// Frames per second.
    #[serde(default)]
    pub fps: Option<f64>,
    /// The clips.
    pub clips: Vec<SynthClipMeta>,
}

/// One clip's entry in the manifest.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SynthClipMeta {
    /// `<scene>/<record>/<clip>`.
    pub id: String,
    /// `train`, `val`, `test` or `test_unseen`.
    pub split: String,
    /// `left` or `right`.
    #[serde(default)]
    pub hand: Option<Hand>,
    /// Verb label.
    #[serde(default)]
    pub verb: Option<String>,
    /// Contact points, normalised, first-frame canvas.
    #[serde(default)]
    pub affordance: Vec<[f32; 2]>,
    /// Number of frames.
    #[serde(default)]
    pub n_frames: Option<usize>,
}

/// Read and check a manifest.
pub fn read_manifest(path: &Path) -> Result<SynthManifest, DataError> {
    let bytes = read_bytes(path)?;
    let m: SynthManifest =
        serde_json::from_slice(&bytes).map_err(|source| DataError::Json { path: path.into(), source })?;
    if m.frame_size.0 == 0 || m.frame_size.1 == 0 {
        return Err(DataError::field(path, "frame_size", "zero width or height"));
    }
    for (i, c) in m.clips.iter().enumerate() {
        if c.id.split('/').count() != 3 || c.id.split('/').any(|p| p.is_empty() || p == "..") {
            return Err(DataError::field(
                path,
                format!("clips[{i}].id"),
                format!("`{}` is not <scene>/<record>/<clip>", c.id),
            ));
        }
        if c.split.parse::<Split>().is_err() {
            return Err(DataError::field(
                path,
                format!("clips[{i}].split"),
                format!("unknown split `{}`", c.split),
            ));
        }
        if c.affordance.iter().flatten().any(|x| !x.is_finite()) {
            return Err(DataError::field(path, format!("clips[{i}].affordance"), "non-finite value"));
        }
    }
    Ok(m)
}

/// The frame size the manifest under `root` declares, if there is a manifest.
pub(super) fn frame_size_of(root: &Path) -> Result<Option<(u32, u32)>, DataError> {
    let p = root.join(MANIFEST);
    if !p.is_file() {
        return Ok(None);
    }
    Ok(Some(read_manifest(&p)?.frame_size))
}

/// The manifest's clips of `split`, with their ground-truth labels joined.
pub(super) fn load(root: &Path, split: Split) -> Result<Vec<Clip>, DataError> {
    let mpath = root.join(MANIFEST);
    let m = read_manifest(&mpath)?;
    let mut out = Vec::new();
    for c in &m.clips {
        if c.split.parse::<Split>().ok() != Some(split) {
            continue;
        }
        let pkl = root.join("trajectory_repair").join(format!("{}.pkl", c.id));
        if !pkl.is_file() {
            return Err(DataError::missing(&pkl, format!("trajectory of manifest clip `{}`", c.id)));
        }
        let mut clip = load_clip(root, &c.id, &pkl, m.frame_size)?;
        clip.hand = c.hand;
        clip.verb = c.verb.clone();
        clip.affordance = c.affordance.clone();
        out.push(clip);
    }
    Ok(out)
}
