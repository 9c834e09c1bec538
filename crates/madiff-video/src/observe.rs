//! The first pass over a user's video: decode every frame, track the hands (MediaPipe's
//! tracker), and estimate each frame's homography into the previous one with the hands' boxes
//! masked out of the keypoints (SIFT + RANSAC). Keyframes are kept as PNGs for the feature
//! source; everything else is reduced to per-frame records as it streams.

use madiff_experiment::error::{Result, TrainError};
use madiff_geometry::{GreyImage, Homography, MaskBox, OnlineEstimator, PairParams};
use madiff_vision::hands::{HandRecord, HandTracker};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the first pass keeps of one frame.
#[derive(Debug, Clone)]
pub struct FrameObservation {
    /// Hands found in the frame.
    pub hands: Vec<HandRecord>,
    /// The homography mapping this frame's pixels into the previous frame's (identity for the
    /// first frame and where the estimate failed).
    pub to_previous: Homography,
    /// Whether `to_previous` is an estimate (false: the identity stands in).
    pub estimated: bool,
    /// Decoding time (ms).
    pub decode_ms: f64,
    /// Hand tracking time (ms).
    pub tracking_ms: f64,
    /// Keypoints and homography time (ms).
    pub homography_ms: f64,
}

/// The first pass's result.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Frame size in pixels.
    pub size: (u32, u32),
    /// Frames per second, as ffmpeg reports the video.
    pub fps: Option<f64>,
    /// One record per decoded frame.
    pub frames: Vec<FrameObservation>,
    /// Saved frames (keyframes), by frame index.
    pub images: Vec<(usize, PathBuf)>,
}

/// The margin [`hand_mask`] grows hand boxes by, as a fraction of their size.
pub const HAND_MASK_MARGIN: f32 = 0.15;

/// Mask of a hand for the egomotion keypoints: its landmark box grown by `margin` of its size
/// on every side (the forearm and the hand's shadow move with the hand, not with the scene).
pub fn hand_mask(h: &HandRecord, margin: f32) -> MaskBox {
    let [x0, y0, x1, y1] = h.bbox;
    let (mx, my) = ((x1 - x0) * margin, (y1 - y0) * margin);
    MaskBox { x0: x0 - mx, y0: y0 - my, x1: x1 + mx, y1: y1 + my }
}

/// Runs the first pass over `video`, saving the frames for which `keep(index)` holds as PNGs in
/// `frame_dir`. `progress` is called after every frame with its index.
pub fn observe(
    video: &Path,
    tracker: &mut HandTracker,
    pair: &PairParams,
    keep: &dyn Fn(usize) -> bool,
    frame_dir: &Path,
    progress: &dyn Fn(usize),
) -> Result<Observation> {
    let mut reader = madiff_geometry::frames::open(video)?;
    let fps = reader.fps();
    let mut frames: Vec<FrameObservation> = Vec::new();
    let mut images = Vec::new();
    let mut size = None;
    let mut egomotion = OnlineEstimator::new(pair.clone());
    loop {
        let t = Instant::now();
        let Some(rgb) = reader.next_rgb() else { break };
        let index = frames.len();
        let rgb = rgb?;
        let dims = rgb.dimensions();
        size.get_or_insert(dims);
        let grey = GreyImage::from_rgb8(dims.0 as usize, dims.1 as usize, rgb.as_raw())?;
        let decode_ms = t.elapsed().as_secs_f64() * 1e3;

        let t = Instant::now();
        let (hands, _) = madiff_vision::hands::track(tracker, &rgb)?;
        let tracking_ms = t.elapsed().as_secs_f64() * 1e3;

        let t = Instant::now();
        let masks: Vec<MaskBox> = hands.iter().map(|h| hand_mask(h, HAND_MASK_MARGIN)).collect();
        let (to_previous, estimated) = egomotion.step_masked(&grey, &masks);
        let homography_ms = t.elapsed().as_secs_f64() * 1e3;

        if keep(index) {
            let path = frame_dir.join(format!("frame_{index:06}.png"));
            madiff_viz::write_png_atomic(&path, &rgb)
                .map_err(|e| TrainError::input(&path, "png", e.to_string()))?;
            images.push((index, path));
        }
        frames.push(FrameObservation {
            hands,
            to_previous,
            estimated,
            decode_ms,
            tracking_ms,
            homography_ms,
        });
        progress(index);
    }
    let size = size.ok_or_else(|| TrainError::input(video, "frames", "the video has no frames"))?;
    Ok(Observation { size, fps, frames, images })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mask_grows_the_box() {
        let mut r = HandRecord {
            id: 0,
            handedness: madiff_vision::hands::Side::Left,
            handedness_score: 1.0,
            score: 1.0,
            palm_score: None,
            bbox: [10.0, 20.0, 30.0, 60.0],
            box_centre: [20.0, 40.0],
            centroid: [20.0, 40.0],
            landmarks: vec![],
        };
        let m = hand_mask(&r, 0.25);
        assert_eq!((m.x0, m.y0, m.x1, m.y1), (5.0, 10.0, 35.0, 70.0));
        r.bbox = [0.0; 4];
        let m = hand_mask(&r, 0.25);
        assert_eq!((m.x0, m.x1), (0.0, 0.0));
    }
}
