//! USST's trajectory pickles, as the USST and MADiff loaders read them: EgoPAT3D-DT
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

/// Pinhole intrinsics in pixels and the image size they belong to: an H2O-PT video's
/// `intrinsics`, or EgoPAT3D-DT's Kinect camera ([`Intrinsics::egopat_scaled`]).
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

/// EgoPAT3D-DT's Kinect colour intrinsics at 3840×2160, `(fx, fy, ox, oy, w, h)` (the
/// constants of USST `src/EgoPAT3DLoader.py`).
const EGOPAT_4K: (f64, f64, f64, f64, f64, f64) =
    (1808.20276, 1807.94556, 1942.28662, 1123.82178, 3840.0, 2160.0);

impl Intrinsics {
    /// EgoPAT3D-DT's intrinsics scaled to a `width × height` frame (the 960×540 clips use 0.25;
    /// any size keeps the real field of view, ≈ 93° × 62°).
    pub fn egopat_scaled(width: u32, height: u32) -> Self {
        let (fx, fy, ox, oy, w, h) = EGOPAT_4K;
        let sx = width as f64 / w;
        let sy = height as f64 / h;
        Self { fx: fx * sx, fy: fy * sy, cx: ox * sx, cy: oy * sy, width, height }
    }

    /// The calibration matrix `K` (row-major).
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn egopat_intrinsics_scale_with_the_frame() {
        let k = Intrinsics::egopat_scaled(960, 540);
        assert_eq!((k.width, k.height), (960, 540));
        assert!((k.fx - 1808.20276 / 4.0).abs() < 1e-9 && (k.fy - 1807.94556 / 4.0).abs() < 1e-9);
        assert!((k.cx - 1942.28662 / 4.0).abs() < 1e-9 && (k.cy - 1123.82178 / 4.0).abs() < 1e-9);
        assert_eq!(k.matrix(), [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]);
        // The field of view does not depend on the size: ≈ 93° × 62°.
        let fov = |f: f64, n: u32| 2.0 * (n as f64 / (2.0 * f)).atan().to_degrees();
        let small = Intrinsics::egopat_scaled(320, 180);
        assert!((fov(small.fx, 320) - fov(k.fx, 960)).abs() < 1e-9);
        assert!((fov(k.fx, 960) - 93.4).abs() < 0.5 && (fov(k.fy, 540) - 61.7).abs() < 0.5);
    }
}
