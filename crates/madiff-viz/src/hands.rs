//! A frame with its tracked hands drawn over it: each hand's 21-landmark skeleton, its box and a
//! label, one palette colour per track id.

use crate::canvas::{de, draw_on, PALETTE};
use crate::error::{Result, VizError};
use crate::font::FAMILY;
use image::RgbImage;
use plotters::prelude::*;
use std::path::Path;

/// The bones of MediaPipe's 21-landmark hand (wrist 0; thumb 1-4; index 5-8; middle 9-12; ring
/// 13-16; pinky 17-20).
pub const HAND_BONES: [(usize, usize); 21] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (5, 9),
    (9, 10),
    (10, 11),
    (11, 12),
    (9, 13),
    (13, 14),
    (14, 15),
    (15, 16),
    (13, 17),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
];

/// One hand to draw, in frame pixels.
pub struct HandDrawing<'a> {
    /// Track id (picks the colour).
    pub id: u32,
    /// The 21 landmarks `(x, y)`.
    pub landmarks: &'a [(f32, f32)],
    /// Box `[x0, y0, x1, y1]`.
    pub bbox: [f32; 4],
    /// Text drawn above the box.
    pub label: String,
}

/// Draws `hands` and a caption (top-left) over `frame` in place; `path` names the figure in errors.
pub fn draw_hands(path: &Path, frame: &mut RgbImage, hands: &[HandDrawing<'_>], caption: &str) -> Result<()> {
    for h in hands {
        if h.landmarks.len() != 21 {
            return Err(VizError::BadInput {
                path: path.to_path_buf(),
                field: "landmarks".into(),
                reason: format!("hand {} has {} landmarks, 21 expected", h.id, h.landmarks.len()),
            });
        }
        if h.landmarks.iter().any(|p| !(p.0.is_finite() && p.1.is_finite()))
            || h.bbox.iter().any(|v| !v.is_finite())
        {
            return Err(VizError::BadInput {
                path: path.to_path_buf(),
                field: "landmarks".into(),
                reason: format!("hand {} has a non-finite point", h.id),
            });
        }
    }
    draw_on(path, frame, |root| {
        let px = |p: (f32, f32)| (p.0.round() as i32, p.1.round() as i32);
        for h in hands {
            let colour = PALETTE[h.id as usize % PALETTE.len()];
            let b = h.bbox;
            root.draw(&Rectangle::new([px((b[0], b[1])), px((b[2], b[3]))], colour.stroke_width(2)))
                .map_err(de)?;
            for &(a, z) in &HAND_BONES {
                root.draw(&PathElement::new(
                    vec![px(h.landmarks[a]), px(h.landmarks[z])],
                    WHITE.stroke_width(2),
                ))
                .map_err(de)?;
            }
            for &p in h.landmarks {
                root.draw(&Circle::new(px(p), 3, colour.filled())).map_err(de)?;
            }
            let at = (b[0].round() as i32, (b[1] - 16.0).max(0.0).round() as i32);
            root.draw(&Text::new(h.label.clone(), at, (FAMILY, 13).into_font().color(&colour)))
                .map_err(de)?;
        }
        if !caption.is_empty() {
            let w = 8 + 7 * caption.chars().count() as i32;
            root.draw(&Rectangle::new([(2, 2), (w, 20)], BLACK.mix(0.6).filled())).map_err(de)?;
            root.draw(&Text::new(caption.to_string(), (6, 4), (FAMILY, 13).into_font().color(&WHITE)))
                .map_err(de)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_is_drawn_and_a_short_one_refused() {
        let mut img = RgbImage::new(64, 48);
        let pts: Vec<(f32, f32)> = (0..21).map(|i| (10.0 + i as f32, 20.0)).collect();
        let hand = HandDrawing { id: 0, landmarks: &pts, bbox: [10.0, 15.0, 31.0, 25.0], label: "0".into() };
        draw_hands(Path::new("x.png"), &mut img, &[hand], "frame 0").unwrap();
        assert!(img.pixels().any(|p| p.0 != [0, 0, 0]));
        let short = HandDrawing { id: 0, landmarks: &pts[..5], bbox: [0.0; 4], label: String::new() };
        let err = draw_hands(Path::new("x.png"), &mut img, &[short], "").unwrap_err();
        assert!(err.to_string().contains("landmarks"), "{err}");
    }
}
