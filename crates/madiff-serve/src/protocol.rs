//! The wire format of the service: the JSON of its HTTP routes, the binary frame messages a
//! client sends over a stream's WebSocket, and the JSON messages the service answers with.
//!
//! A frame message is binary: a little-endian `u32` n, then n bytes of JSON ([`FrameHeader`]),
//! then the image (JPEG or PNG). Text messages from the client are JSON control messages
//! ([`ClientControl`]); everything the service sends is a JSON text message ([`ServerMessage`]).

use madiff_video::forecast::{HandForecast, Latency};
use serde::{Deserialize, Serialize};

/// How a stream's forecasts are laid out (`POST /v1/streams`); every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamOptions {
    /// Samples K per forecast.
    pub samples: usize,
    /// A keyframe (a forecast) every this many processed frames.
    pub every: usize,
    /// Frames between two waypoints of a window.
    pub stride: usize,
    /// Where a window's waypoints and egomotion live: `window` (its first frame, the EgoPAT3D-DT
    /// convention, as `madiff predict --video`).
    pub canvas: CanvasMode,
    /// Sampling seed (the n-th keyframe of the stream samples with `seed + n`).
    pub seed: u64,
    /// Least fraction of a window's waypoints in which the hand must be seen.
    pub min_coverage: f64,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self { samples: 10, every: 4, stride: 1, canvas: CanvasMode::Window, seed: 0, min_coverage: 0.5 }
    }
}

/// The canvas of a stream's windows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CanvasMode {
    /// Every window in its own first frame (re-anchored at every keyframe).
    Window,
}

/// The answer to `POST /v1/streams`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StreamCreated {
    /// The stream's id.
    pub id: String,
    /// The path of its WebSocket.
    pub ws: String,
    /// Observed waypoints per forecast (the checkpoint's).
    pub window: usize,
    /// Frames a stream needs before its first forecast.
    pub first_keyframe: usize,
    /// The options in force.
    pub options: StreamOptions,
}

/// A hand position given by the client in place of the service's tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClientHand {
    /// The client's id of the hand (stable across frames).
    pub id: u32,
    /// Its position in the frame's pixels `[x, y]` (the waypoint).
    pub position: [f32; 2],
    /// `left` or `right` (default `right`).
    #[serde(default)]
    pub side: Option<String>,
    /// Its box `[x0, y0, x1, y1]` in pixels, masked out of the egomotion keypoints (default: a
    /// box of a tenth of the frame around the position).
    #[serde(default)]
    pub bbox: Option<[f32; 4]>,
}

/// The JSON header of a frame message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameHeader {
    /// The client's frame number, strictly increasing within a stream.
    pub frame: u64,
    /// Capture time in seconds (echoed back).
    #[serde(default)]
    pub timestamp: f64,
    /// The hands in the frame where the client tracks them itself; `None`: the service's tracker.
    #[serde(default)]
    pub hands: Option<Vec<ClientHand>>,
    /// The shape `[C, 7, 12]` of the frame's own visual feature map, for a run trained on
    /// precomputed maps (`features.source = "npy"`): its C·7·12 values follow the header as
    /// little-endian f32, before the image.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<[usize; 3]>,
}

/// Client control messages (WebSocket text).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientControl {
    /// No more frames: process what is queued, answer [`ServerMessage::End`], close.
    End,
}

/// Time spent on one keyframe (ms): waiting in the stream's queue, then the keyframe's own
/// decoding, tracking and homography, its features and its forecast (`stages`, whose
/// `total_ms` counts the wait too: from arrival to the answer). On the wire the stages sit
/// beside `queue_ms`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageLatency {
    /// From arrival to the start of processing.
    pub queue_ms: f64,
    /// The stages of `madiff predict --video`'s latency, for this keyframe alone.
    #[serde(flatten)]
    pub stages: Latency,
}

/// One hand seen in a processed frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeenHand {
    /// Its track id.
    pub id: u32,
    /// Its waypoint (box centre, pixels).
    pub position: [f32; 2],
}

/// A keyframe's forecast.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forecast {
    /// The client's frame number of the keyframe.
    pub frame: u64,
    /// Its timestamp as the client sent it.
    pub timestamp: f64,
    /// The stream's keyframe count before this one.
    pub keyframe: usize,
    /// One forecast per hand (pixels of the keyframe; `observed_frames` are client frame numbers).
    pub hands: Vec<HandForecast>,
    /// Hands seen at the keyframe without a forecast, and why.
    pub skipped: Vec<String>,
    /// Per-stage latency.
    pub latency: StageLatency,
}

