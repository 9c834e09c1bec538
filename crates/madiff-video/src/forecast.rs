//! Keyframes of an observed video → clips → forecasts. At every keyframe, each hand seen there
//! becomes a clip of the checkpoint's observed length (one waypoint every `stride` frames, the
//! box centre; short gaps in the track filled linearly), its waypoints and homographies in the
//! window's first frame (the EgoPAT3D-DT canvas), and the checkpoint forecasts its future.
//! Results are given in the keyframe's own pixels.

use super::observe::Observation;
use madiff_data::{Canvas, Clip, FrameSource, Hand, Homography};
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::experiment::Experiment;
use madiff_experiment::figures::sample_hotspot;
use madiff_experiment::predictions::{clip_prediction, predict_prepared};
use madiff_experiment::prepare::{observed_length, prepare_clips, with_future_slots, Prepared};
use madiff_linalg::homography::{apply, compose, invert, IDENTITY};
use madiff_vision::hands::Side;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// How keyframes and windows are laid out.
#[derive(Debug, Clone)]
pub struct ForecastOptions {
    /// A keyframe every this many frames.
    pub every: usize,
    /// Frames between two waypoints of a window.
    pub stride: usize,
    /// Samples per forecast.
    pub samples: usize,
    /// Sampling seed (keyframe `i` samples with `seed + i`).
    pub seed: u64,
    /// Least fraction of a window's frames in which the hand must be seen.
    pub min_coverage: f64,
}

/// Time spent per stage for one keyframe (ms): decoding, tracking and homographies of the
/// frames since the previous keyframe, then this keyframe's features and forecast.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// Decoding.
    pub decode_ms: f64,
    /// Hand tracking.
    pub tracking_ms: f64,
    /// Keypoints and homographies.
    pub homography_ms: f64,
    /// Loading the keyframe for the feature source (and the goal detector, when the run has one).
    pub features_ms: f64,
    /// The network (its own backbone included) and the sampler.
    pub forecast_ms: f64,
    /// All of it.
    pub total_ms: f64,
}

/// One hand's forecast at a keyframe, in the keyframe's pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandForecast {
    /// The tracker's id of the hand.
    pub hand_id: u32,
    /// Left or right (unmirrored).
    pub handedness: Side,
    /// Frames of the observed waypoints.
    pub observed_frames: Vec<usize>,
    /// Waypoints filled in where the hand was not seen.
    pub interpolated: usize,
    /// Observed waypoints (pixels).
    pub past: Vec<[f32; 2]>,
    /// Every sample's future waypoints (pixels).
    pub samples: Vec<Vec<[f32; 2]>>,
    /// Their mean (pixels).
    pub mean: Vec<[f32; 2]>,
    /// The hotspot of the samples' end points over the keyframe, 32×32 `[row][col]`.
    pub hotspot: Vec<Vec<f32>>,
}

/// Everything forecast at one keyframe.
#[derive(Debug, Clone, Serialize)]
pub struct KeyframeForecast {
    /// The keyframe's index in the video.
    pub frame: usize,
    /// One forecast per hand seen there.
    pub hands: Vec<HandForecast>,
    /// Per-stage latency.
    pub latency: Latency,
}

/// A keyframe with no forecast, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// The keyframe's index.
    pub frame: usize,
    /// Why nothing was forecast there.
    pub reason: String,
}

/// The homography mapping frame `b`'s pixels into frame `a`'s (`a ≤ b`), from the
/// per-frame homographies into the previous frame.
pub fn between(obs: &Observation, a: usize, b: usize) -> Homography {
    (a + 1..=b).fold(IDENTITY, |m, f| compose(&m, &obs.frames[f].to_previous))
}

/// A window's waypoints for hand `id`: box centres at `frames`, gaps filled linearly (held at
/// the ends). `None` when the hand is seen in fewer than `min_coverage` of them.
fn track_points(
    obs: &Observation,
    frames: &[usize],
    id: u32,
    min_coverage: f64,
) -> Option<(Vec<[f64; 2]>, usize)> {
    let seen: Vec<Option<[f64; 2]>> = frames
        .iter()
        .map(|&f| {
            obs.frames[f]
                .hands
                .iter()
                .find(|h| h.id == id)
                .map(|h| [h.box_centre[0] as f64, h.box_centre[1] as f64])
        })
        .collect();
    let known: Vec<usize> = (0..seen.len()).filter(|&i| seen[i].is_some()).collect();
    if known.is_empty() || (known.len() as f64) < min_coverage * frames.len() as f64 {
        return None;
    }
    let mut out = Vec::with_capacity(seen.len());
    for i in 0..seen.len() {
        let p = match seen[i] {
            Some(p) => p,
            None => {
                let before = known.iter().rev().find(|&&j| j < i).copied();
                let after = known.iter().find(|&&j| j > i).copied();
                match (before, after) {
                    (Some(a), Some(b)) => {
                        let (pa, pb) = (seen[a].unwrap_or_default(), seen[b].unwrap_or_default());
                        let t = (i - a) as f64 / (b - a) as f64;
                        [pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1])]
                    }
                    (Some(a), None) => seen[a].unwrap_or_default(),
                    (None, Some(b)) => seen[b].unwrap_or_default(),
                    (None, None) => return None,
                }
            }
        };
        out.push(p);
    }
    Some((out, seen.len() - known.len()))
}

