//! One stream's state and its per-frame work, done once per frame: decode, hands (the tracker,
//! or the client's positions), the frame's keypoints (kept for the next frame's pair) and its
//! homography into the previous frame, a ring of the frames a window needs, and at keyframes the
//! forecast of `madiff predict --video` on that window.

use crate::protocol::{ClientHand, FrameHeader, SeenHand, StageLatency, StreamOptions};
use madiff_experiment::config::FeatureKind;
use madiff_experiment::experiment::Experiment;
use madiff_experiment::prepare::observed_length;
use madiff_geometry::{GreyImage, MaskBox, OnlineEstimator, PairParams};
use madiff_video::forecast::{self, is_keyframe, ForecastOptions, Latency};
use madiff_video::observe::{FrameObservation, Observation};
use madiff_vision::hands::{HandRecord, Side, TrackState};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A frame refused by [`StreamState::process`]: the part at fault and why. The stream goes on.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameError {
    /// `image`, `frame`, `hands`, `forecast`, …
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FrameError {
    /// A refusal of `field`.
    pub fn new(field: &str, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }
}

/// What one processed frame gives.
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    /// Hands seen in it.
    pub hands: Vec<SeenHand>,
    /// Whether its homography into the previous frame was estimated.
    pub estimated: bool,
    /// The forecast, where the frame is a keyframe with a hand to forecast.
    pub forecast: Option<KeyframeOutcome>,
    /// Hands (or the keyframe) without a forecast at a keyframe, and why.
    pub skipped: Vec<String>,
}

/// A keyframe's forecast on the stream.
#[derive(Debug, Clone)]
pub struct KeyframeOutcome {
    /// The stream's keyframe count before this one.
    pub keyframe: usize,
    /// One forecast per hand.
    pub hands: Vec<madiff_video::forecast::HandForecast>,
    /// Per-stage latency (no queueing; the caller adds it).
    pub latency: StageLatency,
}

/// What the service shares with every stream: the model, the egomotion settings and the pool of
/// hand trackers.
pub struct Shared {
    /// The checkpoint's experiment.
    pub exp: Experiment,
    /// Egomotion settings.
    pub pair: PairParams,
    /// The hand trackers every stream's frames without client positions go through.
    pub trackers: crate::trackers::Trackers,
}

/// One stream's state.
pub struct StreamState {
    opts: StreamOptions,
    window: usize,
    /// Frames of the ring: enough for a window and for the latency of a keyframe's span.
    keep: usize,
    /// The stream's own hand tracks, lent to a shared tracker for each of its frames.
    tracks: TrackState,
    size: Option<(u32, u32)>,
    /// The egomotion of each frame into the previous one.
    egomotion: OnlineEstimator,
    last_frame: Option<u64>,
    /// The ring: the last `keep` processed frames, as the observation a keyframe's forecast
    /// reads, and their client numbers.
    ring: Observation,
    numbers: VecDeque<u64>,
    /// The client's feature maps of the ring's frames (a run on precomputed maps only).
    maps: VecDeque<Vec<f32>>,
    /// Frames processed (the stream's timeline length).
    processed: usize,
    keyframes: usize,
    /// The latest frame's pixels (the feature source reads the keyframe).
    latest: Option<image::RgbImage>,
    scratch: PathBuf,
    /// Forecast at keyframes as frames arrive (false: only [`StreamState::forecast_latest`]).
    auto_forecast: bool,
}

