//! The reference client (`madiff client --server URL VIDEO`): opens a stream, sends a video's
//! frames as JPEG (or PNG) at a set pace, and collects every answer.

use crate::protocol::{
    encode_frame_with_features, ClientHand, Forecast, FrameHeader, ServerMessage, StreamCreated,
    StreamOptions,
};
use futures_util::{SinkExt, StreamExt};
use http_body_util::{BodyExt, Full};
use hyper::body::Bytes;
use hyper_util::client::legacy::Client;
use hyper_util::rt::TokioExecutor;
use std::path::Path;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// A client-side failure, with what it concerns.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The video could not be read or encoded.
    #[error("{path}: {message}")]
    Video {
        /// The video.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// The service refused or could not be reached.
    #[error("{url}: {message}")]
    Service {
        /// The address.
        url: String,
        /// What went wrong.
        message: String,
    },
}

/// How frames are encoded for the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// JPEG at a quality (1–100).
    Jpeg(u8),
    /// Lossless PNG (the service then sees exactly the decoded pixels).
    Png,
}

/// A video decoded and encoded for the wire, once, before streaming.
#[derive(Debug, Clone)]
pub struct EncodedVideo {
    /// Frame size `[w, h]`.
    pub size: (u32, u32),
    /// Every frame's image bytes.
    pub frames: Vec<Vec<u8>>,
    /// Every frame's (C, 7, 12) feature map, for a run on precomputed maps (`features.source =
    /// "npy"`); empty: no maps are sent.
    pub maps: Vec<Vec<f32>>,
}

impl EncodedVideo {
    /// Attaches the frames' feature maps from a (F, C, 7, 12) float `.npy` file with a row for
    /// every frame (extra rows are ignored).
    pub fn with_maps(mut self, path: &Path) -> Result<Self, ClientError> {
        let err = |m: String| ClientError::Video { path: path.display().to_string(), message: m };
        let arr = madiff_data::npy::read(path).map_err(|e| err(e.to_string()))?;
        if arr.shape.len() != 4 || arr.shape[2..] != [7, 12] || arr.shape[1] == 0 {
            return Err(err(format!("shape {:?}: the maps must be (F, C, 7, 12)", arr.shape)));
        }
        if arr.shape[0] < self.frames.len() {
            return Err(err(format!("{} maps for {} frames", arr.shape[0], self.frames.len())));
        }
        let per = arr.shape[1] * 84;
        let values = arr.to_f32();
        self.maps = values.chunks_exact(per).take(self.frames.len()).map(|m| m.to_vec()).collect();
        Ok(self)
    }
}

/// Decodes `video` (any ffmpeg input, a folder of frames or an image), resized to `width` pixels
/// wide where given, keeping at most `max_frames`, and encodes every frame.
pub fn encode_video(
    video: &Path,
    width: Option<u32>,
    encoding: Encoding,
    max_frames: Option<usize>,
) -> Result<EncodedVideo, ClientError> {
    let err = |m: String| ClientError::Video { path: video.display().to_string(), message: m };
    let mut reader = madiff_geometry::frames::open(video).map_err(|e| err(e.to_string()))?;
    let mut frames = Vec::new();
    let mut size = None;
    while max_frames.is_none_or(|m| frames.len() < m) {
        let Some(rgb) = reader.next_rgb() else { break };
        let mut rgb = rgb.map_err(|e| err(e.to_string()))?;
        if let Some(w) = width.filter(|&w| w != rgb.width()) {
            let h = ((rgb.height() as f64 * w as f64 / rgb.width() as f64).round() as u32).max(1);
            rgb = image::imageops::resize(&rgb, w, h, image::imageops::FilterType::Triangle);
        }
        size.get_or_insert(rgb.dimensions());
        frames.push(encode_image(&rgb, encoding).map_err(err)?);
    }
    let size = size.ok_or_else(|| err("no frames".into()))?;
    Ok(EncodedVideo { size, frames, maps: Vec::new() })
}

/// Encodes one frame.
pub fn encode_image(rgb: &image::RgbImage, encoding: Encoding) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    match encoding {
        Encoding::Png => rgb
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .map_err(|e| e.to_string())?,
        Encoding::Jpeg(q) => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q.clamp(1, 100))
            .encode_image(rgb)
            .map_err(|e| e.to_string())?,
    }
    Ok(out)
}

/// Everything a stream answered.
#[derive(Debug, Clone, Default)]
pub struct StreamReport {
    /// The stream's id.
    pub id: String,
    /// Frames the stream needed before its first keyframe.
    pub first_keyframe: usize,
    /// Frames sent.
    pub sent: usize,
    /// Frame numbers the service processed, in the order it said so.
    pub observed: Vec<u64>,
    /// Frame numbers it dropped.
    pub dropped: Vec<u64>,
    /// Its forecasts.
    pub forecasts: Vec<Forecast>,
    /// Round trip per forecast: from sending the keyframe to receiving its forecast (ms).
    pub round_trip_ms: Vec<f64>,
    /// Its error messages.
    pub errors: Vec<ServerMessage>,
    /// Its last message.
    pub end: Option<ServerMessage>,
}

/// A client of one service.
#[derive(Clone)]
pub struct ServiceClient {
    base: String,
    http: Client<hyper_util::client::legacy::connect::HttpConnector, Full<Bytes>>,
}

impl ServiceClient {
    /// A client of the service at `base` (`http://host:port`).
    pub fn new(base: &str) -> Self {
        Self {
            base: base.trim_end_matches('/').to_string(),
            http: Client::builder(TokioExecutor::new()).build_http(),
        }
    }

