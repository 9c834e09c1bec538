//! Estimating every clip's egomotion from its frames (madiff-geometry's SIFT + RANSAC, chained
//! to the first frame, as the clips' canvas convention expects) and measuring it against the
//! homographies the clips carried before.

use madiff_data::{Clip, FrameSource};
use madiff_experiment::{Result, TrainError};
use madiff_geometry::{clip_homographies, CanvasChoice, GreyImage, PairParams};
use madiff_linalg::homography::apply;
use rayon::prelude::*;
use std::path::Path;

/// What estimating a set of clips measured: each clip's corner error against the homographies
/// it carried before, failed and total pairs. Sets merge, so that clips estimated apart (and
/// at the same time) are summarised together.
#[derive(Debug, Clone, Default)]
pub struct Estimates {
    /// Per clip: mean corner distance (px) of the last frame's estimate from its previous
    /// homography (the truth for synthetic clips), when that was known.
    pub corner_errors: Vec<f64>,
    /// Pairs whose estimation failed (they got the identity).
    pub failed_pairs: usize,
    /// Pairs estimated.
    pub pairs: usize,
    /// Clips estimated.
    pub clips: usize,
}

impl Estimates {
    /// Both sets together.
    pub fn merge(mut self, other: Estimates) -> Estimates {
        self.corner_errors.extend(other.corner_errors);
        self.failed_pairs += other.failed_pairs;
        self.pairs += other.pairs;
        self.clips += other.clips;
        self
    }

    /// The report's summary: median and 90th-percentile corner error (px), pairs, failed pairs.
    pub fn summary(&self, downscale: f64) -> serde_json::Value {
        let mut errs: Vec<f64> = self.corner_errors.iter().copied().filter(|e| e.is_finite()).collect();
        errs.sort_by(f64::total_cmp);
        let pct = |q: f64| errs.get(((errs.len() as f64 - 1.0) * q).round() as usize).copied();
        serde_json::json!({
            "estimated": true,
            "downscale": downscale,
            "clips": self.clips,
            "pairs": self.pairs,
            "failed_pairs": self.failed_pairs,
            "median_corner_error_px": pct(0.5),
            "p90_corner_error_px": pct(0.9),
        })
    }
}

/// Replaces each clip's homographies (frame → first frame) with estimates from its frames
/// (SIFT + RANSAC pairs chained to the first frame; failed pairs get the identity) and returns
/// what that measured. Keypoints are detected on frames shrunk by `downscale` (1 = native);
/// homographies are always in native pixels. Clips run in parallel on the current rayon pool.
pub fn estimate_in_place(clips: &mut [&mut Clip], downscale: f64, progress: bool) -> Result<Estimates> {
    let bar = madiff_experiment::progress::bar(
        clips.len() as u64,
        progress,
        "{bar:30} {pos}/{len} clips {msg} {elapsed}",
    );
    bar.set_message("homographies");
    // The reference pipeline's estimates, ungated: at the demo's settings (320×180, 24 frames,
    // detection at half size) the default gates reject a few pairs of the default world (4 of
    // 1380 on 60 clips of seed 7, docs/geometry.md), which would change the committed report.
    let params = PairParams { downscale, gates: madiff_geometry::PairGates::off(), ..PairParams::default() };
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
    let mut out = Estimates { clips: clips.len(), ..Estimates::default() };
    for r in results {
        let (e, f, p) = r?;
        out.corner_errors.push(e);
        out.failed_pairs += f;
        out.pairs += p;
    }
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_sets_summarise_as_one() {
        let a = Estimates { corner_errors: vec![1.0, f64::NAN, 3.0], failed_pairs: 1, pairs: 10, clips: 3 };
        let b = Estimates { corner_errors: vec![2.0, 10.0], failed_pairs: 0, pairs: 8, clips: 2 };
        let s = a.merge(b).summary(2.0);
        assert_eq!(
            (s["clips"].as_u64(), s["pairs"].as_u64(), s["failed_pairs"].as_u64()),
            (Some(5), Some(18), Some(1))
        );
        // Finite errors only: 1, 2, 3, 10 → median at rank round(1.5) = 2 (3.0), p90 at rank 3.
        assert_eq!(s["median_corner_error_px"].as_f64(), Some(3.0));
        assert_eq!(s["p90_corner_error_px"].as_f64(), Some(10.0));
    }

    #[test]
    fn corner_error_is_zero_for_equal_maps_and_infinite_at_the_horizon() {
        let h = [[1.0, 0.1, 5.0], [0.0, 1.2, -3.0], [1e-4, 0.0, 1.0]];
        assert!(corner_error(&h, &h, (320, 180)).abs() < 1e-12);
        let shifted = [[1.0, 0.1, 7.0], [0.0, 1.2, -3.0], [1e-4, 0.0, 1.0]];
        assert!(corner_error(&h, &shifted, (320, 180)) > 0.0);
        let horizon = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 320.0, 0.0, 1.0]];
        assert_eq!(corner_error(&horizon, &h, (320, 180)), f64::INFINITY);
    }
}