impl StreamState {
    /// A new stream for `shared`'s checkpoint laid out as `opts`, writing keyframe images for
    /// the feature source under `scratch` (created; removed on drop); with `auto_forecast`, every
    /// keyframe is forecast as it is processed.
    pub fn new(
        shared: &Shared,
        opts: StreamOptions,
        scratch: PathBuf,
        auto_forecast: bool,
    ) -> Result<Self, FrameError> {
        if opts.samples == 0
            || opts.every == 0
            || opts.stride == 0
            || !(0.0..=1.0).contains(&opts.min_coverage)
        {
            return Err(FrameError::new(
                "options",
                "samples, every and stride must be at least 1 and min_coverage within [0, 1]",
            ));
        }
        let window = observed_length(shared.exp.cfg.run.max_len);
        let span = (window - 1)
            .checked_mul(opts.stride)
            .filter(|s| *s < crate::limits::MAX_WINDOW_SPAN)
            .ok_or_else(|| {
                FrameError::new(
                    "stride",
                    format!(
                        "a window of {window} waypoints one every {} frames: a window spans at most {} frames",
                        opts.stride,
                        crate::limits::MAX_WINDOW_SPAN
                    ),
                )
            })?;
        if opts.every > crate::limits::MAX_EVERY {
            return Err(FrameError::new(
                "every",
                format!("a keyframe every {} frames: at most every {}", opts.every, crate::limits::MAX_EVERY),
            ));
        }
        std::fs::create_dir_all(&scratch)
            .map_err(|e| FrameError::new("scratch", format!("{}: {e}", scratch.display())))?;
        Ok(Self {
            keep: span.max(opts.every - 1) + 1,
            opts,
            window,
            tracks: TrackState::default(),
            size: None,
            egomotion: OnlineEstimator::new(shared.pair.clone()),
            last_frame: None,
            ring: Observation { size: (0, 0), fps: None, frames: Vec::new(), images: Vec::new() },
            numbers: VecDeque::new(),
            maps: VecDeque::new(),
            processed: 0,
            keyframes: 0,
            latest: None,
            scratch,
            auto_forecast,
        })
    }

    /// Observed waypoints per forecast.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Frames the stream needs before its first keyframe.
    pub fn first_keyframe(&self) -> usize {
        (self.window - 1) * self.opts.stride + 1
    }

    /// Frames processed so far.
    pub fn processed(&self) -> usize {
        self.processed
    }

    fn forecast_options(&self) -> ForecastOptions {
        ForecastOptions {
            every: self.opts.every,
            stride: self.opts.stride,
            samples: self.opts.samples,
            seed: self.opts.seed,
            min_coverage: self.opts.min_coverage,
        }
    }

    /// Processes one frame: the image bytes (JPEG or PNG), its header and, for a run on
    /// precomputed maps (`features.source = "npy"`), the client's (C, 7, 12) map of it (which
    /// every frame of such a run needs, and no other run takes). A refused frame leaves the
    /// state as it was.
    pub fn process(
        &mut self,
        shared: &Shared,
        header: &FrameHeader,
        map: Option<Vec<f32>>,
        image: &[u8],
        max_pixels: u64,
    ) -> Result<FrameOutcome, FrameError> {
        let map = check_map(shared, map)?;
        if let Some(last) = self.last_frame {
            if header.frame <= last {
                return Err(FrameError::new(
                    "frame",
                    format!("frame number {} after {last}: numbers must increase", header.frame),
                ));
            }
        }
        let t = Instant::now();
        let rgb = decode_image(image, self.size, max_pixels)?;
        let dims = rgb.dimensions();
        let grey = GreyImage::from_rgb8(dims.0 as usize, dims.1 as usize, rgb.as_raw())
            .map_err(|e| FrameError::new("image", e.to_string()))?;
        let decode_ms = ms(t);

        let t = Instant::now();
        let hands = match &header.hands {
            Some(given) => client_hands(given, dims)?,
            None => shared.trackers.track(&mut self.tracks, &rgb)?,
        };
        let tracking_ms = ms(t);
        self.observe(shared, header.frame, rgb, &grey, hands, map, decode_ms, tracking_ms)
    }

