//! `POST /v1/predict`: one clip in one request, as frames (JPEG or PNG, base64) processed as a
//! stream would, or as precomputed inputs (waypoints and egomotion), forecast at its last frame.

use crate::limits::Limits;
use crate::protocol::{ClientHand, FrameHeader, StageLatency, StreamOptions};
use crate::stream::{FrameError, Shared, StreamState};
use madiff_experiment::config::FeatureKind;
use madiff_experiment::prepare::observed_length;
use madiff_video::forecast::{forecast_keyframe, ForecastOptions};
use madiff_video::observe::{FrameObservation, Observation};
use madiff_vision::hands::{HandRecord, Side};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// The body of `POST /v1/predict`: `frames` or `clip`, not both.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// Samples, stride, seed and coverage (`every` does not apply).
    #[serde(default)]
    pub options: StreamOptions,
    /// The clip's frames, oldest first; the forecast is made at the last one.
    #[serde(default)]
    pub frames: Vec<PredictFrame>,
    /// Or the clip's precomputed inputs.
    #[serde(default)]
    pub clip: Option<PrecomputedClip>,
}

impl PredictRequest {
    /// Frames (or waypoints) in the request.
    pub fn frame_count(&self) -> usize {
        self.frames.len() + self.clip.as_ref().map_or(0, |c| c.waypoints.len())
    }
}

/// One frame of a predict request.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PredictFrame {
    /// The JPEG or PNG bytes in base64 (a `data:` URL prefix is allowed).
    pub image: String,
    /// The hands in the frame where the client tracks them; `None`: the service's tracker.
    #[serde(default)]
    pub hands: Option<Vec<ClientHand>>,
    /// The frame's (C, 7, 12) feature map for a run on precomputed maps (`features.source =
    /// "npy"`): C·7·12 little-endian f32 values, channel-major, in base64.
    #[serde(default)]
    pub features: Option<String>,
}

/// A clip as its model inputs: one hand's waypoints, each in its own frame's pixels, and each
/// frame's homography into the previous one (the egomotion), without images (for checkpoints
/// whose feature source is `none`).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PrecomputedClip {
    /// Frame size `[w, h]` in pixels.
    pub frame_size: [u32; 2],
    /// The observed waypoints (pixels), as many as the checkpoint observes.
    pub waypoints: Vec<[f32; 2]>,
    /// Each waypoint's frame into the previous one's (the first is ignored); identities when absent.
    #[serde(default)]
    pub to_previous: Option<Vec<[[f64; 3]; 3]>>,
    /// `left` or `right` (default `right`).
    #[serde(default)]
    pub side: Option<String>,
}

/// The answer of `POST /v1/predict`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictAnswer {
    /// One forecast per hand at the clip's last frame.
    pub hands: Vec<madiff_video::forecast::HandForecast>,
    /// Hands seen there without a forecast, and why.
    pub skipped: Vec<String>,
    /// Per-stage latency of the last frame.
    pub latency: StageLatency,
}

/// A base64 feature map: whole (C, 7, 12) maps of finite little-endian f32 values.
fn decode_map(b64: &str) -> Result<Vec<f32>, String> {
    let bytes = decode_base64(b64)?;
    if bytes.is_empty() || bytes.len() % (84 * 4) != 0 {
        return Err(format!("{} bytes: a map is C·7·12 f32 values (a multiple of 336 bytes)", bytes.len()));
    }
    crate::protocol::map_values(&bytes)
}

/// Runs one predict request (blocking). `cancelled` is asked before every frame: once it says
/// the client has left, the request stops there (field `request`).
pub fn predict(
    shared: &Shared,
    req: PredictRequest,
    limits: &Limits,
    scratch: PathBuf,
    cancelled: &dyn Fn() -> bool,
) -> Result<PredictAnswer, FrameError> {
    let err = |f: &str, m: String| FrameError { field: f.into(), message: m };
    limits.check_options(&req.options).map_err(|(f, m)| err(&format!("options.{f}"), m))?;
    if req.frame_count() > limits.max_predict_frames {
        return Err(err(
            "frames",
            format!("{} frames: the limit is {}", req.frame_count(), limits.max_predict_frames),
        ));
    }
    for (i, f) in req.frames.iter().enumerate() {
        crate::stream::check_hand_count(f.hands.as_deref(), limits.max_hands, &format!("frames[{i}].hands"))?;
    }
    match (req.frames.is_empty(), req.clip) {
        (false, Some(_)) => Err(err("clip", "give frames or clip, not both".into())),
        (true, None) => Err(err("frames", "give frames or clip".into())),
        (true, Some(clip)) => predict_clip(shared, &req.options, &clip),
        (false, None) => {
            let mut opts = req.options;
            opts.every = 1;
            let mut state = StreamState::new(shared, opts, scratch, false)?;
            for (i, f) in req.frames.iter().enumerate() {
                if cancelled() {
                    return Err(err("request", "the client left".into()));
                }
                let bytes = decode_base64(&f.image).map_err(|m| err(&format!("frames[{i}].image"), m))?;
                let map = f
                    .features
                    .as_deref()
                    .map(|b| decode_map(b).map_err(|m| err(&format!("frames[{i}].features"), m)))
                    .transpose()?;
                let header = FrameHeader {
                    frame: i as u64,
                    timestamp: 0.0,
                    hands: f.hands.clone(),
                    features: map.as_ref().map(|m| [m.len() / 84, 7, 12]),
                };
                state
                    .process(shared, &header, map, &bytes, limits.max_frame_pixels)
                    .map_err(|e| err(&format!("frames[{i}].{}", e.field), e.message))?;
            }
            let (fc, skipped) = state.forecast_latest(shared, 0)?;
            Ok(match fc {
                Some(k) => PredictAnswer { hands: k.hands, skipped, latency: k.latency },
                None => PredictAnswer { hands: Vec::new(), skipped, latency: StageLatency::default() },
            })
        }
    }
}

