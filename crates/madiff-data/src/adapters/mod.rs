//! Dataset adapters: each turns one benchmark's layout on disk into [`Clip`]s following that
//! benchmark's protocol. [`load`] is the entry point.

mod egopat3d;
mod epic_protocol;
mod h2o;
mod synth;
mod user;

pub use egopat3d::{
    egopat_clip_ids, egopat_split_records, EGOPAT_FRAME, EGOPAT_MAX_FRAMES, EGOPAT_SEEN_SCENES,
    EGOPAT_UNSEEN_SCENES,
};
pub use epic_protocol::{ek_observed_times, EK_FUTURE, EK_PAST};
pub use h2o::{h2o_project, h2o_windows, H2O_STRIDE, H2O_WINDOW};
pub use synth::{read_manifest, SynthClipMeta, SynthManifest, MANIFEST};

use crate::clip::Clip;
use crate::error::DataError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The on-disk layouts [`load`] understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// EgoPAT3D-DT (USST release `EgoPAT3D-postproc/`).
    EgoPat3d,
    /// H2O-PT (USST release `Ego3DTraj/`).
    H2o,
    /// EPIC-KITCHENS-100, OCT / Diff-IP2D protocol.
    Ek100,
    /// EPIC-KITCHENS-55, OCT protocol.
    Ek55,
    /// EGTEA Gaze+, OCT protocol as far as it is known (see `docs/formats.md`).
    Egtea,
    /// The synthetic world (EgoPAT3D-DT layout plus `synth_manifest.json`).
    Synth,
    /// A user folder: frames or a video plus `waypoints.csv` / `waypoints.json`.
    User,
}

impl FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "egopat3d" | "egopat3d-dt" => Format::EgoPat3d,
            "h2o" | "h2o-pt" => Format::H2o,
            "ek100" => Format::Ek100,
            "ek55" => Format::Ek55,
            "egtea" | "eg" => Format::Egtea,
            "synth" => Format::Synth,
            "user" => Format::User,
            _ => {
                return Err(format!("unknown format `{s}` (egopat3d, h2o, ek100, ek55, egtea, synth, user)"))
            }
        })
    }
}

/// Which part of a dataset to load; serialised as its [`Split::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training split.
    Train,
    /// Validation split (EK: OCT's "validation", the trajectory evaluation set).
    Val,
    /// Test split (EgoPAT3D-DT: seen scenes; EK: OCT's "eval", the affordance set).
    Test,
    /// EgoPAT3D-DT unseen scenes 13–15 (`test_novel` in USST).
    TestUnseen,
}

impl Split {
    /// All splits: train, val, test, test_unseen.
    pub const ALL: [Split; 4] = [Split::Train, Split::Val, Split::Test, Split::TestUnseen];

    /// The split's name as the CLI and the synth manifest spell it.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
            Split::TestUnseen => "test_unseen",
        }
    }

    /// The same as [`Split::name`]: the synth manifest's label of the split.
    pub fn label(self) -> &'static str {
        self.name()
    }
}

impl FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "train" => Split::Train,
            "val" | "validation" => Split::Val,
            "test" => Split::Test,
            "test_unseen" | "test_novel" | "unseen" => Split::TestUnseen,
            _ => return Err(format!("unknown split `{s}` (train, val, test, test_unseen)")),
        })
    }
}

/// Protocol options that the reference code fixes but that real data may need changed.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadOptions {
    /// EK: sample with the reference's hard-coded 60 fps (`ori_fps = 60`) instead of each
    /// video's real fps from the video-info csv.
    pub ek_fps_compat: bool,
    /// EGTEA: native frame rate used for the 4 fps sampling (the dataset documents 24 fps; not
    /// verified against OCT's label generation).
    pub egtea_fps: f64,
    /// EGTEA: the action csv giving `uid, video_id, start_frame` (and optionally `verb_class`);
    /// default `<root>/egtea.csv`. Without it, past frame ids cannot be computed.
    pub egtea_csv: Option<PathBuf>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions { ek_fps_compat: false, egtea_fps: 24.0, egtea_csv: None }
    }
}

/// Load the clips of `split` from a dataset in `format` under `root`.
pub fn load(format: Format, root: &Path, split: Split, opts: &LoadOptions) -> Result<Vec<Clip>, DataError> {
    if !root.is_dir() {
        return Err(DataError::missing(root, "dataset root folder"));
    }
    match format {
        Format::EgoPat3d => egopat3d::load(root, split),
        Format::Synth => synth::load(root, split),
        Format::H2o => h2o::load(root, split),
        Format::Ek100 => epic_protocol::load(epic_protocol::Dataset::Ek100, root, split, opts),
        Format::Ek55 => epic_protocol::load(epic_protocol::Dataset::Ek55, root, split, opts),
        Format::Egtea => epic_protocol::load(epic_protocol::Dataset::Egtea, root, split, opts),
        Format::User => user::load(root),
    }
}

/// `floor(0.6 · n)`, the observation split of the USST family and of the MADiff code, in exact
/// integer arithmetic.
pub fn n_obs_for(n: usize) -> usize {
    n * 3 / 5
}

/// Sorted entries of a folder (names), or an error naming it.
pub(crate) fn list_dir(dir: &Path) -> Result<Vec<(String, PathBuf)>, DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| DataError::io(dir, e))?;
        out.push((e.file_name().to_string_lossy().into_owned(), e.path()));
    }
    out.sort();
    Ok(out)
}
