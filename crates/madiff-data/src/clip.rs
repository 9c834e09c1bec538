//! The one clip type every dataset adapter produces and every consumer (training, evaluation,
//! export) reads.

use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::PathBuf;

/// Which frame a clip's waypoints are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Canvas {
    /// The clip's first frame (EgoPAT3D-DT with odometry, H2O-PT homographies, MADiff release).
    First,
    /// The last observed frame (EK55 / EK100 / EGTEA protocol).
    Last,
    /// Each waypoint in its own frame's pixels (EgoPAT3D-DT and H2O-PT 2D targets).
    Local,
}

/// Which hand a clip follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hand {
    /// The camera wearer's left hand.
    Left,
    /// The camera wearer's right hand.
    Right,
}

/// Where a clip's images come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum FrameSource {
    /// A video file; `frames` index its decoded frames (0-based).
    Video {
        /// The video file.
        path: PathBuf,
        /// Decoded frame indices, in clip order.
        frames: Vec<usize>,
    },
    /// One image file per clip frame, in clip order.
    Files(Vec<PathBuf>),
}

/// Precomputed per-frame visual features: rows `frames` of a `(F, C, 7, 12)` f32 `.npy`
/// (the official GLIP layout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureRef {
    /// The `.npy` file.
    pub path: PathBuf,
    /// The rows of that file belonging to this clip, in clip order.
    pub frames: Range<usize>,
}

pub use madiff_linalg::homography::Homography;

/// One hand's trajectory clip, as a dataset protocol defines it.
///
/// `points` holds all `n_valid` waypoints (past then future) in normalised `[0, 1]` coordinates
/// of the protocol's target frame (`frame_size` pixels), not centred; `point_valid[i]` says
/// whether point `i` carries ground truth (EK: inside the canvas image; padding: false).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Clip {
    /// Protocol identifier (EgoPAT3D-DT `<scene>/<record>/<clip>`, H2O-PT
    /// `<sample>/<hand>/<window start>`, EK: the uid).
    pub id: String,
    /// The hand, where known.
    pub hand: Option<Hand>,
    /// Width and height in pixels of the frame the normalised coordinates refer to.
    pub frame_size: (u32, u32),
    /// Waypoints, normalised `[x, y]`, past then future.
    pub points: Vec<[f32; 2]>,
    /// Per-point ground-truth validity, same length as `points`.
    pub point_valid: Vec<bool>,
    /// Number of observed (past) points; `points[n_obs..]` is the future.
    pub n_obs: usize,
    /// Source frame number of every point (dataset numbering).
    pub frame_ids: Vec<u32>,
    /// Which frame the waypoints are expressed in.
    pub canvas: Canvas,
    /// Per point, the homography mapping that frame's pixels into the canvas frame (as the
    /// official loaders feed MotionEncoder), when known.
    pub homographies: Option<Vec<Homography>>,
    /// Precomputed visual features, when the dataset has them.
    pub features: Option<FeatureRef>,
    /// The clip's images, when available.
    pub frames: Option<FrameSource>,
    /// Ground-truth contact points (normalised canvas coordinates); empty when unknown.
    pub affordance: Vec<[f32; 2]>,
    /// Verb label, when known.
    pub verb: Option<String>,
}

impl Clip {
    /// Number of waypoints with a slot in the clip (past + future).
    pub fn n_valid(&self) -> usize {
        self.points.len()
    }

    /// The observed waypoints.
    pub fn past(&self) -> &[[f32; 2]] {
        &self.points[..self.n_obs]
    }

    /// The waypoints to predict.
    pub fn future(&self) -> &[[f32; 2]] {
        &self.points[self.n_obs..]
    }

    /// Validity of the waypoints to predict.
    pub fn future_valid(&self) -> &[bool] {
        &self.point_valid[self.n_obs..]
    }
}
