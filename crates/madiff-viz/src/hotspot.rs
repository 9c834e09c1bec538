//! A hotspot heatmap alone: the 32×32 grid upscaled 16× with a colour bar.

use crate::canvas::{de, draw_on};
use crate::colormap::turbo;
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use crate::png::write_png_atomic;
use image::{Rgb, RgbImage};
use plotters::prelude::*;
use std::path::Path;

/// Pixels per heatmap cell.
pub const CELL: u32 = 16;
/// Width of the colour-bar panel to the right of the map.
pub const BAR_PANEL: u32 = 72;

/// Output size of [`hotspot_map`]: `(32·16 + 72) × (32·16)`.
pub fn hotspot_size() -> (u32, u32) {
    (32 * CELL + BAR_PANEL, 32 * CELL)
}

/// Writes a `[row][col]` heatmap (values expected in `[0, 1]`, clamped) as a PNG.
pub fn hotspot_map(path: &Path, heatmap: &[[f32; 32]; 32]) -> Result<()> {
    if heatmap.iter().flatten().any(|v| !v.is_finite()) {
        return Err(VizError::BadInput {
            path: path.to_path_buf(),
            field: "heatmap".into(),
            reason: "holds a non-finite value".into(),
        });
    }
    let (w, h) = hotspot_size();
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    for y in 0..h {
        for x in 0..32 * CELL {
            img.put_pixel(x, y, Rgb(turbo(heatmap[(y / CELL) as usize][(x / CELL) as usize])));
        }
        // Colour bar: 1 at the top, 0 at the bottom.
        let v = 1.0 - y as f32 / (h - 1) as f32;
        for x in 32 * CELL + 12..32 * CELL + 32 {
            img.put_pixel(x, y, Rgb(turbo(v)));
        }
    }
    draw_on(path, &mut img, |root| {
        let x = (32 * CELL + 36) as i32;
        let style = (FAMILY, 15).into_font().color(&BLACK);
        root.draw(&Text::new("1.0", (x, 2), style.clone())).map_err(de)?;
        root.draw(&Text::new("0.5", (x, h as i32 / 2 - 8), style.clone())).map_err(de)?;
        root.draw(&Text::new("0.0", (x, h as i32 - 18), style)).map_err(de)?;
        Ok(())
    })?;
    write_png_atomic(path, &img)
}
