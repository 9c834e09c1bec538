//! Drawing into an `RgbImage` with plotters' bitmap backend (no encoder: [`crate::png`] writes).

use crate::error::{Result, VizError};
use image::RgbImage;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Runs `draw` on a plotters drawing area backed by `img`'s pixels; errors name `path`.
pub fn draw_on<F>(path: &Path, img: &mut RgbImage, draw: F) -> Result<()>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> std::result::Result<(), String>,
{
    crate::font::ensure_registered();
    let (w, h) = img.dimensions();
    let err = |message: String| VizError::Draw { path: path.to_path_buf(), message };
    let backend =
        BitMapBackend::with_buffer_and_format(img.as_mut(), (w, h)).map_err(|e| err(e.to_string()))?;
    let root = backend.into_drawing_area();
    draw(&root).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))
}

/// Turns any displayable drawing error into the string [`draw_on`] expects.
pub fn de<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// A colour palette for several series (colour-blind-friendly Tableau-like).
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
