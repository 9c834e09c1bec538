//! OCT (hoi-forecast) label files: the training labels `labels/label_<uid>.pkl`
//! and the MTurk evaluation labels `ek100_eval_labels.pkl` / `ek55_eval_labels.pkl`.
//!
//! Only the fields the adapters use are interpreted; the scipy `fit_curve` splines, raw box
//! `centers` and object tracks are skipped (the pickle reader turns the splines into
//! [`Value::Unknown`], so their presence is not an error).

use crate::clip::Homography;
use crate::error::DataError;
use crate::fields::{array, join, matrices, req, rows_f64, uint_list};
use crate::pickle::{self, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// OCT's frame size: trajectories are in pixels of the 456×256 frames.
pub const OCT_FRAME: (u32, u32) = (456, 256);

/// One hand's track in a training label.
#[derive(Debug, Clone, PartialEq)]
pub struct HandTrack {
    /// `traj`: (N, 2) canvas pixels of the 456×256 frame, one row per label-window frame.
    pub traj: Vec<[f64; 2]>,
    /// `fill_indices`: window steps with a detection (the others are spline-interpolated).
    pub fill_indices: Vec<u64>,
}

/// A training label `label_<uid>.pkl`.
#[derive(Debug, Clone, PartialEq)]
pub struct OctLabel {
    /// `frame_indices`: frame numbers of the label window (first = last observed frame).
    pub frame_indices: Vec<u64>,
    /// `homography`: element k maps window frame k → window frame 0 (the canvas).
    pub homography: Vec<Homography>,
    /// `contact`: per window frame.
    pub contact: Vec<bool>,
    /// `hand_trajs.LEFT`, when present (present iff the future track is usable).
    pub left: Option<HandTrack>,
    /// `hand_trajs.RIGHT`, when present.
    pub right: Option<HandTrack>,
    /// `affordance.select_points_homo`: (K, 2) contact points in canvas pixels; empty if absent.
    pub contact_points: Vec<[f64; 2]>,
}

fn hand_track(v: &Value, file: &Path, field: &str) -> Result<HandTrack, DataError> {
    let traj = rows_f64(req(v, file, field, "traj")?, file, &join(field, "traj"), 2)?;
    let fill_indices = match v.get("fill_indices") {
        Some(f) if !f.is_none() => uint_list(f, file, &join(field, "fill_indices"))?,
        _ => Vec::new(),
    };
    Ok(HandTrack { traj: traj.into_iter().map(|r| [r[0], r[1]]).collect(), fill_indices })
}

/// Interpret a parsed training label.
pub fn parse_label(v: &Value, file: &Path) -> Result<OctLabel, DataError> {
    let frame_indices = uint_list(req(v, file, "", "frame_indices")?, file, "frame_indices")?;
    let homography = match v.get("homography") {
        Some(h) if !h.is_none() => {
            let items = h.as_list().map(|l| l.to_vec()).unwrap_or_else(|| vec![h.clone()]);
            let mut out = Vec::new();
            for (k, it) in items.iter().enumerate() {
                let f = format!("homography[{k}]");
                let a = array(it, file, &f)?;
                if a.shape == [3, 3] {
                    let m = a.to_f64();
                    out.push([[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]]);
                } else if a.shape.len() == 3 && items.len() == 1 {
                    out = matrices::<3>(&a, file, "homography")?;
                } else {
                    return Err(DataError::field(
                        file,
                        f,
                        format!("expected a 3×3 matrix, found shape {:?}", a.shape),
                    ));
                }
            }
            if out.iter().flatten().flatten().any(|x| !x.is_finite()) {
                return Err(DataError::field(file, "homography", "non-finite value"));
            }
            out
        }
        _ => Vec::new(),
    };
    let contact = match v.get("contact") {
        Some(c) if !c.is_none() => array(c, file, "contact")?.to_bool(),
        _ => Vec::new(),
    };
    let hands = req(v, file, "", "hand_trajs")?;
    if hands.as_dict().is_none() {
        return Err(DataError::field(file, "hand_trajs", format!("expected a dict, found {hands}")));
    }
    let side = |k: &str| -> Result<Option<HandTrack>, DataError> {
        match hands.get(k) {
            Some(h) if !h.is_none() => Ok(Some(hand_track(h, file, &format!("hand_trajs.{k}"))?)),
            _ => Ok(None),
        }
    };
    let (left, right) = (side("LEFT")?, side("RIGHT")?);
    let contact_points = match v.get("affordance").and_then(|a| a.get("select_points_homo")) {
        Some(p) if !p.is_none() => {
            rows_f64(p, file, "affordance.select_points_homo", 2)?.into_iter().map(|r| [r[0], r[1]]).collect()
        }
        _ => Vec::new(),
    };
    Ok(OctLabel { frame_indices, homography, contact, left, right, contact_points })
}

/// Read `label_<uid>.pkl`.
pub fn read_label(path: &Path) -> Result<OctLabel, DataError> {
    parse_label(&pickle::read(path)?, path)
}

/// One clip's evaluation label.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalLabel {
    /// `RIGHT`: (5, 2) normalised canvas trajectory, first row = last observed frame.
    pub right: Option<Vec<[f64; 2]>>,
    /// `LEFT`: likewise.
    pub left: Option<Vec<[f64; 2]>>,
    /// `norm_contacts`: (n, 2) normalised ground-truth contact points.
    pub norm_contacts: Vec<[f64; 2]>,
}

/// Read `ek*_eval_labels.pkl`: a dict uid (int) → label.
pub fn read_eval_labels(path: &Path) -> Result<BTreeMap<u64, EvalLabel>, DataError> {
    parse_eval_labels(&pickle::read(path)?, path)
}

/// Interpret a parsed `ek*_eval_labels.pkl`; `path` names it in errors.
pub fn parse_eval_labels(v: &Value, path: &Path) -> Result<BTreeMap<u64, EvalLabel>, DataError> {
    let items = v
        .as_dict()
        .ok_or_else(|| DataError::field(path, "(top level)", format!("expected a dict, found {v}")))?;
    let mut out = BTreeMap::new();
    for (k, x) in items {
        let uid = match k {
            Value::Int(i) if *i >= 0 => *i as u64,
            Value::Str(s) => {
                s.parse().map_err(|_| DataError::field(path, format!("[{s:?}]"), "key is not a uid"))?
            }
            other => return Err(DataError::field(path, format!("[{other}]"), "key is not a uid")),
        };
        let f = format!("[{uid}]");
        let pts = |key: &str| -> Result<Option<Vec<[f64; 2]>>, DataError> {
            match x.get(key) {
                Some(p) if !p.is_none() => Ok(Some(
                    rows_f64(p, path, &join(&f, key), 2)?.into_iter().map(|r| [r[0], r[1]]).collect(),
                )),
                _ => Ok(None),
            }
        };
        if x.as_dict().is_none() {
            return Err(DataError::field(path, f, format!("expected a dict, found {x}")));
        }
        let label = EvalLabel {
            right: pts("RIGHT")?,
            left: pts("LEFT")?,
            norm_contacts: pts("norm_contacts")?.unwrap_or_default(),
        };
        out.insert(uid, label);
    }
    Ok(out)
}
