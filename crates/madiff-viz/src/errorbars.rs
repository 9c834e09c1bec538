//! Mean ± std per method: one panel per metric, a dot at the mean and a bar over ± one standard
//! deviation, methods as rows.

use crate::canvas::{de, draw_on, PALETTE};
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use crate::png::write_png_atomic;
use image::RgbImage;
use plotters::prelude::*;
use std::path::Path;

/// One method's value in a panel: its name, mean and standard deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorBar {
    /// The method's name (the row's label).
    pub name: String,
    /// Mean over the runs.
    pub mean: f64,
    /// Standard deviation over the runs (the bar spans mean ± std).
    pub std: f64,
}

/// One panel: a metric's title and every method's bar, drawn top to bottom in this order.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorPanel {
    /// The metric (x axis title), e.g. `ADE (lower is better)`.
    pub title: String,
    /// The methods' values.
    pub bars: Vec<ErrorBar>,
}

/// Draws `panels` side by side as a PNG (each 420 px wide, 34 px per method), titled `title`.
/// Non-finite values are an error naming the method and the panel.
pub fn error_bars(path: &Path, title: &str, panels: &[ErrorPanel]) -> Result<()> {
    let bad = |field: String, reason: String| VizError::BadInput { path: path.to_path_buf(), field, reason };
    if panels.is_empty() || panels.iter().any(|p| p.bars.is_empty()) {
        return Err(bad("panels".into(), "nothing to draw: a panel without methods".into()));
    }
    for p in panels {
        if let Some(b) = p.bars.iter().find(|b| !(b.mean.is_finite() && b.std.is_finite() && b.std >= 0.0)) {
            return Err(bad(
                format!("{} / {}", p.title, b.name),
                format!("mean {} ± {} is not a finite value with a non-negative spread", b.mean, b.std),
            ));
        }
    }
    let rows = panels.iter().map(|p| p.bars.len()).max().unwrap_or(1);
    let label_w = 200u32;
    let panel_w = 420u32;
    let (w, h) = (label_w + panel_w * panels.len() as u32, 90 + 34 * rows as u32);
    let mut img = RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    draw_on(path, &mut img, |root| {
        let root = root.titled(title, (FAMILY, 20)).map_err(de)?;
        let (labels, rest) = root.split_horizontally(label_w);
        let areas = rest.split_evenly((1, panels.len()));
        for (k, (area, p)) in areas.iter().zip(panels).enumerate() {
            let lo = p.bars.iter().map(|b| b.mean - b.std).fold(f64::INFINITY, f64::min);
            let hi = p.bars.iter().map(|b| b.mean + b.std).fold(f64::NEG_INFINITY, f64::max);
            let m = ((hi - lo) * 0.08).max(1e-6);
            let n = p.bars.len();
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(40)
                .y_label_area_size(0)
                .build_cartesian_2d((lo - m)..(hi + m), 0f64..n as f64)
                .map_err(de)?;
            chart
                .configure_mesh()
                .disable_y_mesh()
                .y_labels(0)
                .x_labels(5)
                .x_desc(p.title.as_str())
                .label_style((FAMILY, 13))
                .x_label_formatter(&|v: &f64| format!("{v:.3}"))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(de)?;
            for (i, b) in p.bars.iter().enumerate() {
                let y = n as f64 - i as f64 - 0.5;
                let colour = PALETTE[i % PALETTE.len()];
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(b.mean - b.std, y), (b.mean + b.std, y)],
                        colour.stroke_width(3),
                    )))
                    .map_err(de)?;
                for x in [b.mean - b.std, b.mean + b.std] {
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(x, y - 0.2), (x, y + 0.2)],
                            colour.stroke_width(2),
                        )))
                        .map_err(de)?;
                }
                chart
                    .draw_series(std::iter::once(Circle::new((b.mean, y), 5, colour.filled())))
                    .map_err(de)?;
            }
            // The method names once, left of the first panel, level with its rows.
            if k == 0 {
                for (i, b) in p.bars.iter().enumerate() {
                    let y = n as f64 - i as f64 - 0.5;
                    let (_, py) = chart.backend_coord(&(lo, y));
                    let top = labels.get_base_pixel().1;
                    labels.draw(&Text::new(b.name.clone(), (8, py - top - 8), (FAMILY, 15))).map_err(de)?;
                }
            }
        }
        Ok(())
    })?;
    write_png_atomic(path, &img)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(title: &str, vals: &[(f64, f64)]) -> ErrorPanel {
        ErrorPanel {
            title: title.into(),
            bars: vals
                .iter()
                .enumerate()
                .map(|(i, &(mean, std))| ErrorBar { name: format!("method {i}"), mean, std })
                .collect(),
        }
    }

    #[test]
    fn draws_every_panel_and_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.png");
        let panels = [
            panel("ADE", &[(0.06, 0.004), (0.07, 0.0), (0.11, 0.01)]),
            panel("FDE", &[(0.08, 0.01), (0.09, 0.002), (0.2, 0.0)]),
        ];
        error_bars(&path, "mean ± std over 3 seeds", &panels).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (200 + 2 * 420, 90 + 3 * 34));
        // Coloured pixels (the bars and dots) are there, not only the white page and grey grid.
        let coloured = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        assert!(coloured > 50, "{coloured} pixels of the first method's colour");
    }

    #[test]
    fn a_non_finite_value_is_refused_naming_the_method() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bars.png");
        let e = error_bars(&path, "t", &[panel("ADE", &[(0.06, 0.004), (f64::NAN, 0.0)])])
            .unwrap_err()
            .to_string();
        assert!(e.contains("method 1") && e.contains("ADE"), "{e}");
        assert!(!path.exists());
        assert!(error_bars(&path, "t", &[]).is_err());
    }
}