    /// Appends a decoded frame with its hands to the timeline and forecasts it if it is a keyframe.
    #[allow(clippy::too_many_arguments)]
    fn observe(
        &mut self,
        shared: &Shared,
        frame: u64,
        rgb: image::RgbImage,
        grey: &GreyImage,
        hands: Vec<HandRecord>,
        map: Option<Vec<f32>>,
        decode_ms: f64,
        tracking_ms: f64,
    ) -> Result<FrameOutcome, FrameError> {
        let t = Instant::now();
        let masks: Vec<MaskBox> = hands.iter().map(hand_mask).collect();
        let (to_previous, estimated) = self.egomotion.step_masked(grey, &masks);
        let homography_ms = ms(t);
        let seen = hands.iter().map(|h| SeenHand { id: h.id, position: h.box_centre }).collect();
        self.ring.size = *self.size.get_or_insert(rgb.dimensions());
        self.last_frame = Some(frame);
        self.latest = Some(rgb);
        self.ring.frames.push(FrameObservation {
            hands,
            to_previous,
            estimated,
            decode_ms,
            tracking_ms,
            homography_ms,
        });
        self.numbers.push_back(frame);
        if let Some(m) = map {
            self.maps.push_back(m);
        }
        if self.ring.frames.len() > self.keep {
            self.ring.frames.remove(0);
            self.numbers.pop_front();
            if self.maps.len() > self.keep {
                self.maps.pop_front();
            }
        }
        let index = self.processed;
        self.processed += 1;
        let mut out = FrameOutcome { hands: seen, estimated, forecast: None, skipped: Vec::new() };
        if self.auto_forecast && is_keyframe(index, self.window, &self.forecast_options()) {
            let ordinal = self.keyframes;
            self.keyframes += 1;
            let (fc, skipped) = self.forecast_latest(shared, ordinal)?;
            out.forecast = fc;
            out.skipped = skipped;
        }
        Ok(out)
    }

    /// Forecasts at the latest frame (its window must be in the ring) as keyframe `ordinal`.
    pub fn forecast_latest(
        &self,
        shared: &Shared,
        ordinal: usize,
    ) -> Result<(Option<KeyframeOutcome>, Vec<String>), FrameError> {
        let Some(rgb) = &self.latest else {
            return Err(FrameError::new("frames", "no frame yet"));
        };
        let k = self.ring.frames.len() - 1;
        if k < (self.window - 1) * self.opts.stride {
            return Err(FrameError::new(
                "frames",
                format!(
                    "{} frames: a forecast needs {} ({} waypoints, one every {} frames)",
                    self.ring.frames.len(),
                    self.first_keyframe(),
                    self.window,
                    self.opts.stride
                ),
            ));
        }
        // The feature source reads the keyframe's image only; a run on precomputed maps takes
        // the window's maps, the client's.
        let png = self.scratch.join(format!("frame_{k:06}.png"));
        let t = Instant::now();
        let window: Vec<&[f32]> = match shared.exp.cfg.features.source {
            FeatureKind::None => Vec::new(),
            FeatureKind::Npy => (0..self.window)
                .map(|j| self.maps[k - (self.window - 1 - j) * self.opts.stride].as_slice())
                .collect(),
            _ => {
                madiff_viz::write_png_scratch(&png, rgb)
                    .map_err(|e| FrameError::new("scratch", e.to_string()))?;
                Vec::new()
            }
        };
        let write_ms = ms(t);
        let result = forecast::forecast_keyframe(
            &shared.exp,
            &self.ring,
            k,
            ordinal,
            &self.forecast_options(),
            &self.scratch,
            Some(&window),
        );
        let _ = std::fs::remove_file(&png);
        let (fc, skipped) = result.map_err(|e| FrameError::new("forecast", e.to_string()))?;
        let skipped = skipped.into_iter().map(|s| s.reason).collect();
        let frame_of = |i: usize| self.numbers.get(i).copied().unwrap_or(0);
        let fc = fc.map(|f| {
            let last = &self.ring.frames[k];
            let latency = StageLatency {
                queue_ms: 0.0,
                stages: Latency {
                    decode_ms: last.decode_ms,
                    tracking_ms: last.tracking_ms,
                    homography_ms: last.homography_ms,
                    features_ms: f.latency.features_ms + write_ms,
                    forecast_ms: f.latency.forecast_ms,
                    total_ms: last.decode_ms
                        + last.tracking_ms
                        + last.homography_ms
                        + f.latency.features_ms
                        + write_ms
                        + f.latency.forecast_ms,
                },
            };
            KeyframeOutcome {
                keyframe: ordinal,
                hands: f.hands.into_iter().map(|h| crate::protocol::client_numbered(h, &frame_of)).collect(),
                latency,
            }
        });
        Ok((fc, skipped))
    }
}

