//! Estimating every clip's egomotion from its frames (madiff-geometry's SIFT + RANSAC, chained
//! to the first frame, as the clips' canvas convention expects) and measuring it against the
//! homographies the clips carried before.

use madiff_data::homography::apply;
use madiff_data::{Clip, FrameSource};
use madiff_geometry::{clip_homographies, CanvasChoice, GreyImage, PairParams};
use madiff_train::{Result, TrainError};
use rayon::prelude::*;
use std::path::Path;

/// Replaces each clip's homographies (frame → first frame) with estimates from its frames and
/// returns a summary: median and 90th-percentile corner error (px) of the last frame's
/// estimate against the previous homographies (the truth for synthetic clips), and the
/// number of failed pairs (which got the identity). Keypoints are detected on frames shrunk
/// by `downscale` (1 = native); homographies are always in native pixels.
pub fn estimate_in_place(
    clips: &mut [&mut Clip],
    downscale: f64,
    progress: bool,
) -> Result<serde_json::Value> {
    let bar = madiff_train::progress::bar(
        clips.len() as u64,
        progress,
        "{bar:30} {pos}/{len} clips {msg} {elapsed}",
    );
    bar.set_message("homographies");
    let params = PairParams { downscale, ..PairParams::default() };
    let results: Vec<Result<(f64, usize, usize)>> = clips
        .par_iter_mut()
        .map(|clip| {
            let frames = grey_frames(clip)?;
            let (hs, reports) = clip_homographies(&frames, CanvasChoice::First, &params);
            let failed = reports.iter().filter(|r| !r.ok).count();
            let err =
                match clip.homographies.as_ref().and_then(|t| t.get(hs.len().saturating_sub(1)).copied()) {
                    Some(truth) => corner_error(&hs[hs.len() - 1], &truth, clip.frame_size),
                    None => f64::NAN,
                };
            let n = clip.n_valid();
            let mut hs = hs;
            hs.truncate(n);
            clip.homographies = Some(hs);
            bar.inc(1);
            Ok((err, failed, reports.len()))
        })
        .collect();
    bar.finish_and_clear();
    let mut errs = Vec::new();
    let (mut failed, mut pairs) = (0, 0);
    for r in results {
        let (e, f, p) = r?;
        if e.is_finite() {
            errs.push(e);
        }
        failed += f;
        pairs += p;
    }
    errs.sort_by(f64::total_cmp);
    let pct = |q: f64| errs.get(((errs.len() as f64 - 1.0) * q).round() as usize).copied();
    Ok(serde_json::json!({
        "estimated": true,
        "downscale": downscale,
        "clips": clips.len(),
        "pairs": pairs,
        "failed_pairs": failed,
        "median_corner_error_px": pct(0.5),
        "p90_corner_error_px": pct(0.9),
    }))
}

/// The clip's frames, grey (one per waypoint).
fn grey_frames(clip: &Clip) -> Result<Vec<GreyImage>> {
    let n = clip.n_valid();
    match &clip.frames {
        Some(FrameSource::Files(files)) => files
            .iter()
            .take(n)
            .map(|p| GreyImage::load(p).map_err(|e| TrainError::input(p, "frame", e.to_string())))
            .collect(),
        Some(FrameSource::Video { path, frames }) => {
            let all = madiff_geometry::frames::read_all(path)
                .map_err(|e| TrainError::input(path, "video", e.to_string()))?;
            frames
                .iter()
                .take(n)
                .map(|&i| {
                    all.get(i)
                        .cloned()
                        .ok_or_else(|| TrainError::input(path, "frames", format!("no frame {i}")))
                })
                .collect()
        }
        None => Err(TrainError::input(
            Path::new(&clip.id),
            "frames",
            "the clip has no images to estimate egomotion from",
        )),
    }
}

/// Mean distance (px) between the image corners mapped by `a` and by `b`.
pub fn corner_error(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3], (w, h): (u32, u32)) -> f64 {
    let (w, h) = (w as f64, h as f64);
    let corners = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    corners
        .iter()
        .map(|&c| {
            let (Some(p), Some(q)) = (apply(a, c), apply(b, c)) else { return f64::INFINITY };
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}