/// The features of a keyframe clip of `slots` waypoints (the window, then the future slots) on a
/// run on precomputed maps, laid out as a `.npy` clip's are prepared (`max_len` maps of C·7·12):
/// the window's `maps` (one per waypoint, in order), the keyframe's map held over the future
/// slots (no future frame exists online, as for the egomotion, which is held too), zeros after.
fn window_maps(maps: &[&[f32]], channels: usize, slots: usize, max_len: usize) -> Result<Vec<f32>> {
    let per = channels * 84;
    let src = Path::new("keyframe");
    let Some(last) = maps.last() else {
        return Err(TrainError::input(src, "features", "a window needs at least one map"));
    };
    if let Some(i) = maps.iter().position(|m| m.len() != per) {
        return Err(TrainError::input(
            src,
            "features",
            format!("map {i} has {} values, expected {channels}×7×12 = {per}", maps[i].len()),
        ));
    }
    let mut values = vec![0f32; max_len * per];
    for (j, row) in values.chunks_exact_mut(per).take(slots).enumerate() {
        row.copy_from_slice(maps.get(j).unwrap_or(last));
    }
    Ok(values)
}

/// The clip of hand `id` over `frames` (ending at the keyframe): waypoints and homographies in
/// the window's first frame. Only the keyframe's image exists on disk (the feature source reads
/// the last observed frame only).
fn window_clip(
    obs: &Observation,
    frames: &[usize],
    id: u32,
    side: Side,
    points_px: &[[f64; 2]],
    frame_dir: &Path,
) -> Clip {
    let (w, h) = obs.size;
    let mut stack = vec![IDENTITY];
    for j in 1..frames.len() {
        stack.push(compose(&stack[j - 1], &between(obs, frames[j - 1], frames[j])));
    }
    let points = points_px
        .iter()
        .zip(&stack)
        .map(|(p, m)| {
            let q = apply(m, *p).unwrap_or(*p);
            [(q[0] / w as f64) as f32, (q[1] / h as f64) as f32]
        })
        .collect::<Vec<_>>();
    let n = points.len();
    Clip {
        id: format!("frame{}-hand{id}", frames[n - 1]),
        hand: Some(match side {
            Side::Left => Hand::Left,
            Side::Right => Hand::Right,
        }),
        frame_size: obs.size,
        point_valid: vec![true; n],
        points,
        n_obs: n,
        frame_ids: frames.iter().map(|&f| f as u32).collect(),
        canvas: Canvas::First,
        homographies: Some(stack),
        features: None,
        frames: Some(FrameSource::Files(
            frames.iter().map(|f| frame_dir.join(format!("frame_{f:06}.png"))).collect(),
        )),
        affordance: Vec::new(),
        verb: None,
    }
}

/// The keyframe clips prepared for `exp`; a run on precomputed maps takes the window's `maps`
/// (in memory: the clips carry no feature files).
fn prepare_window(exp: &Experiment, clips: &[Clip], maps: Option<&[&[f32]]>) -> Result<Vec<Prepared>> {
    let mut popts = exp.prepare_options();
    let Some(channels) = popts.npy_channels.take() else {
        return prepare_clips(clips, &popts);
    };
    let maps = maps.ok_or_else(|| {
        TrainError::input(
            Path::new("keyframe"),
            "features",
            "a run on precomputed maps needs the window's maps",
        )
    })?;
    let mut prepared = prepare_clips(clips, &popts)?;
    for p in &mut prepared {
        p.visual = Some(window_maps(maps, channels, p.n_valid, popts.max_len)?);
    }
    Ok(prepared)
}

/// The keyframes of a video of `n` frames: every `every`-th frame from the first with a full window.
pub fn keyframes(n: usize, window: usize, opts: &ForecastOptions) -> Vec<usize> {
    (0..n).filter(|&k| is_keyframe(k, window, opts)).collect()
}

/// Whether frame `k` is a keyframe (see [`keyframes`]), whatever the video's length.
pub fn is_keyframe(k: usize, window: usize, opts: &ForecastOptions) -> bool {
    let first = (window - 1) * opts.stride;
    k >= first && (k - first) % opts.every == 0
}

