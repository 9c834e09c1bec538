//! MediaPipe's two-stage tracking loop: the landmark model follows each hand from the square its
//! previous landmarks give; the palm detector runs only while fewer than `max_hands` hands are
//! followed, and a new palm that overlaps a followed hand is dropped (the followed one wins). A
//! hand is lost when its presence falls below the threshold. Each hand keeps an id along its track.

use super::landmarks::{HandLandmarks, LandmarkModel};
use super::palm::PalmDetector;
use super::roi::{iou, Roi};
use crate::error::Result;
use image::RgbImage;
use std::time::Instant;

/// Settings of the tracker (MediaPipe's defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct TrackerConfig {
    /// Most hands followed at once.
    pub max_hands: usize,
    /// Minimum palm detection score.
    pub min_detection: f32,
    /// Minimum landmark presence to keep a hand.
    pub min_presence: f32,
    /// Run the palm detector on every frame (images without temporal order).
    pub static_images: bool,
    /// IoU above which a new palm is taken for an already followed hand.
    pub association_iou: f32,
    /// While at least one hand is followed (and fewer than `max_hands`), the palm detector
    /// looks for more hands on one frame in this many (1: on every frame, as MediaPipe does).
    /// With no hand followed it runs on every frame whatever this is.
    pub search_every: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            max_hands: 2,
            min_detection: 0.5,
            min_presence: 0.5,
            static_images: false,
            association_iou: 0.5,
            search_every: 1,
        }
    }
}

/// One hand found in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackedHand {
    /// Id of the track, stable while the hand is followed.
    pub id: u32,
    /// Landmarks, presence and handedness.
    pub landmarks: HandLandmarks,
    /// The square the landmark model saw.
    pub roi: Roi,
    /// The palm detector's score where this frame's square came from a detection; `None` when it
    /// came from the previous frame's landmarks.
    pub palm_score: Option<f32>,
}

/// Time spent per stage on one frame, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Palm detection (0 when it did not run).
    pub palm_ms: f64,
    /// All landmark model runs.
    pub landmarks_ms: f64,
}

/// Whether the palm detector runs on this frame, with `followed` hands from the last frame and
/// `since_search` frames since it last ran.
fn search_now(followed: usize, since_search: usize, config: &TrackerConfig) -> bool {
    followed == 0 || (followed < config.max_hands && since_search + 1 >= config.search_every.max(1))
}

/// What a tracker carries from one frame of a video to the next: the hands it follows, its next
/// track id and its palm search count. Swapping it in and out ([`HandTracker::swap_state`]) lets
/// one tracker's models serve several videos in turn, each keeping its own tracks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackState {
    followed: Vec<(u32, Roi)>,
    next_id: u32,
    since_search: usize,
}

/// The tracker: both models and the hands followed from the last frame.
pub struct HandTracker {
    palm: PalmDetector,
    landmarks: LandmarkModel,
    config: TrackerConfig,
    followed: Vec<(u32, Roi)>,
    next_id: u32,
    /// Frames since the palm detector last ran.
    since_search: usize,
}

impl HandTracker {
    /// A tracker over loaded models.
    pub fn new(mut palm: PalmDetector, landmarks: LandmarkModel, config: TrackerConfig) -> Self {
        palm.min_score = config.min_detection;
        Self { palm, landmarks, config, followed: Vec::new(), next_id: 0, since_search: 0 }
    }

    /// Exchanges the tracker's frame-to-frame state with `state`: the next frame continues the
    /// tracks of the video `state` came from.
    pub fn swap_state(&mut self, state: &mut TrackState) {
        std::mem::swap(&mut self.followed, &mut state.followed);
        std::mem::swap(&mut self.next_id, &mut state.next_id);
        std::mem::swap(&mut self.since_search, &mut state.since_search);
    }

    /// Forgets the followed hands (the next frame starts with a detection).
    pub fn reset(&mut self) {
        self.followed.clear();
    }

