//! Stage one: MediaPipe's palm detector (`palm_detection_full.onnx`). The frame is letterboxed to
//! 192×192 RGB in `[0, 1]` (NHWC); each of the 2016 anchors predicts a box and 7 palm keypoints
//! (offsets in input pixels) and a logit; boxes above the score threshold are merged by
//! weighted non-maximum suppression.

use super::anchors::palm_anchors;
use super::roi::iou;
use crate::crop::{sample, Border, Layout, Letterbox};
use crate::error::{Result, VisionError};
use crate::runtime::{take_output, Input, OnnxModel, Provider};
use image::RgbImage;
use std::path::Path;

/// The detector's input side in pixels.
pub const PALM_INPUT: usize = 192;
/// Values per anchor: box (cx, cy, w, h) and 7 keypoints (x, y).
const VALUES: usize = 18;

/// One palm in frame pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct PalmDetection {
    /// Detection score in `[0, 1]`.
    pub score: f32,
    /// Palm box `(x0, y0, x1, y1)`.
    pub bbox: [f32; 4],
    /// The 7 palm keypoints: wrist centre, index, middle, ring and pinky bases, two thumb points.
    pub keypoints: [(f32, f32); 7],
}

/// The palm detector and its decoding settings.
pub struct PalmDetector {
    model: OnnxModel,
    anchors: Vec<(f32, f32)>,
    /// Minimum score of a detection (MediaPipe's default 0.5).
    pub min_score: f32,
    /// IoU above which boxes are merged (MediaPipe's 0.3).
    pub nms_iou: f32,
}

impl PalmDetector {
    /// Loads the detector from `path`.
    pub fn load(path: &Path, provider: Provider, threads: usize) -> Result<Self> {
        let model = OnnxModel::load(path, provider, threads)?;
        Ok(Self { model, anchors: palm_anchors(), min_score: 0.5, nms_iou: 0.3 })
    }

    /// The detector's input tensor for `frame` and the letterbox that produced it.
    pub fn input(frame: &RgbImage) -> (Vec<f32>, Letterbox) {
        let lb = Letterbox::new(frame.width(), frame.height(), PALM_INPUT);
        (sample(frame, &lb.affine(), PALM_INPUT, PALM_INPUT, Border::Zero, Layout::Hwc), lb)
    }

    /// Detects palms in `frame`, best first.
    pub fn detect(&mut self, frame: &RgbImage) -> Result<Vec<PalmDetection>> {
        let (tensor, lb) = Self::input(frame);
        let mut out = self.model.run(&[Input {
            name: "input_1",
            shape: vec![1, PALM_INPUT, PALM_INPUT, 3],
            data: &tensor,
        }])?;
        let path = self.model.path().to_path_buf();
        let boxes = take_output(&mut out, "Identity", &path)?;
        let logits = take_output(&mut out, "Identity_1", &path)?;
        let n = self.anchors.len();
        if boxes.data.len() != n * VALUES || logits.data.len() != n {
            return Err(VisionError::Interface {
                path,
                field: "Identity".into(),
                message: format!(
                    "expected [1, {n}, {VALUES}] and [1, {n}, 1], got {:?} and {:?}",
                    boxes.shape, logits.shape
                ),
            });
        }
        let raw = decode(&boxes.data, &logits.data, &self.anchors, self.min_score);
        let merged = weighted_nms(raw, self.nms_iou);
        Ok(merged.into_iter().map(|d| to_frame(&d, &lb)).collect())
    }
}

/// Decodes every anchor above `min_score` into a detection in letterbox fractions.
pub fn decode(boxes: &[f32], logits: &[f32], anchors: &[(f32, f32)], min_score: f32) -> Vec<PalmDetection> {
    let s = PALM_INPUT as f32;
    let mut out = Vec::new();
    for (i, (&(ax, ay), &logit)) in anchors.iter().zip(logits).enumerate() {
        let score = 1.0 / (1.0 + (-logit.clamp(-100.0, 100.0)).exp());
        if score < min_score || !score.is_finite() {
            continue;
        }
        let v = &boxes[i * VALUES..(i + 1) * VALUES];
        let (cx, cy, w, h) = (v[0] / s + ax, v[1] / s + ay, v[2] / s, v[3] / s);
        let mut keypoints = [(0f32, 0f32); 7];
        for (k, kp) in keypoints.iter_mut().enumerate() {
            *kp = (v[4 + 2 * k] / s + ax, v[5 + 2 * k] / s + ay);
        }
        out.push(PalmDetection {
            score,
            bbox: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
            keypoints,
        });
    }
    out
}

