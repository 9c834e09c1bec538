//! The figures a run writes (thin wrappers over `madiff-viz`, errors named by file).

use madiff_experiment::error::{Result, TrainError};
use std::path::Path;

/// Loss (and validation) curves over epochs as a PNG, logarithmic y axis (losses fall over
/// orders of magnitude).
pub fn loss_curves(path: &Path, title: &str, series: &[(&str, &[(f64, f64)])]) -> Result<()> {
    let plot = madiff_viz::LossPlot { x_label: "epoch".into(), log_y: true, ..Default::default() };
    madiff_viz::loss_curves_with(path, title, series, &plot)
        .map_err(|e| TrainError::input(path, "png", e.to_string()))
}
