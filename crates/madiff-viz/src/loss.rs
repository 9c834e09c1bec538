//! Loss curves: one line per named series over steps or epochs.

use crate::canvas::{de, draw_on, PALETTE};
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use crate::png::write_png_atomic;
use image::RgbImage;
use plotters::prelude::*;
use std::path::Path;

/// Layout of a loss plot.
#[derive(Debug, Clone, PartialEq)]
pub struct LossPlot {
    /// Label of the x axis (`step`, `epoch`).
    pub x_label: String,
    /// Logarithmic y axis (non-positive values are left out).
    pub log_y: bool,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for LossPlot {
    fn default() -> Self {
        LossPlot { x_label: "step".into(), log_y: false, width: 800, height: 500 }
    }
}

/// Plots `series` (name, `(x, y)` points) as lines with a legend, linear y axis, 800×500 PNG.
pub fn loss_curves(path: &Path, title: &str, series: &[(&str, &[(f64, f64)])]) -> Result<()> {
    loss_curves_with(path, title, series, &LossPlot::default())
}

/// [`loss_curves`] with a layout (log-y, size). Non-finite points are skipped; an error is
/// returned when no drawable point remains.
pub fn loss_curves_with(
    path: &Path,
    title: &str,
    series: &[(&str, &[(f64, f64)])],
    plot: &LossPlot,
) -> Result<()> {
    let bad = |reason: &str| VizError::BadInput {
        path: path.to_path_buf(),
        field: "series".into(),
        reason: reason.into(),
    };
    // With a log axis the values are drawn as log10(y) and the tick labels undo it.
    let transformed: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(name, pts)| {
            let kept = pts
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite() && (!plot.log_y || *y > 0.0))
                .map(|&(x, y)| (x, if plot.log_y { y.log10() } else { y }))
                .collect();
            (*name, kept)
        })
        .collect();
    let all: Vec<(f64, f64)> = transformed.iter().flat_map(|(_, p)| p.iter().copied()).collect();
    if all.is_empty() {
        return Err(bad(if plot.log_y {
            "no finite positive point to draw on a log axis"
        } else {
            "no finite point to draw"
        }));
    }
    if plot.width < 200 || plot.height < 150 {
        return Err(VizError::BadInput {
            path: path.to_path_buf(),
            field: "plot size".into(),
            reason: format!("{}×{} is too small (at least 200×150)", plot.width, plot.height),
        });
    }
    let pad = |lo: f64, hi: f64| {
        if hi - lo < 1e-12 {
            (lo - 0.5, hi + 0.5)
        } else {
            let m = (hi - lo) * 0.05;
            (lo - m, hi + m)
        }
    };
    let (x0, x1) = pad(
        all.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
        all.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = pad(
        all.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
        all.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max),
    );
    let mut img = RgbImage::from_pixel(plot.width, plot.height, image::Rgb([255, 255, 255]));
    let log_y = plot.log_y;
    draw_on(path, &mut img, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(de)?;
        let y_fmt = |v: &f64| {
            if log_y {
                format!("{:.1e}", 10f64.powf(*v))
            } else {
                format!("{v:.3}")
            }
        };
        chart
            .configure_mesh()
            .x_desc(plot.x_label.as_str())
            .x_label_formatter(&|v: &f64| {
                if (v - v.round()).abs() < 1e-9 {
                    format!("{v:.0}")
                } else {
                    format!("{v:.2}")
                }
            })
            .y_desc(if log_y { "loss (log)" } else { "loss" })
            .label_style((FAMILY, 14))
            .y_label_formatter(&y_fmt)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(de)?;
        for (i, (name, pts)) in transformed.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                .map_err(de)?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 15))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(de)
    })?;
    write_png_atomic(path, &img)
}
