//! A prediction drawn over its canvas frame: past waypoints red, every sample faint white,
//! the sample mean bold white, the true future blue, the hotspot heatmap blended underneath.

use crate::canvas::{de, draw_on};
use crate::colormap::{sample_grid, turbo};
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use crate::png::write_png_atomic;
use image::{imageops::FilterType, RgbImage};
use plotters::prelude::*;
use std::path::Path;

/// Colour of observed waypoints.
pub const PAST: RGBColor = RGBColor(235, 30, 30);
/// Colour of predicted waypoints (samples faint, mean opaque).
pub const PREDICTED: RGBColor = RGBColor(255, 255, 255);
/// Colour of the true future.
pub const TRUTH: RGBColor = RGBColor(30, 110, 255);

/// Output size for a frame of `w × h`: the frame upscaled by the smallest integer factor that
/// makes it at least 512 pixels wide (small synthetic frames stay readable).
pub fn overlay_size(w: u32, h: u32) -> (u32, u32) {
    let s = 512u32.div_ceil(w.max(1)).max(1);
    (w * s, h * s)
}

fn check_points(path: &Path, field: &str, pts: &[[f32; 2]]) -> Result<()> {
    if let Some(i) = pts.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(VizError::BadInput {
            path: path.to_path_buf(),
            field: field.into(),
            reason: format!("waypoint {i} is not finite"),
        });
    }
    Ok(())
}

/// Blends a `[row][col]` heatmap over `img`: turbo colours with opacity 0.6·value.
pub fn blend_heatmap(img: &mut RgbImage, heatmap: &[[f32; 32]; 32]) {
    let (w, h) = img.dimensions();
    for (x, y, px) in img.enumerate_pixels_mut() {
        let v =
            sample_grid(heatmap, (x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32).clamp(0.0, 1.0);
        let a = 0.6 * v;
        let c = turbo(v);
        for (channel, &target) in px.0.iter_mut().zip(&c) {
            *channel = (*channel as f32 * (1.0 - a) + target as f32 * a).round() as u8;
        }
    }
}

/// What an overlay shows: normalised `[x, y]` waypoints of the frame, the heatmap indexed
/// `[row][col]` like `madiff_eval::Heatmap`, and an optional caption (bottom left).
#[derive(Clone, Copy)]
pub struct OverlayLayers<'a> {
    /// Observed waypoints (red).
    pub past: &'a [[f32; 2]],
    /// Every sample's future (faint white).
    pub samples: &'a [Vec<[f32; 2]>],
    /// The samples' mean (bold white).
    pub mean: &'a [[f32; 2]],
    /// The true future (blue), when known.
    pub truth: Option<&'a [[f32; 2]]>,
    /// The hotspot heatmap blended underneath.
    pub heatmap: Option<&'a [[f32; 32]; 32]>,
    /// Text in the bottom-left corner (frame number, latency).
    pub caption: Option<&'a str>,
}

/// Writes the overlay PNG of one prediction (size [`overlay_size`] of the frame).
///
/// Waypoints are normalised `[x, y]` coordinates of `frame`. Future polylines start at the last
/// observed waypoint. `heatmap` is indexed `[row][col]` like `madiff_eval::Heatmap`.
pub fn trajectory_overlay(
    path: &Path,
    frame: &RgbImage,
    past: &[[f32; 2]],
    samples: &[Vec<[f32; 2]>],
    mean: &[[f32; 2]],
    truth: Option<&[[f32; 2]]>,
    heatmap: Option<&[[f32; 32]; 32]>,
) -> Result<()> {
    let layers = OverlayLayers { past, samples, mean, truth, heatmap, caption: None };
    write_png_atomic(path, &render_overlay(path, frame, &layers)?)
}