    /// Sends a request with a JSON (or empty) body; returns the status and the body.
    pub async fn request(
        &self,
        method: &str,
        path: &str,
        body: Option<&[u8]>,
    ) -> Result<(u16, Vec<u8>), ClientError> {
        let url = format!("{}{path}", self.base);
        let err = |m: String| ClientError::Service { url: url.clone(), message: m };
        let req = hyper::Request::builder()
            .method(method)
            .uri(&url)
            .header("content-type", "application/json")
            .body(Full::new(Bytes::from(body.unwrap_or_default().to_vec())))
            .map_err(|e| err(e.to_string()))?;
        let resp = self.http.request(req).await.map_err(|e| err(format!("unreachable: {e}")))?;
        let status = resp.status().as_u16();
        let bytes = resp.into_body().collect().await.map_err(|e| err(e.to_string()))?.to_bytes();
        Ok((status, bytes.to_vec()))
    }

    /// Opens a stream laid out as `opts`.
    pub async fn create_stream(&self, opts: &StreamOptions) -> Result<StreamCreated, ClientError> {
        let body = serde_json::to_vec(opts).unwrap_or_default();
        let (status, bytes) = self.request("POST", "/v1/streams", Some(&body)).await?;
        if status != 201 {
            return Err(ClientError::Service {
                url: format!("{}/v1/streams", self.base),
                message: format!("status {status}: {}", String::from_utf8_lossy(&bytes)),
            });
        }
        serde_json::from_slice(&bytes).map_err(|e| ClientError::Service {
            url: format!("{}/v1/streams", self.base),
            message: format!("unreadable answer: {e}"),
        })
    }

    /// Streams `video`'s frames at `fps` (0: as fast as the socket takes them), with the client's
    /// own hand positions where `hands` gives them for a frame index, then ends the stream and
    /// waits for its last message. `on_message` sees every answer as it arrives.
    pub async fn stream(
        &self,
        opts: &StreamOptions,
        video: &EncodedVideo,
        fps: f64,
        hands: Option<&(dyn Fn(usize) -> Vec<ClientHand> + Sync)>,
        on_message: &mut (dyn FnMut(&ServerMessage) + Send),
    ) -> Result<StreamReport, ClientError> {
        if !(fps == 0.0 || (fps.is_finite() && fps >= 1e-3)) {
            return Err(ClientError::Service {
                url: self.base.clone(),
                message: format!("{fps} frames per second: 0 (as fast as possible) or at least 0.001"),
            });
        }
        let created = self.create_stream(opts).await?;
        let ws_url = format!("{}{}", self.base.replacen("http", "ws", 1), created.ws);
        let err = |m: String| ClientError::Service { url: ws_url.clone(), message: m };
        let (socket, _) = tokio_tungstenite::connect_async(&ws_url).await.map_err(|e| err(e.to_string()))?;
        let (mut sink, mut source) = socket.split();
        let started = Instant::now();
        let sent_at = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Instant>::new()));
        let frames: Vec<Vec<u8>> = video
            .frames
            .iter()
            .enumerate()
            .map(|(i, img)| {
                let map = video.maps.get(i).map_or(&[][..], |m| m.as_slice());
                let header = FrameHeader {
                    frame: i as u64,
                    timestamp: if fps > 0.0 { i as f64 / fps } else { 0.0 },
                    hands: hands.map(|h| h(i)),
                    features: (!map.is_empty()).then_some([map.len() / 84, 7, 12]),
                };
                encode_frame_with_features(&header, map, img)
            })
            .collect();
        let times = sent_at.clone();
        let sender = tokio::spawn(async move {
            for (i, msg) in frames.into_iter().enumerate() {
                if fps > 0.0 {
                    let due =
                        started + Duration::try_from_secs_f64(i as f64 / fps).unwrap_or(Duration::MAX / 4);
                    tokio::time::sleep_until(due.into()).await;
                }
                if let Ok(mut t) = times.lock() {
                    t.push(Instant::now());
                }
                if sink.send(Message::Binary(msg.into())).await.is_err() {
                    return (i, sink);
                }
            }
            let _ = sink.send(Message::Text(r#"{"type":"end"}"#.into())).await;
            let n = times.lock().map_or(0, |t| t.len());
            (n, sink)
        });
        let mut report = StreamReport {
            id: created.id.clone(),
            first_keyframe: created.first_keyframe,
            ..Default::default()
        };
        while let Some(msg) = source.next().await {
            let text = match msg {
                Ok(Message::Text(t)) => t,
                Ok(Message::Close(_)) | Err(_) => break,
                Ok(_) => continue,
            };
            let Ok(m) = serde_json::from_str::<ServerMessage>(&text) else {
                return Err(err(format!("unreadable message: {text}")));
            };
            on_message(&m);
            match &m {
                ServerMessage::Observed { frame, .. } => report.observed.push(*frame),
                ServerMessage::Dropped { frames, .. } => report.dropped.extend(frames),
                ServerMessage::Forecast(f) => {
                    let sent = sent_at.lock().ok().and_then(|t| t.get(f.frame as usize).copied());
                    if let Some(s) = sent {
                        report.round_trip_ms.push(s.elapsed().as_secs_f64() * 1e3);
                    }
                    report.forecasts.push(f.clone());
                }
                ServerMessage::Error { .. } => report.errors.push(m.clone()),
                ServerMessage::End { .. } => {
                    report.end = Some(m);
                    break;
                }
            }
        }
        let (sent, mut sink) = sender.await.map_err(|e| err(e.to_string()))?;
        let _ = sink.close().await;
        report.sent = sent;
        Ok(report)
    }
}
