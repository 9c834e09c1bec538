//! Stage two: MediaPipe's 21-landmark model (`hand_landmark_full.onnx`) on a rotated 224×224
//! crop (NCHW, `[0, 1]`). Outputs: 21 × (x, y, z) in crop pixels, the hand's presence and its
//! handedness, both already probabilities.

use super::roi::Roi;
use crate::crop::{sample, Border, Layout};
use crate::error::{Result, VisionError};
use crate::runtime::{take_output, Input, OnnxModel, Provider};
use image::RgbImage;
use std::path::Path;

/// The landmark model's input side in pixels.
pub const LANDMARK_INPUT: usize = 224;

/// The landmark model's answer for one crop, in frame pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct HandLandmarks {
    /// 21 landmarks (x, y in frame pixels; z relative depth in the same pixel scale, wrist ≈ 0).
    pub points: [[f32; 3]; 21],
    /// Probability that the crop holds a hand.
    pub presence: f32,
    /// MediaPipe's handedness score: the probability of its label "Left", which assumes a
    /// mirrored (selfie-view) image; on an unmirrored egocentric frame it is the probability that
    /// the hand is the wearer's right.
    pub handedness: f32,
}

/// The landmark model.
pub struct LandmarkModel {
    model: OnnxModel,
}

impl LandmarkModel {
    /// Loads the model from `path`.
    pub fn load(path: &Path, provider: Provider, threads: usize) -> Result<Self> {
        Ok(Self { model: OnnxModel::load(path, provider, threads)? })
    }

    /// Runs the model on the crop `roi` of `frame`.
    pub fn run(&mut self, frame: &RgbImage, roi: &Roi) -> Result<HandLandmarks> {
        let n = LANDMARK_INPUT;
        let tensor = sample(frame, &roi.crop_affine(n), n, n, Border::Zero, Layout::Chw);
        let mut out = self.model.run(&[Input { name: "input_1", shape: vec![1, 3, n, n], data: &tensor }])?;
        let path = self.model.path().to_path_buf();
        let coords = take_output(&mut out, "Identity", &path)?;
        let presence = take_output(&mut out, "Identity_1", &path)?;
        let handedness = take_output(&mut out, "Identity_2", &path)?;
        if coords.data.len() != 63 || presence.data.len() != 1 || handedness.data.len() != 1 {
            return Err(VisionError::Interface {
                path,
                field: "Identity".into(),
                message: format!(
                    "expected [1, 63], [1, 1], [1, 1]; got {:?}, {:?}, {:?}",
                    coords.shape, presence.shape, handedness.shape
                ),
            });
        }
        Ok(project(&coords.data, presence.data[0], handedness.data[0], roi))
    }
}

/// Maps the model's crop-pixel landmarks through `roi` into frame pixels.
pub fn project(coords: &[f32], presence: f32, handedness: f32, roi: &Roi) -> HandLandmarks {
    let n = LANDMARK_INPUT as f32;
    let mut points = [[0f32; 3]; 21];
    for (i, p) in points.iter_mut().enumerate() {
        let (x, y) = roi.to_frame(coords[3 * i] / n, coords[3 * i + 1] / n);
        *p = [x, y, coords[3 * i + 2] / n * roi.width];
    }
    HandLandmarks { points, presence, handedness }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crop_centre_projects_to_the_roi_centre() {
        let roi = Roi { cx: 50.0, cy: 60.0, width: 40.0, height: 40.0, rotation: 1.0 };
        let mut coords = vec![112.0f32; 63];
        coords[3] = 224.0; // landmark 1 on the crop's right edge
        coords[4] = 112.0;
        let h = project(&coords, 0.9, 0.1, &roi);
        assert!((h.points[0][0] - 50.0).abs() < 1e-4 && (h.points[0][1] - 60.0).abs() < 1e-4);
        let d = ((h.points[1][0] - 50.0).powi(2) + (h.points[1][1] - 60.0).powi(2)).sqrt();
        assert!((d - 20.0).abs() < 1e-3);
    }
}
