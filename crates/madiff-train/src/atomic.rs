//! Atomic file writes (`madiff_data::write_atomic`: a temporary file beside the target, then a
//! rename), creating the target's folder first.

use crate::error::{Result, TrainError};
use std::path::Path;

/// Writes `bytes` to `path` so that readers see the old file or the whole new one.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    }
    Ok(madiff_data::write_atomic(path, bytes)?)
}