/// Forecasts every keyframe of `obs` with `exp`; `progress` is called after each keyframe.
pub fn forecast_keyframes(
    exp: &Experiment,
    obs: &Observation,
    opts: &ForecastOptions,
    frame_dir: &Path,
    progress: &dyn Fn(),
) -> Result<(Vec<KeyframeForecast>, Vec<Skipped>)> {
    let window = observed_length(exp.cfg.run.max_len);
    let mut done = Vec::new();
    let mut skipped = Vec::new();
    let keys = keyframes(obs.frames.len(), window, opts);
    for (ki, &k) in keys.iter().enumerate() {
        let (forecast, skips) = forecast_keyframe(exp, obs, k, ki, opts, frame_dir, None)?;
        done.extend(forecast);
        skipped.extend(skips);
        progress();
    }
    Ok((done, skipped))
}

/// Forecasts keyframe `k` of `obs`, the `ordinal`-th keyframe (it samples with seed
/// `opts.seed + ordinal`): one forecast per hand seen there with a full enough window, and the
/// hands (or the keyframe) without one. The frame `k` needs a full window behind it
/// ([`is_keyframe`]) and its image in `frame_dir` where the feature source reads frames; a run
/// on precomputed maps (`npy`) takes the window's `maps` instead (one C·7·12 map per waypoint,
/// in order), the keyframe's held over the future slots.
pub fn forecast_keyframe(
    exp: &Experiment,
    obs: &Observation,
    k: usize,
    ordinal: usize,
    opts: &ForecastOptions,
    frame_dir: &Path,
    maps: Option<&[&[f32]]>,
) -> Result<(Option<KeyframeForecast>, Vec<Skipped>)> {
    let window = observed_length(exp.cfg.run.max_len);
    let (w, h) = (obs.size.0 as f64, obs.size.1 as f64);
    let mut skipped = Vec::new();
    let span = (window - 1) * opts.stride;
    if k < span || k >= obs.frames.len() {
        return Err(TrainError::input(
            Path::new("keyframe"),
            "frame",
            format!("frame {k} has no full window of {window} waypoints in {} frames", obs.frames.len()),
        ));
    }
    let frames: Vec<usize> = (0..window).map(|j| k - (window - 1 - j) * opts.stride).collect();
    let since = k.saturating_sub(opts.every - 1)..=k;
    let stage = |f: &dyn Fn(&super::observe::FrameObservation) -> f64| {
        since.clone().map(|i| f(&obs.frames[i])).sum::<f64>()
    };
    let mut latency = Latency {
        decode_ms: stage(&|f| f.decode_ms),
        tracking_ms: stage(&|f| f.tracking_ms),
        homography_ms: stage(&|f| f.homography_ms),
        ..Latency::default()
    };
    let mut clips = Vec::new();
    let mut meta = Vec::new();
    for hand in &obs.frames[k].hands {
        match track_points(obs, &frames, hand.id, opts.min_coverage) {
            Some((pts, filled)) => {
                clips.push(with_future_slots(
                    &window_clip(obs, &frames, hand.id, hand.handedness, &pts, frame_dir),
                    exp.cfg.run.max_len,
                ));
                meta.push((hand.id, hand.handedness, filled));
            }
            None => skipped.push(Skipped {
                frame: k,
                reason: format!(
                    "hand {} seen in under {:.0} % of its window",
                    hand.id,
                    opts.min_coverage * 100.0
                ),
            }),
        }
    }
    if clips.is_empty() {
        if obs.frames[k].hands.is_empty() {
            skipped.push(Skipped { frame: k, reason: "no hand tracked".into() });
        }
        return Ok((None, skipped));
    }
    let t = Instant::now();
    let prepared = prepare_window(exp, &clips, maps)?;
    latency.features_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let preds = predict_prepared(
        exp,
        &clips,
        &prepared,
        opts.samples,
        opts.seed.wrapping_add(ordinal as u64),
        false,
    )?;
    latency.forecast_ms = t.elapsed().as_secs_f64() * 1e3;
    latency.total_ms = latency.decode_ms
        + latency.tracking_ms
        + latency.homography_ms
        + latency.features_ms
        + latency.forecast_ms;
    // From the window's first frame (normalised) into the keyframe's pixels.
    let last = clips[0].homographies.as_ref().and_then(|s| s.get(window - 1)).copied().unwrap_or(IDENTITY);
    let back = invert(&last).ok_or_else(|| {
        TrainError::input(Path::new(&clips[0].id), "homography", "the window's egomotion is singular")
    })?;
    let to_px = |p: &[f32; 2]| -> [f32; 2] {
        let q =
            apply(&back, [p[0] as f64 * w, p[1] as f64 * h]).unwrap_or([p[0] as f64 * w, p[1] as f64 * h]);
        [q[0] as f32, q[1] as f32]
    };
    let mut hands = Vec::new();
    for ((clip, pred), (id, side, filled)) in clips.iter().zip(&preds).zip(meta) {
        let cp = clip_prediction(clip, pred);
        let samples: Vec<Vec<[f32; 2]>> = cp.samples.iter().map(|s| s.iter().map(to_px).collect()).collect();
        let normalised: Vec<Vec<[f32; 2]>> =
            samples.iter().map(|s| s.iter().map(|p| [p[0] / w as f32, p[1] / h as f32]).collect()).collect();
        hands.push(HandForecast {
            hand_id: id,
            handedness: side,
            observed_frames: frames.clone(),
            interpolated: filled,
            past: cp.past.iter().map(to_px).collect(),
            mean: cp.mean.iter().map(to_px).collect(),
            hotspot: sample_hotspot(&normalised, &[]).iter().map(|r| r.to_vec()).collect(),
            samples,
        });
    }
    Ok((Some(KeyframeForecast { frame: k, hands, latency }), skipped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observe::FrameObservation;
    use madiff_vision::hands::HandRecord;

    fn frame(hand: Option<[f32; 2]>, shift: f64) -> FrameObservation {
        FrameObservation {
            hands: hand
                .map(|c| HandRecord {
                    id: 7,
                    handedness: Side::Right,
                    handedness_score: 0.9,
                    score: 0.9,
                    palm_score: None,
                    bbox: [c[0] - 5.0, c[1] - 5.0, c[0] + 5.0, c[1] + 5.0],
                    box_centre: c,
                    centroid: c,
                    landmarks: vec![],
                })
                .into_iter()
                .collect(),
            to_previous: [[1.0, 0.0, shift], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            estimated: true,
            decode_ms: 1.0,
            tracking_ms: 2.0,
            homography_ms: 3.0,
        }
    }

    fn obs(hands: &[Option<[f32; 2]>]) -> Observation {
        Observation {
            size: (100, 50),
            fps: Some(30.0),
            frames: hands.iter().map(|&h| frame(h, 2.0)).collect(),
            images: vec![],
        }
    }

    #[test]
    fn keyframes_start_with_the_first_full_window() {
        let o = ForecastOptions { every: 3, stride: 2, samples: 1, seed: 0, min_coverage: 0.5 };
        assert_eq!(keyframes(12, 3, &o), vec![4, 7, 10]);
        assert!(keyframes(4, 3, &o).is_empty());
    }

    #[test]
    fn gaps_are_filled_linearly_and_sparse_tracks_refused() {
        let o = obs(&[Some([10.0, 10.0]), None, Some([30.0, 20.0]), None]);
        let (pts, filled) = track_points(&o, &[0, 1, 2, 3], 7, 0.5).unwrap();
        assert_eq!(filled, 2);
        assert_eq!(pts[1], [20.0, 15.0]);
        assert_eq!(pts[3], [30.0, 20.0]);
        assert!(track_points(&o, &[0, 1, 2, 3], 7, 0.75).is_none());
        assert!(track_points(&o, &[0, 1], 9, 0.1).is_none());
    }

    #[test]
    fn window_points_live_in_the_first_frame() {
        // Each frame is the previous one shifted: x in frame f is x + 2 in frame f − 1.
        let o = obs(&[Some([10.0, 10.0]); 5]);
        assert_eq!(between(&o, 1, 4)[0][2], 6.0);
        let c = window_clip(&o, &[1, 3], 7, Side::Right, &[[10.0, 10.0], [10.0, 10.0]], Path::new("/tmp"));
        assert_eq!(c.points[0], [0.1, 0.2]);
        assert!((c.points[1][0] - 0.14).abs() < 1e-6);
        assert_eq!(c.canvas, Canvas::First);
        assert_eq!(c.frame_ids, vec![1, 3]);
    }

    #[test]
    fn window_maps_hold_the_keyframe_map_over_the_future_slots() {
        let (a, b): (Vec<f32>, Vec<f32>) = ((0..168).map(|i| i as f32).collect(), vec![-1.5; 168]);
        // Two waypoints, two future slots, padded to six.
        let v = window_maps(&[&a, &b], 2, 4, 6).unwrap();
        assert_eq!(v.len(), 6 * 168);
        assert_eq!(&v[..168], &a[..]);
        for row in 1..4 {
            assert_eq!(&v[row * 168..(row + 1) * 168], &b[..], "row {row}");
        }
        assert!(v[4 * 168..].iter().all(|&x| x == 0.0));
        let e = window_maps(&[&a, &b[..10]], 2, 4, 6).unwrap_err().to_string();
        assert!(e.contains("map 1 has 10 values"), "{e}");
        assert!(window_maps(&[], 2, 4, 6).is_err());
    }
}
