//! The figures a run writes (thin wrappers over `madiff-viz`, errors named by file).

use crate::error::{Result, TrainError};
use std::path::Path;

/// Loss (and validation) curves over epochs as a PNG.
pub fn loss_curves(path: &Path, title: &str, series: &[(&str, &[(f64, f64)])]) -> Result<()> {
    madiff_viz::loss_curves(path, title, series).map_err(|e| TrainError::input(path, "png", e.to_string()))
}