/// The overlay image of [`trajectory_overlay`] (size [`overlay_size`] of the frame), in memory;
/// `path` names the figure in errors.
pub fn render_overlay(path: &Path, frame: &RgbImage, layers: &OverlayLayers<'_>) -> Result<RgbImage> {
    let OverlayLayers { past, samples, mean, truth, heatmap, caption } = *layers;
    let (fw, fh) = frame.dimensions();
    if fw == 0 || fh == 0 {
        return Err(VizError::BadInput {
            path: path.to_path_buf(),
            field: "frame".into(),
            reason: "image is empty".into(),
        });
    }
    check_points(path, "past", past)?;
    for (k, s) in samples.iter().enumerate() {
        check_points(path, &format!("samples[{k}]"), s)?;
    }
    check_points(path, "mean", mean)?;
    if let Some(t) = truth {
        check_points(path, "truth", t)?;
    }
    if let Some(h) = heatmap {
        if h.iter().flatten().any(|v| !v.is_finite()) {
            return Err(VizError::BadInput {
                path: path.to_path_buf(),
                field: "heatmap".into(),
                reason: "holds a non-finite value".into(),
            });
        }
    }
    let (w, h) = overlay_size(fw, fh);
    let mut img = if (w, h) == (fw, fh) {
        frame.clone()
    } else {
        image::imageops::resize(frame, w, h, FilterType::Triangle)
    };
    if let Some(hm) = heatmap {
        blend_heatmap(&mut img, hm);
    }
    let px = |p: &[f32; 2]| ((p[0] * w as f32).round() as i32, (p[1] * h as f32).round() as i32);
    let anchored =
        |pts: &[[f32; 2]]| -> Vec<(i32, i32)> { past.last().into_iter().chain(pts).map(px).collect() };
    let r = (w / 128).max(3) as i32;
    draw_on(path, &mut img, |root| {
        let faint = PREDICTED.mix(0.35);
        for s in samples {
            root.draw(&PathElement::new(anchored(s), faint.stroke_width(1))).map_err(de)?;
            for p in s {
                root.draw(&Circle::new(px(p), (r - 1).max(2), faint.filled())).map_err(de)?;
            }
        }
        let bold_line = |pts: Vec<(i32, i32)>, c: RGBColor, wdt: u32| {
            root.draw(&PathElement::new(pts, c.stroke_width(wdt))).map_err(de)
        };
        bold_line(past.iter().map(px).collect(), PAST, 3)?;
        for p in past {
            root.draw(&Circle::new(px(p), r, PAST.filled())).map_err(de)?;
        }
        if let Some(t) = truth {
            bold_line(anchored(t), TRUTH, 3)?;
            for p in t {
                root.draw(&Circle::new(px(p), r, TRUTH.filled())).map_err(de)?;
            }
        }
        bold_line(anchored(mean), PREDICTED, 4)?;
        for p in mean {
            root.draw(&Circle::new(px(p), r + 1, BLACK.stroke_width(1))).map_err(de)?;
            root.draw(&Circle::new(px(p), r, PREDICTED.filled())).map_err(de)?;
        }
        // Legend, top left.
        let mut entries: Vec<(&str, RGBAColor)> =
            vec![("past", PAST.to_rgba()), ("samples", faint), ("mean", PREDICTED.to_rgba())];
        if truth.is_some() {
            entries.push(("true future", TRUTH.to_rgba()));
        }
        let box_h = 22 * entries.len() as i32 + 8;
        root.draw(&Rectangle::new([(6, 6), (140, 6 + box_h)], BLACK.mix(0.55).filled())).map_err(de)?;
        for (i, (name, c)) in entries.iter().enumerate() {
            let y = 18 + 22 * i as i32;
            root.draw(&Circle::new((20, y), 5, c.filled())).map_err(de)?;
            root.draw(&Text::new(name.to_string(), (34, y - 4), (FAMILY, 16).into_font().color(&WHITE)))
                .map_err(de)?;
        }
        if let Some(text) = caption {
            let y = h as i32 - 28;
            let w = 14 + 9 * text.chars().count() as i32;
            root.draw(&Rectangle::new([(6, y), (w, y + 22)], BLACK.mix(0.55).filled())).map_err(de)?;
            root.draw(&Text::new(text.to_string(), (12, y + 3), (FAMILY, 16).into_font().color(&WHITE)))
                .map_err(de)?;
        }
        Ok(())
    })?;
    Ok(img)
}
