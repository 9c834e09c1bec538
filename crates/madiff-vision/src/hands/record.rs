//! What `madiff hands` writes: per frame, every hand's box, box centre (what the benchmarks'
//! labels use), landmark centroid, 21 landmarks, handedness and scores; frames without a hand
//! have an empty list. Also the user-folder layout's `waypoints.csv` for one track.

use super::tracker::TrackedHand;
use serde::{Deserialize, Serialize};

/// Which hand, as seen in an unmirrored (egocentric) frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The camera wearer's left hand.
    Left,
    /// The camera wearer's right hand.
    Right,
}

/// One hand in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandRecord {
    /// Track id, stable while the hand is followed.
    pub id: u32,
    /// Left or right for an unmirrored camera.
    pub handedness: Side,
    /// Probability of that handedness.
    pub handedness_score: f32,
    /// Landmark model presence (the per-frame score).
    pub score: f32,
    /// Palm detector score where this frame's hand came from a detection.
    pub palm_score: Option<f32>,
    /// Box of the 21 landmarks, clipped to the frame: `[x0, y0, x1, y1]` pixels.
    #[serde(rename = "box")]
    pub bbox: [f32; 4],
    /// Centre of the box (pixels).
    pub box_centre: [f32; 2],
    /// Mean of the 21 landmarks (pixels).
    pub centroid: [f32; 2],
    /// The 21 landmarks `[x, y, z]` (pixels; z relative depth, wrist ≈ 0).
    pub landmarks: Vec<[f32; 3]>,
}

/// One frame's hands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// 0-based frame index.
    pub frame: usize,
    /// Hands found, by id; empty when none.
    pub hands: Vec<HandRecord>,
}

/// The whole output of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandsFile {
    /// The video or folder read.
    pub source: String,
    /// Frame size `[w, h]`.
    pub frame_size: [u32; 2],
    /// Every frame, in order.
    pub frames: Vec<FrameRecord>,
}

impl HandRecord {
    /// The record of a tracked hand in a `width`×`height` frame.
    pub fn new(hand: &TrackedHand, width: u32, height: u32) -> Self {
        let p = &hand.landmarks.points;
        let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        let (mut sx, mut sy) = (0f32, 0f32);
        for q in p {
            x0 = x0.min(q[0]);
            x1 = x1.max(q[0]);
            y0 = y0.min(q[1]);
            y1 = y1.max(q[1]);
            sx += q[0];
            sy += q[1];
        }
        let (w, h) = (width as f32, height as f32);
        let bbox = [x0.clamp(0.0, w), y0.clamp(0.0, h), x1.clamp(0.0, w), y1.clamp(0.0, h)];
        // MediaPipe's "Left" on a mirrored image is the wearer's right on an unmirrored one.
        let right = hand.landmarks.handedness;
        let (handedness, handedness_score) =
            if right > 0.5 { (Side::Right, right) } else { (Side::Left, 1.0 - right) };
        HandRecord {
            id: hand.id,
            handedness,
            handedness_score,
            score: hand.landmarks.presence,
            palm_score: hand.palm_score,
            bbox,
            box_centre: [(bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0],
            centroid: [sx / 21.0, sy / 21.0],
            landmarks: p.to_vec(),
        }
    }
}

impl HandsFile {
    /// Frames in which each track id appears, longest track first (ties: lower id).
    pub fn tracks(&self) -> Vec<(u32, usize)> {
        let mut counts: std::collections::BTreeMap<u32, usize> = Default::default();
        for f in &self.frames {
            for h in &f.hands {
                *counts.entry(h.id).or_default() += 1;
            }
        }
        let mut v: Vec<_> = counts.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }

    /// The user-folder `waypoints.csv` (`frame,x,y`, box centres in pixels) of one hand: the
    /// track `id`, or, with `None`, the longest track. `None` when no frame has a hand.
    pub fn waypoints_csv(&self, id: Option<u32>) -> Option<String> {
        let id = id.or_else(|| self.tracks().first().map(|t| t.0))?;
        let mut out = String::from("frame,x,y\n");
        let mut any = false;
        for f in &self.frames {
            if let Some(h) = f.hands.iter().find(|h| h.id == id) {
                out.push_str(&format!("{},{:.2},{:.2}\n", f.frame, h.box_centre[0], h.box_centre[1]));
                any = true;
            }
        }
        any.then_some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hands::landmarks::HandLandmarks;
    use crate::hands::roi::Roi;

    fn hand(id: u32, x: f32) -> TrackedHand {
        let mut points = [[0f32; 3]; 21];
        for (i, p) in points.iter_mut().enumerate() {
            *p = [x + i as f32, 10.0 + (i % 3) as f32, 0.0];
        }
        TrackedHand {
            id,
            landmarks: HandLandmarks { points, presence: 0.9, handedness: 0.8 },
            roi: Roi { cx: 0.0, cy: 0.0, width: 1.0, height: 1.0, rotation: 0.0 },
            palm_score: None,
        }
    }

    #[test]
    fn a_record_has_box_centre_and_centroid() {
        let r = HandRecord::new(&hand(3, 100.0), 640, 480);
        assert_eq!(r.bbox, [100.0, 10.0, 120.0, 12.0]);
        assert_eq!(r.box_centre, [110.0, 11.0]);
        assert!((r.centroid[0] - 110.0).abs() < 1e-4);
        assert_eq!(r.handedness, Side::Right);
        // Boxes are clipped to the frame.
        assert_eq!(HandRecord::new(&hand(0, 630.0), 640, 480).bbox[2], 640.0);
    }

    #[test]
    fn waypoints_follow_the_longest_track_and_skip_frames_without_it() {
        let f = HandsFile {
            source: "v.mp4".into(),
            frame_size: [640, 480],
            frames: vec![
                FrameRecord { frame: 0, hands: vec![HandRecord::new(&hand(1, 5.0), 640, 480)] },
                FrameRecord { frame: 1, hands: vec![] },
                FrameRecord {
                    frame: 2,
                    hands: vec![
                        HandRecord::new(&hand(1, 7.0), 640, 480),
                        HandRecord::new(&hand(2, 50.0), 640, 480),
                    ],
                },
            ],
        };
        assert_eq!(f.tracks(), vec![(1, 2), (2, 1)]);
        assert_eq!(f.waypoints_csv(None).unwrap(), "frame,x,y\n0,15.00,11.00\n2,17.00,11.00\n");
        assert!(f.waypoints_csv(Some(9)).is_none());
        let empty = HandsFile { frames: vec![FrameRecord { frame: 0, hands: vec![] }], ..f.clone() };
        assert!(empty.waypoints_csv(None).is_none());
    }
}
