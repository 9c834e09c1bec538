//! A contact sheet: the frames of a clip side by side in a grid, each with the hand track drawn
//! up to that frame.

use crate::canvas::{de, draw_on, PALETTE};
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use crate::png::write_png_atomic;
use image::{imageops::FilterType, Rgb, RgbImage};
use plotters::prelude::*;
use std::path::Path;

/// Width of one tile in pixels.
pub const TILE_WIDTH: u32 = 256;
/// Gap between tiles.
pub const GAP: u32 = 4;

/// Columns and tile height of a sheet of `n` frames of `w × h`.
fn layout(n: usize, w: u32, h: u32) -> (u32, u32, u32) {
    let cols = (n as f64).sqrt().ceil().max(1.0) as u32;
    let rows = (n as u32).div_ceil(cols);
    let tile_h = ((h as u64 * TILE_WIDTH as u64) / w as u64).max(1) as u32;
    (cols, rows, tile_h)
}

/// Output size of [`track_over_frames`] for `n` frames of `w × h`: a grid of
/// `ceil(sqrt(n))` columns of 256-pixel-wide tiles (aspect kept) with 4-pixel gaps.
pub fn sheet_size(n: usize, w: u32, h: u32) -> (u32, u32) {
    let (cols, rows, tile_h) = layout(n, w, h);
    (cols * TILE_WIDTH + (cols + 1) * GAP, rows * tile_h + (rows + 1) * GAP)
}

/// Writes a contact sheet of `frames` (all the same size). Each track has one entry per frame:
/// the hand's normalised `[x, y]` in that frame's own pixels, or `None` where it is unknown.
/// Tile `i` shows the track's trail over frames `0..=i` and a dot at frame `i`; tracks take the
/// colours blue, orange, green, … in order.
pub fn track_over_frames(path: &Path, frames: &[RgbImage], tracks: &[&[Option<[f32; 2]>]]) -> Result<()> {
    let bad = |field: &str, reason: String| VizError::BadInput {
        path: path.to_path_buf(),
        field: field.into(),
        reason,
    };
    let first = frames.first().ok_or_else(|| bad("frames", "no frame given".into()))?;
    let (fw, fh) = first.dimensions();
    if fw == 0 || fh == 0 {
        return Err(bad("frames", "frame 0 is empty".into()));
    }
    if let Some(i) = frames.iter().position(|f| f.dimensions() != (fw, fh)) {
        return Err(bad(
            "frames",
            format!("frame {i} is {:?}, frame 0 is {fw}×{fh}", frames[i].dimensions()),
        ));
    }
    for (t, track) in tracks.iter().enumerate() {
        if track.len() != frames.len() {
            return Err(bad(
                "tracks",
                format!("track {t} has {} entries for {} frames", track.len(), frames.len()),
            ));
        }
        if let Some(i) = track.iter().position(|p| p.is_some_and(|p| !(p[0].is_finite() && p[1].is_finite())))
        {
            return Err(bad("tracks", format!("track {t} point {i} is not finite")));
        }
    }
    let (cols, _, tile_h) = layout(frames.len(), fw, fh);
    let (w, h) = sheet_size(frames.len(), fw, fh);
    let mut img = RgbImage::from_pixel(w, h, Rgb([30, 30, 30]));
    for (i, f) in frames.iter().enumerate() {
        // Each tile is drawn on its own, so a point outside its frame is clipped to the tile.
        let mut tile = image::imageops::resize(f, TILE_WIDTH, tile_h, FilterType::Triangle);
        let px =
            |p: &[f32; 2]| ((p[0] * TILE_WIDTH as f32).round() as i32, (p[1] * tile_h as f32).round() as i32);
        draw_on(path, &mut tile, |root| {
            for (t, track) in tracks.iter().enumerate() {
                let colour = PALETTE[t % PALETTE.len()];
                let trail: Vec<(i32, i32)> = track[..=i].iter().flatten().map(px).collect();
                root.draw(&PathElement::new(trail, colour.stroke_width(2))).map_err(de)?;
                if let Some(p) = &track[i] {
                    root.draw(&Circle::new(px(p), 5, colour.filled())).map_err(de)?;
                    root.draw(&Circle::new(px(p), 6, WHITE.stroke_width(1))).map_err(de)?;
                }
            }
            root.draw(&Rectangle::new([(2, 2), (62, 22)], BLACK.mix(0.6).filled())).map_err(de)?;
            root.draw(&Text::new(format!("t = {i}"), (6, 4), (FAMILY, 14).into_font().color(&WHITE)))
                .map_err(de)
        })?;
        let (c, r) = (i as u32 % cols, i as u32 / cols);
        let (x0, y0) = (GAP + c * (TILE_WIDTH + GAP), GAP + r * (tile_h + GAP));
        image::imageops::replace(&mut img, &tile, x0 as i64, y0 as i64);
    }
    write_png_atomic(path, &img)
}