/// MediaPipe's weighted non-maximum suppression: the best remaining detection and all that
/// overlap it above `iou_threshold` become one, their boxes and keypoints averaged with the
/// scores as weights, the best score kept.
pub fn weighted_nms(mut dets: Vec<PalmDetection>, iou_threshold: f32) -> Vec<PalmDetection> {
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    while !dets.is_empty() {
        let best = dets.remove(0);
        let (mut cluster, rest): (Vec<_>, Vec<_>) =
            dets.into_iter().partition(|d| iou(best.bbox, d.bbox) > iou_threshold);
        dets = rest;
        cluster.insert(0, best);
        let total: f32 = cluster.iter().map(|d| d.score).sum();
        let mut merged =
            PalmDetection { score: cluster[0].score, bbox: [0.0; 4], keypoints: [(0.0, 0.0); 7] };
        for d in &cluster {
            let w = d.score / total;
            for j in 0..4 {
                merged.bbox[j] += w * d.bbox[j];
            }
            for k in 0..7 {
                merged.keypoints[k].0 += w * d.keypoints[k].0;
                merged.keypoints[k].1 += w * d.keypoints[k].1;
            }
        }
        out.push(merged);
    }
    out
}

/// Maps a detection from letterbox fractions to frame pixels.
fn to_frame(d: &PalmDetection, lb: &Letterbox) -> PalmDetection {
    let (x0, y0) = lb.to_frame(d.bbox[0], d.bbox[1]);
    let (x1, y1) = lb.to_frame(d.bbox[2], d.bbox[3]);
    let mut keypoints = d.keypoints;
    for kp in keypoints.iter_mut() {
        *kp = lb.to_frame(kp.0, kp.1);
    }
    PalmDetection { score: d.score, bbox: [x0, y0, x1, y1], keypoints }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(score: f32, x: f32) -> PalmDetection {
        PalmDetection { score, bbox: [x, 0.0, x + 1.0, 1.0], keypoints: [(x, 0.0); 7] }
    }

    #[test]
    fn overlapping_boxes_merge_weighted_by_score() {
        let out = weighted_nms(vec![det(0.6, 0.2), det(0.9, 0.0), det(0.8, 5.0)], 0.3);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].score, 0.9);
        let expected = 0.6 * 0.2 / 1.5;
        assert!((out[0].bbox[0] - expected).abs() < 1e-6, "{:?}", out[0].bbox);
        assert_eq!(out[1].bbox[0], 5.0);
    }

    #[test]
    fn decoding_adds_the_anchor_and_thresholds_the_score() {
        let anchors = vec![(0.5, 0.5), (0.25, 0.25)];
        let mut boxes = vec![0f32; 36];
        boxes[2] = 96.0; // w = half the input
        boxes[3] = 48.0;
        boxes[4] = 19.2; // keypoint 0 x offset 0.1
        let out = decode(&boxes, &[3.0, -3.0], &anchors, 0.5);
        assert_eq!(out.len(), 1);
        let d = &out[0];
        assert!((d.bbox[0] - 0.25).abs() < 1e-6 && (d.bbox[3] - 0.625).abs() < 1e-6);
        assert!((d.keypoints[0].0 - 0.6).abs() < 1e-6);
        assert!((d.score - 1.0 / (1.0 + (-3f32).exp())).abs() < 1e-6);
    }

    #[test]
    fn letterboxed_detections_map_back_to_frame_pixels() {
        let lb = Letterbox::new(320, 240, PALM_INPUT);
        let d = PalmDetection { score: 1.0, bbox: [0.0, 0.125, 1.0, 0.875], keypoints: [(0.5, 0.5); 7] };
        let f = to_frame(&d, &lb);
        assert!(f.bbox[0].abs() < 1e-3 && f.bbox[1].abs() < 1e-3);
        assert!((f.bbox[2] - 320.0).abs() < 1e-3 && (f.bbox[3] - 240.0).abs() < 1e-3);
        assert!((f.keypoints[3].0 - 160.0).abs() < 1e-3);
    }
}
