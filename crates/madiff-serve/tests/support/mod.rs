//! What the service's in-process tests share: a tiny untrained model (no feature source, so no
//! asset is read), a service on a loopback port that stops when told, raw HTTP and WebSocket
//! clients, and synthetic frames.
#![allow(dead_code)]

use madiff_serve::protocol::{encode_frame, ClientHand, FrameHeader, ServerMessage, StreamOptions};
use madiff_serve::{Limits, ServeConfig, Service, Shared, Stopped};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;

/// A tiny model with no visual input: a window of 7 waypoints.
pub const CONFIG: &str = r#"
preset = "small"
seed = 2
[model]
hidden = 16
n_layers = 1
visual_channels = 12
loc_mid = 8
post_h1 = 16
post_h2 = 8
[features]
source = "none"
[run]
max_len = 12
"#;

/// The tiny model with its trackers (their models are never found: frames give their hands).
pub fn shared(max_hands: usize) -> Shared {
    let cfg =
        madiff_experiment::config::TrainConfig::from_toml(CONFIG, std::path::Path::new("tiny.toml")).unwrap();
    let exp = madiff_experiment::Experiment::new(&cfg, &candle_core::Device::Cpu, false).unwrap();
    let config = madiff_vision::hands::TrackerConfig { max_hands, ..Default::default() };
    let missing = std::env::temp_dir().join("madiff-serve-test-no-models");
    Shared {
        exp,
        pair: Default::default(),
        trackers: madiff_serve::trackers::Trackers::new(
            Some(missing),
            madiff_vision::Provider::Cpu,
            config,
            1,
        ),
    }
}

/// A running service.
pub struct Running {
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// Its address.
    pub addr: SocketAddr,
    /// The service.
    pub svc: Arc<Service>,
    /// Sends it a shutdown signal.
    pub signal: mpsc::UnboundedSender<()>,
    /// Ends with its outcome.
    pub task: tokio::task::JoinHandle<std::io::Result<Stopped>>,
    scratch: PathBuf,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.task.abort();
        let _ = std::fs::remove_dir_all(&self.scratch);
    }
}

/// Starts a service with `limits`, `workers` workers and a grace period of `grace`.
pub async fn start(limits: Limits, workers: usize, grace: Duration) -> Running {
    let scratch = std::env::temp_dir().join(format!(
        "madiff-serve-test-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, std::sync::atomic::Ordering::SeqCst)
    ));
    let max_hands = limits.max_hands;
    let svc = Service::new(ServeConfig {
        shared: shared(max_hands),
        checkpoint: PathBuf::from("tiny"),
        limits,
        workers,
        worker_threads: 1,
        scratch: scratch.clone(),
    })
    .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (signal, rx) = mpsc::unbounded_channel();
    let task = tokio::spawn(madiff_serve::serve(svc.clone(), listener, rx, grace));
    Running { url: format!("http://{addr}"), addr, svc, signal, task, scratch }
}

static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Frames of a textured scene panning one pixel per frame, as PNGs.
pub fn panning(n: usize, (w, h): (u32, u32)) -> Vec<Vec<u8>> {
    let mut state = 12345u32;
    let scene = image::RgbImage::from_fn(w + n as u32, h, |x, y| {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        let v = ((x / 3 + y / 3) % 2) as u8 * 120 + (state >> 25) as u8;
        image::Rgb([v, v / 2 + 40, 255 - v])
    });
    (0..n)
        .map(|i| {
            let f = image::imageops::crop_imm(&scene, i as u32, 0, w, h).to_image();
            madiff_serve::client::encode_image(&f, madiff_serve::client::Encoding::Png).unwrap()
        })
        .collect()
}

/// One hand at frame `i`.
pub fn hand(i: usize) -> Vec<ClientHand> {
    vec![ClientHand { id: 1, position: [10.0 + i as f32, 20.0], side: None, bbox: None }]
}

/// A frame message with the client's hands.
pub fn frame(no: u64, hands: Vec<ClientHand>, image: &[u8]) -> Vec<u8> {
    encode_frame(&FrameHeader { frame: no, timestamp: 0.0, hands: Some(hands), features: None }, image)
}

/// Opens a stream with `opts`; returns its id.
pub async fn create(url: &str, opts: &StreamOptions) -> Result<String, String> {
    let c = madiff_serve::client::ServiceClient::new(url);
    c.create_stream(opts).await.map(|s| s.id).map_err(|e| e.to_string())
}

/// The value of the metric line starting with `name`.
pub async fn metric(url: &str, name: &str) -> f64 {
    let c = madiff_serve::client::ServiceClient::new(url);
    let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
    let text = String::from_utf8(body).unwrap();
    text.lines()
        .find(|l| l.starts_with(name))
        .map(|l| l.rsplit(' ').next().unwrap().parse().unwrap())
        .unwrap_or(0.0)
}

/// Waits (at most `limit`) until the metric `name` equals `want` (a gauge may have to fall to
/// it, a counter to rise); returns its last value.
pub async fn wait_metric(url: &str, name: &str, want: f64, limit: Duration) -> f64 {
    let t = Instant::now();
    loop {
        let v = metric(url, name).await;
        if v == want || t.elapsed() > limit {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Sends a raw HTTP/1.1 request and reads the whole answer (the connection closes after it).
pub async fn raw_http(addr: SocketAddr, request: &[u8]) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(request).await.unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out).await;
    String::from_utf8_lossy(&out).into_owned()
}

/// The request that upgrades stream `id`'s socket.
pub fn upgrade_request(id: &str) -> String {
    format!(
        "GET /v1/streams/{id}/ws HTTP/1.1\r\nHost: localhost\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\
         Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
    )
}

/// The reason of the `end` message among `msgs`.
pub fn end_reason(msgs: &[ServerMessage]) -> Option<String> {
    msgs.iter().find_map(|m| match m {
        ServerMessage::End { reason, .. } => Some(reason.clone()),
        _ => None,
    })
}