/// `h` with its stream-timeline frame indices (`observed_frames`) replaced by the client's
/// frame numbers, as `frame_of` maps them.
pub fn client_numbered(mut h: HandForecast, frame_of: &dyn Fn(usize) -> u64) -> HandForecast {
    h.observed_frames = h.observed_frames.iter().map(|&f| frame_of(f) as usize).collect();
    h
}

/// Messages from the service on a stream's WebSocket.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// A frame was processed (decoded, tracked, chained).
    Observed {
        /// Its client frame number.
        frame: u64,
        /// Hands seen in it.
        hands: Vec<SeenHand>,
        /// Whether its homography into the previous frame was estimated.
        estimated: bool,
    },
    /// A keyframe's forecast.
    Forecast(Forecast),
    /// Frames dropped unprocessed because newer ones arrived faster than they could be
    /// processed (oldest first).
    Dropped {
        /// Their client frame numbers.
        frames: Vec<u64>,
        /// Frames this stream has dropped in all.
        total: u64,
    },
    /// A message or frame was refused; the stream goes on.
    Error {
        /// The frame concerned, if any.
        frame: Option<u64>,
        /// The part at fault (`header`, `image`, `frame`, …).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The stream is over.
    End {
        /// Frames processed.
        processed: u64,
        /// Frames dropped.
        dropped: u64,
        /// Forecasts sent.
        forecasts: u64,
        /// Why it ended (`client`, `shutdown`, `deleted`).
        reason: String,
    },
}

/// Builds a frame message from its header and image bytes.
pub fn encode_frame(header: &FrameHeader, image: &[u8]) -> Vec<u8> {
    encode_frame_with_features(header, &[], image)
}

/// Builds a frame message from its header, its feature map's values (the header's `features`
/// gives their shape; empty without one) and its image bytes.
pub fn encode_frame_with_features(header: &FrameHeader, features: &[f32], image: &[u8]) -> Vec<u8> {
    let json = serde_json::to_vec(header).unwrap_or_default();
    let mut out = Vec::with_capacity(4 + json.len() + 4 * features.len() + image.len());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    for v in features {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(image);
    out
}

/// A frame message's parts.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameParts<'a> {
    /// The JSON header.
    pub header: FrameHeader,
    /// The feature map's values (C·7·12, channel-major) where the header announces one.
    pub features: Option<Vec<f32>>,
    /// The JPEG or PNG bytes.
    pub image: &'a [u8],
}

/// Splits a frame message into its header, feature map and image bytes; the error says which
/// part is wrong (a feature map must be (C, 7, 12) with C ≥ 1 and finite values).
pub fn decode_frame(msg: &[u8]) -> Result<FrameParts<'_>, (String, String)> {
    let err = |f: &str, m: String| (f.to_string(), m);
    if msg.len() < 4 {
        return Err(err("header", format!("a frame message of {} bytes has no header length", msg.len())));
    }
    let n = u32::from_le_bytes([msg[0], msg[1], msg[2], msg[3]]) as usize;
    if n > msg.len() - 4 {
        return Err(err(
            "header",
            format!("header length {n} exceeds the {} bytes that follow", msg.len() - 4),
        ));
    }
    let header: FrameHeader =
        serde_json::from_slice(&msg[4..4 + n]).map_err(|e| err("header", format!("invalid JSON: {e}")))?;
    let mut rest = &msg[4 + n..];
    let features = match header.features {
        None => None,
        Some(shape) => {
            if shape[0] == 0 || shape[1..] != [7, 12] {
                return Err(err("features", format!("shape {shape:?}: a map is [C, 7, 12] with C ≥ 1")));
            }
            let bytes = shape[0].checked_mul(84 * 4).filter(|&b| b <= rest.len()).ok_or_else(|| {
                err(
                    "features",
                    format!(
                        "a {shape:?} map needs {} bytes after the header; {} follow",
                        shape[0].saturating_mul(336),
                        rest.len()
                    ),
                )
            })?;
            let values = map_values(&rest[..bytes]).map_err(|m| err("features", m))?;
            rest = &rest[bytes..];
            Some(values)
        }
    };
    if rest.is_empty() {
        return Err(err("image", "no image bytes after the header".into()));
    }
    Ok(FrameParts { header, features, image: rest })
}

