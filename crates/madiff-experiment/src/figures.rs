//! Prediction figures: the clip's last observed frame with past, sampled, mean and true
//! waypoints and the predicted interaction hotspot.

use crate::error::{Result, TrainError};
use crate::predictions::ClipPrediction;
use madiff_data::Clip;
use madiff_eval::heatmap::{compute_heatmap, PRED_SIGMA};
use madiff_eval::interaction::{affordance_centre, interaction_point};
use std::path::Path;

/// The predicted hotspot of a clip: each sample's interaction point (its waypoint closest to
/// the affordance centre, or its last waypoint when the clip has no affordance) on a 32×32 map
/// blurred with σ = 3, as the hotspot metrics build it.
pub fn predicted_hotspot(clip: &Clip, p: &ClipPrediction) -> madiff_eval::Heatmap {
    sample_hotspot(&p.samples, &clip.affordance)
}

/// The hotspot of predicted samples (normalised coordinates): each sample's interaction point
/// near the contacts' centre, or its last waypoint where no contacts are known.
pub fn sample_hotspot(samples: &[Vec<[f32; 2]>], affordance: &[[f32; 2]]) -> madiff_eval::Heatmap {
    let contacts: Vec<[f64; 2]> = affordance.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
    let centre = affordance_centre(&contacts);
    let points: Vec<[f64; 2]> = samples
        .iter()
        .filter_map(|s| {
            let traj: Vec<[f64; 2]> = s.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
            match centre {
                Some(c) => interaction_point(&traj, c),
                None => traj.last().copied(),
            }
        })
        .collect();
    compute_heatmap(&points, PRED_SIGMA)
}

/// Writes the prediction PNG of one clip.
pub fn prediction_png(path: &Path, clip: &Clip, p: &ClipPrediction) -> Result<()> {
    let frame = match crate::frames::clip_frame(clip, clip.n_obs.saturating_sub(1)) {
        Ok(f) => f,
        // A clip without images is drawn on a neutral grey canvas of its frame size.
        Err(_) => image::RgbImage::from_pixel(clip.frame_size.0, clip.frame_size.1, image::Rgb([60, 60, 60])),
    };
    let heat = predicted_hotspot(clip, p);
    madiff_viz::trajectory_overlay(
        path,
        &frame,
        &p.past,
        &p.samples,
        &p.mean,
        p.truth.as_deref(),
        Some(&heat),
    )
    .map_err(|e| TrainError::input(path, "png", e.to_string()))
}