    /// Finds the hands of the next frame. The palm detector (when it is needed) runs on its
    /// own thread while the landmark model follows the hands of the last frame.
    pub fn process(&mut self, frame: &RgbImage) -> Result<(Vec<TrackedHand>, StageTimes)> {
        let mut times = StageTimes::default();
        if self.config.static_images {
            self.followed.clear();
        }
        let Self { palm, landmarks, config, followed, since_search, .. } = self;
        let need_palm = search_now(followed.len(), *since_search, config);
        *since_search = if need_palm { 0 } else { *since_search + 1 };
        let (palms, tracked, tracked_ms) = std::thread::scope(|s| {
            let job = need_palm.then(|| {
                s.spawn(|| {
                    let t = Instant::now();
                    palm.detect(frame).map(|p| (p, t.elapsed().as_secs_f64() * 1e3))
                })
            });
            let t = Instant::now();
            let tracked: Vec<Result<HandLandmarks>> =
                followed.iter().map(|(_, roi)| landmarks.run(frame, roi)).collect();
            let tracked_ms = t.elapsed().as_secs_f64() * 1e3;
            let palms = job.map(|j| {
                j.join().unwrap_or_else(|_| {
                    Err(crate::error::VisionError::Frame {
                        what: "palm detection".into(),
                        message: "the detector thread panicked".into(),
                    })
                })
            });
            (palms, tracked, tracked_ms)
        });
        let mut found: Vec<TrackedHand> = Vec::new();
        let keep = |lm: &HandLandmarks| {
            lm.presence >= config.min_presence && lm.points.iter().flatten().all(|v| v.is_finite())
        };
        for (&(id, roi), lm) in followed.iter().zip(tracked) {
            let lm = lm?;
            if keep(&lm) {
                found.push(TrackedHand { id, landmarks: lm, roi, palm_score: None });
            }
        }
        times.landmarks_ms = tracked_ms;
        if let Some(palms) = palms {
            let (palms, ms) = palms?;
            times.palm_ms = ms;
            // New palms: those not overlapping a followed hand's square (the followed one wins).
            let mut squares: Vec<Roi> = followed.iter().map(|f| f.1).collect();
            let t = Instant::now();
            for p in palms.iter().take(config.max_hands) {
                if squares.len() >= config.max_hands {
                    break;
                }
                let roi = Roi::from_palm(p.bbox, p.keypoints[0], p.keypoints[2]);
                if squares.iter().any(|r| iou(r.bounds(), roi.bounds()) > config.association_iou) {
                    continue;
                }
                squares.push(roi);
                let lm = landmarks.run(frame, &roi)?;
                if keep(&lm) {
                    self.next_id += 1;
                    found.push(TrackedHand {
                        id: self.next_id - 1,
                        landmarks: lm,
                        roi,
                        palm_score: Some(p.score),
                    });
                }
            }
            times.landmarks_ms += t.elapsed().as_secs_f64() * 1e3;
        }
        // Two squares that converged on one hand: keep the surer one.
        found.sort_by(|a, b| b.landmarks.presence.total_cmp(&a.landmarks.presence));
        let mut kept: Vec<(TrackedHand, Roi)> = Vec::new();
        for hand in found {
            let next = Roi::from_landmarks(&hand.landmarks.points);
            if kept.iter().all(|(_, r)| iou(r.bounds(), next.bounds()) <= self.config.association_iou) {
                kept.push((hand, next));
            }
        }
        kept.sort_by_key(|(h, _)| h.id);
        self.followed = kept.iter().map(|(h, r)| (h.id, *r)).collect();
        Ok((kept.into_iter().map(|(h, _)| h).collect(), times))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(max_hands: usize, search_every: usize) -> TrackerConfig {
        TrackerConfig { max_hands, search_every, ..TrackerConfig::default() }
    }

    /// Runs `frames` frames with `followed` hands each and gives the frames the detector ran on.
    fn searched(followed: usize, frames: usize, c: &TrackerConfig) -> Vec<usize> {
        let mut since = 0;
        (0..frames)
            .filter(|_| {
                let run = search_now(followed, since, c);
                since = if run { 0 } else { since + 1 };
                run
            })
            .collect()
    }

    #[test]
    fn the_palm_detector_runs_on_every_frame_by_default_while_a_hand_is_missing() {
        assert_eq!(searched(0, 5, &config(2, 1)), [0, 1, 2, 3, 4]);
        assert_eq!(searched(1, 5, &config(2, 1)), [0, 1, 2, 3, 4]);
        assert!(searched(2, 5, &config(2, 1)).is_empty());
        assert!(searched(1, 5, &config(1, 1)).is_empty());
    }

    #[test]
    fn with_search_every_it_looks_for_more_hands_on_one_frame_in_n() {
        assert_eq!(searched(1, 9, &config(2, 4)), [3, 7]);
        // No hand followed: every frame, whatever the interval.
        assert_eq!(searched(0, 4, &config(2, 4)), [0, 1, 2, 3]);
        // 0 is taken as 1.
        assert_eq!(searched(1, 3, &config(2, 0)), [0, 1, 2]);
    }
}