/// A feature map's values from their little-endian f32 bytes; an error names the first value
/// that is not finite.
pub fn map_values(bytes: &[u8]) -> Result<Vec<f32>, String> {
    let values: Vec<f32> =
        bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(format!("value {i} of the map is not finite ({})", values[i])),
        None => Ok(values),
    }
}

/// Parses a JSON body (an empty or blank body is `{}`); the error names the field at fault where
/// serde names one (else `body`) and says what is wrong.
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, (String, String)> {
    let body = if body.iter().all(u8::is_ascii_whitespace) { &b"{}"[..] } else { body };
    serde_json::from_slice(body).map_err(|e| {
        let msg = e.to_string();
        // An empty key (`{"": 1}`) names no field: the body is at fault.
        let field = msg
            .split('`')
            .nth(1)
            .filter(|f| !f.is_empty() && msg.contains("field"))
            .unwrap_or("body")
            .to_string();
        (field, format!("invalid request body: {msg}"))
    })
}

/// The JSON body of an error answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ErrorBody {
    /// What is wrong.
    pub error: String,
    /// The field or part at fault.
    pub field: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_message_round_trips_and_bad_ones_name_their_part() {
        let h = FrameHeader { frame: 7, timestamp: 0.25, hands: None, features: None };
        let msg = encode_frame(&h, b"\xff\xd8jpeg");
        let parts = decode_frame(&msg).unwrap();
        assert_eq!((parts.header, parts.features, parts.image), (h, None, &b"\xff\xd8jpeg"[..]));
        assert_eq!(decode_frame(b"ab").unwrap_err().0, "header");
        assert_eq!(decode_frame(&[200, 0, 0, 0, b'{']).unwrap_err().0, "header");
        let bad = encode_frame(&FrameHeader { frame: 1, timestamp: 0.0, hands: None, features: None }, b"");
        assert_eq!(decode_frame(&bad).unwrap_err().0, "image");
        let mut junk = vec![2, 0, 0, 0];
        junk.extend_from_slice(b"{]xx");
        assert!(decode_frame(&junk).unwrap_err().1.contains("invalid JSON"));
    }

    #[test]
    fn a_feature_map_travels_between_header_and_image_and_bad_ones_are_refused() {
        let map: Vec<f32> = (0..2 * 84).map(|i| i as f32 * 0.5 - 3.0).collect();
        let h = FrameHeader { frame: 3, timestamp: 0.0, hands: None, features: Some([2, 7, 12]) };
        let msg = encode_frame_with_features(&h, &map, b"png!");
        let parts = decode_frame(&msg).unwrap();
        assert_eq!((parts.features.as_deref(), parts.image), (Some(&map[..]), &b"png!"[..]));
        // Too few values, a wrong shape, a NaN, and a map with no image after it.
        let short = encode_frame_with_features(&h, &map[..100], b"");
        assert_eq!(decode_frame(&short).unwrap_err().0, "features");
        let shaped = FrameHeader { features: Some([2, 12, 7]), ..h.clone() };
        assert_eq!(
            decode_frame(&encode_frame_with_features(&shaped, &map, b"png!")).unwrap_err().0,
            "features"
        );
        let mut nan = map.clone();
        nan[5] = f32::NAN;
        let e = decode_frame(&encode_frame_with_features(&h, &nan, b"png!")).unwrap_err();
        assert!(e.0 == "features" && e.1.contains("value 5"), "{e:?}");
        assert_eq!(decode_frame(&encode_frame_with_features(&h, &map, b"")).unwrap_err().0, "image");
        let huge = FrameHeader { features: Some([usize::MAX, 7, 12]), ..h };
        assert_eq!(
            decode_frame(&encode_frame_with_features(&huge, &map, b"png!")).unwrap_err().0,
            "features"
        );
    }

    #[test]
    fn stream_options_refuse_unknown_keys() {
        let o: StreamOptions = serde_json::from_str(r#"{"samples": 3}"#).unwrap();
        assert_eq!((o.samples, o.every), (3, StreamOptions::default().every));
        let e = serde_json::from_str::<StreamOptions>(r#"{"sample": 3}"#).unwrap_err().to_string();
        assert!(e.contains("sample"), "{e}");
        assert!(serde_json::from_str::<StreamOptions>(r#"{"canvas": "moon"}"#).is_err());
    }
}
