//! Per-clip `.npy` side files: EgoPAT3D-DT odometry (T, 4, 4) f64, the MADiff-code motion
//! features (homography stacks (F, 3, 3) f64) and GLIP visual features
//! (F, 256, 7, 12) f32, opened as a lazy handle.

use crate::clip::{FeatureRef, Homography};
use crate::error::DataError;
use crate::fields::matrices;
use crate::npy;
use std::ops::Range;
use std::path::Path;

/// Read an odometry file: element t maps camera t points into camera t−1 (element 0 = I).
pub fn read_odometry(path: &Path) -> Result<Vec<[[f64; 4]; 4]>, DataError> {
    matrices::<4>(&npy::read(path)?, path, "(array)")
}

/// Read a motion-feature file: element k maps frame k pixels into the canvas frame.
pub fn read_homographies(path: &Path) -> Result<Vec<Homography>, DataError> {
    matrices::<3>(&npy::read(path)?, path, "(array)")
}

/// A GLIP feature file's frame count and per-frame shape, read from its header only.
#[derive(Debug, Clone, PartialEq)]
pub struct GlipInfo {
    /// Number of frames F.
    pub frames: usize,
    /// Per-frame shape `(C, 7, 12)` (C = 256 in the official features).
    pub frame_shape: [usize; 3],
}

/// Check a GLIP `.npy` file (4-d float32) and return its shape.
pub fn glip_info(path: &Path) -> Result<GlipInfo, DataError> {
    let (shape, descr) = npy::read_shape(path)?;
    if shape.len() != 4 {
        return Err(DataError::Npy {
            path: path.into(),
            msg: format!("expected shape (F, C, 7, 12), found {shape:?}"),
        });
    }
    if descr.trim_start_matches(['<', '=', '|']) != "f4" {
        return Err(DataError::Npy {
            path: path.into(),
            msg: format!("expected float32 features, found dtype `{descr}`"),
        });
    }
    Ok(GlipInfo { frames: shape[0], frame_shape: [shape[1], shape[2], shape[3]] })
}

/// A handle on rows `rows` of a GLIP file, checking that the file has them.
pub fn glip_handle(path: &Path, rows: Range<usize>) -> Result<FeatureRef, DataError> {
    let info = glip_info(path)?;
    if rows.end > info.frames {
        return Err(DataError::Npy {
            path: path.into(),
            msg: format!("clip needs feature rows {rows:?}, file has {} frames", info.frames),
        });
    }
    Ok(FeatureRef { path: path.to_path_buf(), frames: rows })
}

/// Load the rows of a feature handle as f32, `(rows, C·7·12)` flattened row-major.
pub fn load_features(f: &FeatureRef) -> Result<(Vec<f32>, [usize; 3]), DataError> {
    let a = npy::read(&f.path)?;
    if a.shape.len() != 4 || f.frames.end > a.shape[0] {
        return Err(DataError::Npy {
            path: f.path.clone(),
            msg: format!("shape {:?} lacks rows {:?}", a.shape, f.frames),
        });
    }
    let per = a.shape[1] * a.shape[2] * a.shape[3];
    let v = a.to_f32();
    Ok((v[f.frames.start * per..f.frames.end * per].to_vec(), [a.shape[1], a.shape[2], a.shape[3]]))
}