fn predict_clip(
    shared: &Shared,
    opts: &StreamOptions,
    clip: &PrecomputedClip,
) -> Result<PredictAnswer, FrameError> {
    let err = |f: &str, m: String| FrameError { field: f.into(), message: m };
    let source = shared.exp.cfg.features.source;
    if source != FeatureKind::None {
        return Err(err(
            "clip",
            format!(
                "the checkpoint's feature source ({source:?}) reads frames: send frames instead of a clip"
            ),
        ));
    }
    let window = observed_length(shared.exp.cfg.run.max_len);
    let n = clip.waypoints.len();
    if n != window {
        return Err(err("clip.waypoints", format!("{n} waypoints: the checkpoint observes {window}")));
    }
    let [w, h] = clip.frame_size;
    if w == 0 || h == 0 {
        return Err(err("clip.frame_size", format!("{w}×{h}")));
    }
    if let Some(i) = clip.waypoints.iter().position(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return Err(err(&format!("clip.waypoints[{i}]"), "not finite".into()));
    }
    let homs = match &clip.to_previous {
        Some(m) if m.len() != n => {
            return Err(err("clip.to_previous", format!("{} matrices for {n} waypoints", m.len())));
        }
        Some(m) => {
            if let Some(i) = m.iter().position(|h| h.iter().flatten().any(|v| !v.is_finite())) {
                return Err(err(&format!("clip.to_previous[{i}]"), "not finite".into()));
            }
            m.clone()
        }
        None => vec![madiff_geometry::IDENTITY; n],
    };
    let handedness = match clip.side.as_deref() {
        None | Some("right") => Side::Right,
        Some("left") => Side::Left,
        Some(s) => return Err(err("clip.side", format!("{s:?} (left or right)"))),
    };
    let frames = clip
        .waypoints
        .iter()
        .zip(&homs)
        .enumerate()
        .map(|(i, (p, m))| FrameObservation {
            hands: vec![HandRecord {
                id: 0,
                handedness,
                handedness_score: 1.0,
                score: 1.0,
                palm_score: None,
                bbox: [p[0], p[1], p[0], p[1]],
                box_centre: *p,
                centroid: *p,
                landmarks: Vec::new(),
            }],
            to_previous: if i == 0 { madiff_geometry::IDENTITY } else { *m },
            estimated: i > 0,
            decode_ms: 0.0,
            tracking_ms: 0.0,
            homography_ms: 0.0,
        })
        .collect();
    let obs = Observation { size: (w, h), fps: None, frames, images: Vec::new() };
    let fopts = ForecastOptions {
        every: 1,
        stride: 1,
        samples: opts.samples.max(1),
        seed: opts.seed,
        min_coverage: 0.0,
    };
    let t = Instant::now();
    let (fc, skipped) =
        forecast_keyframe(&shared.exp, &obs, n - 1, 0, &fopts, std::path::Path::new("."), None)
            .map_err(|e| err("forecast", e.to_string()))?;
    let total = t.elapsed().as_secs_f64() * 1e3;
    let skipped = skipped.into_iter().map(|s| s.reason).collect();
    Ok(match fc {
        Some(k) => PredictAnswer {
            latency: StageLatency {
                queue_ms: 0.0,
                stages: madiff_video::forecast::Latency {
                    features_ms: k.latency.features_ms,
                    forecast_ms: k.latency.forecast_ms,
                    total_ms: total,
                    ..Default::default()
                },
            },
            hands: k.hands.into_iter().map(|h| crate::protocol::client_numbered(h, &|i| i as u64)).collect(),
            skipped,
        },
        None => PredictAnswer { hands: Vec::new(), skipped, latency: StageLatency::default() },
    })
}

/// Decodes standard base64 (padding optional, whitespace ignored, an optional `data:…;base64,`
/// prefix).
pub fn decode_base64(s: &str) -> Result<Vec<u8>, String> {
    let s = match s.find(";base64,") {
        Some(i) if s.starts_with("data:") => &s[i + 8..],
        _ => s,
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0u32);
    for (i, c) in s.bytes().enumerate() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => break,
            b' ' | b'\n' | b'\r' | b'\t' => continue,
            _ => return Err(format!("invalid base64 character {:?} at {i}", c as char)),
        } as u32;
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

/// Encodes bytes as standard padded base64.
pub fn encode_base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = ((b[0] as u32) << 16) | ((b[1] as u32) << 8) | b[2] as u32;
        for j in 0..4 {
            if j <= chunk.len() {
                out.push(A[((n >> (18 - 6 * j)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_round_trips_every_length() {
        for n in 0..20u8 {
            let data: Vec<u8> = (0..n).map(|i| i.wrapping_mul(37).wrapping_add(n)).collect();
            let text = encode_base64(&data);
            assert_eq!(decode_base64(&text).unwrap(), data);
            assert_eq!(decode_base64(&format!("data:image/png;base64,{text}")).unwrap(), data);
        }
        assert_eq!(encode_base64(b"Man"), "TWFu");
        assert_eq!(encode_base64(b"Ma"), "TWE=");
        assert!(decode_base64("TW!u").unwrap_err().contains("'!'"));
    }
}
