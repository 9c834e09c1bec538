//! USST's trajectory pickles (peers.md §1.4, §1.5; official-code.md §8.1, §8.2): EgoPAT3D-DT
//! `trajectory_repair/<scene>/<record>/<clip>.pkl` and H2O-PT `traj/<sample>.pkl`.

use crate::error::DataError;
use crate::fields::{array, float, join, matrices, req, rows_f64, uint};
use crate::pickle::{self, Value};
use std::path::Path;

/// An EgoPAT3D-DT trajectory file.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoPatTrajectory {
    /// `traj2d`: (T, 2) pixels of the 960×540 frame of each frame itself.
    pub traj2d: Vec<[f64; 2]>,
    /// `traj3d`: (T, 3) metres in the current camera frame; empty when absent.
    pub traj3d: Vec<[f64; 3]>,
    /// `num_preserve`: frames kept after USST's depth repair (defaults to T).
    pub num_preserve: usize,
}

/// Interpret a parsed EgoPAT3D-DT trajectory pickle.
pub fn parse_egopat_trajectory(v: &Value, file: &Path) -> Result<EgoPatTrajectory, DataError> {
    let traj2d: Vec<[f64; 2]> =
        rows_f64(req(v, file, "", "traj2d")?, file, "traj2d", 2)?.into_iter().map(|r| [r[0], r[1]]).collect();
    let traj3d = match v.get("traj3d") {
        Some(t) if !t.is_none() => {
            rows_f64(t, file, "traj3d", 3)?.into_iter().map(|r| [r[0], r[1], r[2]]).collect()
        }
        _ => Vec::new(),
    };
    let num_preserve = match v.get("num_preserve") {
        Some(n) if !n.is_none() => uint(n, file, "num_preserve")? as usize,
        _ => traj2d.len(),
    };
    Ok(EgoPatTrajectory { traj2d, traj3d, num_preserve })
}

/// Read an EgoPAT3D-DT trajectory pickle.
pub fn read_egopat_trajectory(path: &Path) -> Result<EgoPatTrajectory, DataError> {
    parse_egopat_trajectory(&pickle::read(path)?, path)
}

/// One contiguous annotated run of an H2O-PT hand.
#[derive(Debug, Clone, PartialEq)]
pub struct H2oSegment {
    /// `traj3d`: (L, 3) world metres of the hand centre.
    pub traj3d: Vec<[f64; 3]>,
    /// `cam2world`: (L, 4, 4) camera → world pose of each frame.
    pub cam2world: Vec<[[f64; 4]; 4]>,
    /// `start`: first video frame (inclusive).
    pub start: u64,
    /// `end`: last video frame (inclusive).
    pub end: u64,
}

/// Pinhole intrinsics of an H2O-PT video.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length x (pixels).
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// An H2O-PT trajectory file.
#[derive(Debug, Clone, PartialEq)]
pub struct H2oTrajectory {
    /// `left_hand` segments.
    pub left: Vec<H2oSegment>,
    /// `right_hand` segments.
    pub right: Vec<H2oSegment>,
    /// `intrinsics`.
    pub intrinsics: Intrinsics,
}

fn segment(v: &Value, file: &Path, field: &str) -> Result<H2oSegment, DataError> {
    let traj3d: Vec<[f64; 3]> = rows_f64(req(v, file, field, "traj3d")?, file, &join(field, "traj3d"), 3)?
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    let cf = join(field, "cam2world");
    let cam2world = matrices::<4>(&array(req(v, file, field, "cam2world")?, file, &cf)?, file, &cf)?;
    if cam2world.len() != traj3d.len() {
        return Err(DataError::field(
            file,
            cf,
            format!("{} poses for {} points", cam2world.len(), traj3d.len()),
        ));
    }
    let start = uint(req(v, file, field, "start")?, file, &join(field, "start"))?;
    let end = uint(req(v, file, field, "end")?, file, &join(field, "end"))?;
    if end >= u32::MAX as u64 / 2 {
        return Err(DataError::field(file, join(field, "end"), format!("frame {end} is out of range")));
    }
    if end + 1 < start || end + 1 - start != traj3d.len() as u64 {
        return Err(DataError::field(
            file,
            join(field, "end"),
            format!("start {start}..=end {end} does not span the {} points", traj3d.len()),
        ));
    }
    Ok(H2oSegment { traj3d, cam2world, start, end })
}

/// Interpret a parsed H2O-PT trajectory pickle.
pub fn parse_h2o_trajectory(v: &Value, file: &Path) -> Result<H2oTrajectory, DataError> {
    let hand = |key: &str| -> Result<Vec<H2oSegment>, DataError> {
        let l = req(v, file, "", key)?;
        let items =
            l.as_list().ok_or_else(|| DataError::field(file, key, format!("expected a list, found {l}")))?;
        items.iter().enumerate().map(|(i, s)| segment(s, file, &format!("{key}[{i}]"))).collect()
    };
    let k = req(v, file, "", "intrinsics")?;
    let num = |key: &str| float(req(k, file, "intrinsics", key)?, file, &join("intrinsics", key));
    let dim = |key: &str| -> Result<u32, DataError> {
        let f = join("intrinsics", key);
        let x = num(key)?;
        if x >= 1.0 && x.fract() == 0.0 && x <= u32::MAX as f64 {
            Ok(x as u32)
        } else {
            Err(DataError::field(file, f, format!("{x} is not a positive integer size")))
        }
    };
    let intrinsics = Intrinsics {
        fx: num("fx")?,
        fy: num("fy")?,
        cx: num("cx")?,
        cy: num("cy")?,
        width: dim("width")?,
        height: dim("height")?,
    };
    Ok(H2oTrajectory { left: hand("left_hand")?, right: hand("right_hand")?, intrinsics })
}

/// Read an H2O-PT trajectory pickle.
pub fn read_h2o_trajectory(path: &Path) -> Result<H2oTrajectory, DataError> {
    parse_h2o_trajectory(&pickle::read(path)?, path)
}