impl Drop for StreamState {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.scratch);
    }
}

/// The frame's map as the run needs it: required (C, 7, 12) for a run on precomputed maps,
/// refused for any other run.
fn check_map(shared: &Shared, map: Option<Vec<f32>>) -> Result<Option<Vec<f32>>, FrameError> {
    let cfg = &shared.exp.cfg;
    let c = cfg.model.visual_channels;
    match (cfg.features.source, map) {
        (FeatureKind::Npy, None) => Err(FrameError::new(
            "features",
            format!("this run reads precomputed maps (features.source \"npy\"): every frame needs its [{c}, 7, 12] map"),
        )),
        (FeatureKind::Npy, Some(m)) if m.len() != c * 84 => Err(FrameError::new(
            "features",
            format!("a map of {} channels; this run's maps have {c} ([{c}, 7, 12])", m.len() / 84),
        )),
        (FeatureKind::Npy, Some(m)) => Ok(Some(m)),
        (_, None) => Ok(None),
        (source, Some(_)) => Err(FrameError::new(
            "features",
            format!(
                "this run computes its features from the frames (features.source {}); send no map",
                serde_json::to_string(&source).unwrap_or_default()
            ),
        )),
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Decodes a JPEG or PNG, refusing other formats, frames over `max_pixels` and, once a stream
/// has a size, frames of another size.
pub fn decode_image(
    bytes: &[u8],
    size: Option<(u32, u32)>,
    max_pixels: u64,
) -> Result<image::RgbImage, FrameError> {
    let format = image::guess_format(bytes)
        .map_err(|_| FrameError::new("image", "not a JPEG or PNG image (unknown signature)"))?;
    if !matches!(format, image::ImageFormat::Jpeg | image::ImageFormat::Png) {
        return Err(FrameError::new(
            "image",
            format!("{format:?} images are not accepted: send JPEG or PNG"),
        ));
    }
    let reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| FrameError::new("image", format!("unreadable {format:?} header: {e}")))?;
    if (w as u64) * (h as u64) > max_pixels || w == 0 || h == 0 {
        return Err(FrameError::new(
            "image",
            format!("a {w}×{h} frame exceeds the limit of {max_pixels} pixels (or is empty)"),
        ));
    }
    if let Some((sw, sh)) = size {
        if (w, h) != (sw, sh) {
            return Err(FrameError::new("image", format!("a {w}×{h} frame in a stream of {sw}×{sh} frames")));
        }
    }
    let img = image::load_from_memory_with_format(bytes, format)
        .map_err(|e| FrameError::new("image", format!("corrupt {format:?}: {e}")))?;
    Ok(img.to_rgb8())
}

/// Refuses more than `max` client hands in one frame (named `field`): each would be forecast.
pub fn check_hand_count(given: Option<&[ClientHand]>, max: usize, field: &str) -> Result<(), FrameError> {
    match given {
        Some(h) if h.len() > max => Err(FrameError::new(
            field,
            format!("{} hands given: this service takes at most {max} per frame (--max-hands)", h.len()),
        )),
        _ => Ok(()),
    }
}

/// The tracker's records for hand positions a client sends.
fn client_hands(given: &[ClientHand], (w, h): (u32, u32)) -> Result<Vec<HandRecord>, FrameError> {
    let mut out: Vec<HandRecord> = Vec::with_capacity(given.len());
    for c in given {
        let [x, y] = c.position;
        if !x.is_finite() || !y.is_finite() {
            return Err(FrameError::new(
                "hands",
                format!("hand {}: position {:?} is not finite", c.id, c.position),
            ));
        }
        if out.iter().any(|o| o.id == c.id) {
            return Err(FrameError::new("hands", format!("hand id {} given twice", c.id)));
        }
        let handedness = match c.side.as_deref() {
            None | Some("right") => Side::Right,
            Some("left") => Side::Left,
            Some(s) => {
                return Err(FrameError::new("hands", format!("hand {}: side {s:?} (left or right)", c.id)))
            }
        };
        let (bw, bh) = (w as f32 / 10.0, h as f32 / 10.0);
        let bbox = c.bbox.unwrap_or([x - bw / 2.0, y - bh / 2.0, x + bw / 2.0, y + bh / 2.0]);
        if bbox.iter().any(|v| !v.is_finite()) {
            return Err(FrameError::new("hands", format!("hand {}: box {bbox:?} is not finite", c.id)));
        }
        out.push(HandRecord {
            id: c.id,
            handedness,
            handedness_score: 1.0,
            score: 1.0,
            palm_score: None,
            bbox,
            box_centre: c.position,
            centroid: c.position,
            landmarks: Vec::new(),
        });
    }
    Ok(out)
}

/// The keypoint mask of a hand: its box grown as `madiff predict --video` grows it.
fn hand_mask(h: &HandRecord) -> MaskBox {
    madiff_video::observe::hand_mask(h, madiff_video::observe::HAND_MASK_MARGIN)
}

/// A fresh scratch folder for one stream under `root`.
pub fn scratch_dir(root: &Path, id: &str) -> PathBuf {
    root.join(format!("stream-{id}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::RgbImage::new(w, h)
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn images_are_checked_before_they_are_decoded() {
        assert_eq!(decode_image(&png(8, 4), None, 100).unwrap().dimensions(), (8, 4));
        let e = decode_image(&png(8, 4), None, 16).unwrap_err();
        assert!(e.message.contains("exceeds"), "{e:?}");
        let e = decode_image(&png(8, 4), Some((4, 8)), 100).unwrap_err();
        assert!(e.message.contains("stream of 4×8"), "{e:?}");
        assert!(decode_image(b"hello world", None, 100).unwrap_err().message.contains("signature"));
        let mut cut = png(8, 4);
        cut.truncate(cut.len() / 2);
        assert_eq!(decode_image(&cut, None, 100).unwrap_err().field, "image");
        let mut gif = b"GIF89a".to_vec();
        gif.extend_from_slice(&[0; 20]);
        assert!(decode_image(&gif, None, 100).unwrap_err().message.contains("not accepted"));
    }

    #[test]
    fn client_hands_become_records_and_bad_ones_are_refused() {
        let given = vec![ClientHand { id: 3, position: [50.0, 20.0], side: Some("left".into()), bbox: None }];
        let r = client_hands(&given, (100, 40)).unwrap();
        assert_eq!((r[0].id, r[0].handedness, r[0].box_centre), (3, Side::Left, [50.0, 20.0]));
        assert_eq!(r[0].bbox, [45.0, 18.0, 55.0, 22.0]);
        let nan = vec![ClientHand { id: 1, position: [f32::NAN, 0.0], side: None, bbox: None }];
        assert!(client_hands(&nan, (10, 10)).unwrap_err().message.contains("not finite"));
        let twice = vec![given[0].clone(), given[0].clone()];
        assert!(client_hands(&twice, (10, 10)).unwrap_err().message.contains("twice"));
        let side = vec![ClientHand { side: Some("up".into()), ..given[0].clone() }];
        assert!(client_hands(&side, (10, 10)).is_err());
    }
}
