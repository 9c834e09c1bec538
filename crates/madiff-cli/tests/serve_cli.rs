//! `madiff serve` as a user runs it, driven by `madiff_serve::client` (the reference client)
//! and raw WebSocket and HTTP requests, on a tiny trained run (a window of 7 waypoints) with
//! synthetic frames.

mod common;

use common::*;
use futures_util::{SinkExt, StreamExt};
use madiff_serve::client::{EncodedVideo, ServiceClient, StreamReport};
use madiff_serve::load::frames_accounted;
use madiff_serve::predict::encode_base64;
use madiff_serve::protocol::{
    encode_frame, encode_frame_with_features, ClientHand, FrameHeader, ServerMessage, StreamOptions,
};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// A running `madiff serve` on a free port; killed on drop.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(run_dir: &Path, extra: &[&str]) -> Self {
        let mut child = madiff()
            .args(["serve", "--checkpoint"])
            .arg(run_dir)
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let url = loop {
            let line = lines.next().expect("madiff serve ended before listening").unwrap();
            if let Some(rest) = line.split(" on ").nth(1).filter(|_| line.contains("http://")) {
                break rest.split_whitespace().next().unwrap().to_string();
            }
        };
        // Keep reading its log so that it never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Self { child, url }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The hand of stream `s` at frame `i`.
fn hand(s: usize, i: usize) -> Vec<ClientHand> {
    vec![ClientHand {
        id: 1,
        position: [10.0 + 4.0 * s as f32 + i as f32, 20.0 + s as f32],
        side: None,
        bbox: None,
    }]
}

fn opts(samples: usize, every: usize) -> StreamOptions {
    StreamOptions { samples, every, ..Default::default() }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap()
}

fn json(bytes: &[u8]) -> serde_json::Value {
    serde_json::from_slice(bytes).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(bytes)))
}

/// Sends `messages` on a fresh stream's socket (then the end of the stream, with `end`) and
/// returns every answer until the stream ends.
async fn raw_stream(url: &str, messages: Vec<Message>, end: bool) -> Vec<ServerMessage> {
    let c = ServiceClient::new(url);
    let created = c.create_stream(&opts(2, 1)).await.unwrap();
    let ws = format!("{}{}", url.replacen("http", "ws", 1), created.ws);
    let (socket, _) = tokio_tungstenite::connect_async(&ws).await.unwrap();
    let (mut sink, mut source) = socket.split();
    for m in messages {
        if sink.send(m).await.is_err() {
            break;
        }
        // One at a time, so that no frame is dropped for arriving early.
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    if end {
        let _ = sink.send(Message::Text(r#"{"type":"end"}"#.into())).await;
    }
    let mut out = Vec::new();
    while let Some(Ok(m)) = source.next().await {
        if let Message::Text(t) = m {
            let m: ServerMessage = serde_json::from_str(&t).unwrap();
            let end = matches!(m, ServerMessage::End { .. });
            out.push(m);
            if end {
                break;
            }
        }
    }
    out
}

fn frame(no: u64, hands: Option<Vec<ClientHand>>, image: &[u8]) -> Message {
    Message::Binary(
        encode_frame(&FrameHeader { frame: no, timestamp: 0.0, hands, features: None }, image).into(),
    )
}

/// The value of the metric line starting with `name` in a Prometheus text page.
fn metric(text: &str, name: &str) -> f64 {
    let line = text.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("{name} in {text}"));
    line.rsplit(' ').next().unwrap().parse().unwrap()
}

fn errors(msgs: &[ServerMessage]) -> Vec<(Option<u64>, String, String)> {
    msgs.iter()
        .filter_map(|m| match m {
            ServerMessage::Error { frame, field, message } => Some((*frame, field.clone(), message.clone())),
            _ => None,
        })
        .collect()
}

fn check_forecasts(r: &StreamReport, s: usize, samples: usize, keyframes: usize) {
    assert!(frames_accounted(r), "stream {s}: {r:?}");
    assert!(r.errors.is_empty(), "stream {s}: {:?}", r.errors);
    assert_eq!(r.forecasts.len(), keyframes, "stream {s}");
    for f in &r.forecasts {
        assert_eq!(f.hands.len(), 1, "stream {s} frame {}", f.frame);
        let h = &f.hands[0];
        assert_eq!(h.samples.len(), samples);
        assert_eq!((h.past.len(), h.observed_frames.last().copied()), (7, Some(f.frame as usize)));
        // The last observed waypoint is this stream's own hand at the keyframe (no mixing).
        let want = hand(s, f.frame as usize)[0].position;
        let got = h.past[6];
        assert!(
            (got[0] - want[0]).abs() < 1e-3 && (got[1] - want[1]).abs() < 1e-3,
            "stream {s}: {got:?} vs {want:?}"
        );
        assert!(h.samples.iter().flatten().flatten().all(|v| v.is_finite()));
        assert_eq!(h.hotspot.len(), 32);
        assert!(
            f.latency.stages.total_ms >= f.latency.stages.forecast_ms && f.latency.stages.forecast_ms > 0.0
        );
    }
}

#[test]
fn a_stream_forecasts_its_keyframes_and_bad_input_harms_no_other_stream() {
    let dir = scratch("stream");
    let run_dir = tiny_run(&dir, CONFIG);
    let server = Server::start(&run_dir, &["--max-message-bytes", "300000", "--max-streams", "4"]);
    let url = server.url.clone();
    let video = panning(20, (96, 54));
    let good_png = video.frames[0].clone();
    let rt = runtime();
    rt.block_on(async {
        let c = ServiceClient::new(&url);
        // A well-behaved stream beside a stream of bad input.
        let good = {
            let (c, v) = (c.clone(), video.clone());
            tokio::spawn(async move {
                let hands = |i: usize| hand(0, i);
                c.stream(&opts(3, 2), &v, 15.0, Some(&hands), &mut |_| {}).await.unwrap()
            })
        };
        let mut gif = b"GIF89a".to_vec();
        gif.extend_from_slice(&[0; 32]);
        let mut cut = good_png.clone();
        cut.truncate(cut.len() / 3);
        let small = panning(1, (48, 27)).frames.remove(0);
        let mut bad_header = vec![5, 0, 0, 0];
        bad_header.extend_from_slice(b"{\"frame\": \"one\"}");
        let msgs = vec![
            Message::Binary(b"xy".to_vec().into()),
            Message::Binary(vec![255, 255, 0, 0, 1, 2].into()),
            Message::Binary(bad_header.into()),
            frame(0, None, &gif),
            frame(1, None, &cut),
            frame(2, Some(hand(9, 0)), &good_png),
            frame(2, Some(hand(9, 1)), &good_png),
            frame(3, Some(hand(9, 1)), &small),
            frame(
                4,
                Some(vec![ClientHand { id: 1, position: [1.0, 2.0], side: Some("up".into()), bbox: None }]),
                &good_png,
            ),
            Message::Text(r#"{"type":"pause"}"#.into()),
            Message::Binary(vec![0u8; 400_000].into()),
        ];
        // The oversized message ends the stream (the service stops reading its socket).
        let answers = raw_stream(&url, msgs, false).await;
        let errs = errors(&answers);
        let fields: Vec<&str> = errs.iter().map(|e| e.1.as_str()).collect();
        assert_eq!(
            fields,
            ["header", "header", "header", "image", "image", "frame", "image", "hands", "control", "message"],
            "{errs:#?}"
        );
        assert!(errs[3].2.contains("not accepted"), "{errs:?}");
        assert!(errs[5].2.contains("must increase"), "{errs:?}");
        assert!(errs[6].2.contains("stream of 96×54"), "{errs:?}");
        assert!(errs[9].2.contains("300000"), "{errs:?}");
        let observed: Vec<u64> = answers
            .iter()
            .filter_map(|m| match m {
                ServerMessage::Observed { frame, .. } => Some(*frame),
                _ => None,
            })
            .collect();
        assert_eq!(observed, [2]);
        assert!(matches!(answers.last(), Some(ServerMessage::End { processed: 1, .. })), "{answers:?}");

        // The good stream got every keyframe (frames 6, 8, …, 18) untouched.
        let good = good.await.unwrap();
        check_forecasts(&good, 0, 3, 7);

        // HTTP errors are JSON naming the field.
        let (st, body) = c.request("POST", "/v1/streams", Some(br#"{"sample": 3}"#)).await.unwrap();
        assert_eq!(
            (st, json(&body)["field"].as_str()),
            (400, Some("sample")),
            "{}",
            String::from_utf8_lossy(&body)
        );
        let (st, body) = c.request("POST", "/v1/streams", Some(b"{not json")).await.unwrap();
        assert_eq!(st, 400, "{}", String::from_utf8_lossy(&body));
        let (st, body) = c.request("POST", "/v1/streams", Some(br#"{"samples": 0}"#)).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (400, Some("options")));
        let (st, body) = c.request("POST", "/v1/streams", Some(br#"{"samples": 100000}"#)).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (400, Some("samples")));
        let (st, body) = c.request("DELETE", "/v1/streams/nope", None).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (404, Some("id")));
        let (st, body) = c.request("GET", "/v1/streams/nope/ws", None).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (404, Some("id")));
        let (st, _) = c.request("GET", "/no/such/route", None).await.unwrap();
        assert_eq!(st, 404);
        let unknown = format!("{}/v1/streams/s999/ws", url.replacen("http", "ws", 1));
        assert!(tokio_tungstenite::connect_async(&unknown).await.is_err());

        // The stream limit, then deleting streams frees their slots.
        let mut ids = Vec::new();
        for _ in 0..4 {
            ids.push(c.create_stream(&opts(1, 1)).await.unwrap().id);
        }
        let (st, body) = c.request("POST", "/v1/streams", None).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (503, Some("streams")));
        for id in &ids {
            let (st, _) = c.request("DELETE", &format!("/v1/streams/{id}"), None).await.unwrap();
            assert_eq!(st, 204);
        }
        assert!(c.create_stream(&opts(1, 1)).await.is_ok());

        // One clip in one request: its frames as base64 PNGs with the client's hand positions.
        let frames: Vec<serde_json::Value> = video.frames[..8]
            .iter()
            .enumerate()
            .map(|(i, f)| serde_json::json!({"image": encode_base64(f), "hands": hand(0, i)}))
            .collect();
        let req = serde_json::json!({"options": {"samples": 2}, "frames": frames});
        let (st, body) =
            c.request("POST", "/v1/predict", Some(&serde_json::to_vec(&req).unwrap())).await.unwrap();
        assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
        let answer = json(&body);
        assert_eq!(answer["hands"][0]["samples"].as_array().map(Vec::len), Some(2));
        assert_eq!(answer["hands"][0]["past"].as_array().map(Vec::len), Some(7));
        let bad = serde_json::json!({"frames": [{"image": "@@@"}]});
        let (st, body) =
            c.request("POST", "/v1/predict", Some(&serde_json::to_vec(&bad).unwrap())).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (422, Some("frames[0].image")));
        let clip = serde_json::json!({"clip": {"frame_size": [96, 54], "waypoints": vec![[1.0, 2.0]; 7]}});
        let (st, body) =
            c.request("POST", "/v1/predict", Some(&serde_json::to_vec(&clip).unwrap())).await.unwrap();
        // The run's features read frames, so a clip without them is refused.
        assert_eq!(
            (st, json(&body)["field"].as_str()),
            (422, Some("clip")),
            "{}",
            String::from_utf8_lossy(&body)
        );

        // A body over the size limit is refused with a JSON error too.
        let (st, body) = c.request("POST", "/v1/predict", Some(&vec![b' '; 400_000])).await.unwrap();
        assert_eq!(
            (st, json(&body)["field"].as_str()),
            (413, Some("body")),
            "{}",
            String::from_utf8_lossy(&body)
        );

        // Health and metrics.
        let (st, body) = c.request("GET", "/healthz", None).await.unwrap();
        assert_eq!((st, json(&body)["status"].as_str()), (200, Some("ok")));
        let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
        let text = String::from_utf8(body).unwrap();
        let value = |name: &str| metric(&text, name);
        assert!(value("madiff_forecasts_total ") >= 8.0, "{text}");
        assert!(value("madiff_frames_rejected_total ") >= 9.0, "{text}");
        assert!(value("madiff_frames_processed_total ") >= 21.0, "{text}");
        assert!(text.contains("madiff_requests_total{route=\"/v1/streams\",status=\"400\"} 4"), "{text}");
        assert!(text.contains("madiff_keyframe_stage_seconds_count{stage=\"forecast\"}"), "{text}");
    });
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_stream_loses_or_mixes_frames_under_load_and_limits_are_enforced() {
    let dir = scratch("load");
    let run_dir = tiny_run(&dir, CONFIG);
    // One worker and one waiting frame per stream: frames sent as fast as possible get dropped.
    let server = Server::start(&run_dir, &["--workers", "1", "--queue-depth", "1"]);
    let video = panning(24, (96, 54));
    let rt = runtime();
    let reports: Vec<StreamReport> = rt.block_on(async {
        let c = ServiceClient::new(&server.url);
        let tasks: Vec<_> = (0..6)
            .map(|s| {
                let (c, v) = (c.clone(), video.clone());
                tokio::spawn(async move {
                    let hands = move |i: usize| hand(s, i);
                    c.stream(&opts(2, 1), &v, 0.0, Some(&hands), &mut |_| {}).await.unwrap()
                })
            })
            .collect();
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.unwrap());
        }
        out
    });
    let mut dropped = 0;
    for (s, r) in reports.iter().enumerate() {
        assert!(frames_accounted(r), "stream {s}: {r:?}");
        assert_eq!(r.sent, 24);
        // Every forecast is this stream's own, at a processed frame.
        for f in &r.forecasts {
            assert!(r.observed.contains(&f.frame));
            let want = hand(s, f.frame as usize)[0].position;
            assert!((f.hands[0].past[6][0] - want[0]).abs() < 1e-3, "stream {s} frame {}", f.frame);
            // Waypoints are the stream's processed frames (some were dropped).
            assert!(f.hands[0].observed_frames.iter().all(|o| r.observed.contains(&(*o as u64))));
        }
        dropped += r.dropped.len();
    }
    assert!(dropped > 0, "nothing was dropped: the test did not load the service");
    drop(server);

    // Per-stream frame rate and global request rate.
    let server = Server::start(&run_dir, &["--stream-fps", "5", "--global-rps", "4"]);
    rt.block_on(async {
        let c = ServiceClient::new(&server.url);
        let hands = |i: usize| hand(0, i);
        let r = c.stream(&opts(1, 1), &panning(12, (96, 54)), 0.0, Some(&hands), &mut |_| {}).await.unwrap();
        assert!(frames_accounted(&r));
        let rate: Vec<_> = errors(&r.errors).into_iter().filter(|e| e.1 == "rate").collect();
        assert!(rate.len() >= 5, "{:?}", r.errors);
        let mut statuses = Vec::new();
        for _ in 0..8 {
            statuses.push(c.request("POST", "/v1/streams", None).await.unwrap().0);
        }
        assert!(statuses.contains(&429), "{statuses:?}");
        let (st, body) = c.request("GET", "/healthz", None).await.unwrap();
        assert_eq!(st, 200, "health is not rate-limited: {}", String::from_utf8_lossy(&body));
    });
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A client that sends frames but never reads its socket stalls neither the service nor other
/// streams: once its socket and reply buffer are full, its frames are still processed and the
/// answers it does not take are dropped and counted, and another stream meanwhile gets every
/// forecast.
#[test]
fn a_client_that_never_reads_stalls_no_other_stream() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let dir = scratch("slow");
    let run_dir = tiny_run(&dir, CONFIG);
    // Its pings and sends would end the stream of a client that never reads (see the in-process
    // tests of madiff-serve); here they are set long so that it stays for the whole test.
    let server = Server::start(
        &run_dir,
        &[
            "--stream-fps",
            "100000",
            "--ping-interval",
            "600",
            "--pong-timeout",
            "600",
            "--send-timeout",
            "600",
        ],
    );
    let video = panning(24, (96, 54));
    let rt = runtime();
    rt.block_on(async {
        let c = ServiceClient::new(&server.url);
        let metrics = || async {
            let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
            let text = String::from_utf8(body).unwrap();
            let value = |name: &str| metric(&text, name);
            let v = (
                value("madiff_frames_processed_total "),
                value("madiff_frames_dropped_total "),
                value("madiff_replies_dropped_total "),
            );
            (v, text)
        };
        // The slow client: a small receive buffer, large answers (64 samples), frames sent
        // until told to stop, nothing read.
        let created = c.create_stream(&opts(64, 1)).await.unwrap();
        let ws = format!("{}{}", server.url.replacen("http", "ws", 1), created.ws);
        let tcp = tokio::net::TcpSocket::new_v4().unwrap();
        tcp.set_recv_buffer_size(4096).unwrap();
        let tcp = tcp.connect(server.url.trim_start_matches("http://").parse().unwrap()).await.unwrap();
        let (slow, _) = tokio_tungstenite::client_async(&ws, tcp).await.unwrap();
        let (mut slow_sink, slow_source) = slow.split();
        let stop = Arc::new(AtomicBool::new(false));
        let frames = video.clone();
        let stop_sending = stop.clone();
        let slow_sender = tokio::spawn(async move {
            let mut sent = 0u64;
            while !stop_sending.load(Ordering::SeqCst) && sent < 20_000 {
                let image = &frames.frames[sent as usize % frames.frames.len()];
                slow_sink.send(frame(sent, Some(hand(7, sent as usize)), image)).await.unwrap();
                sent += 1;
                // Paced so that most of its frames are processed and answered, not dropped.
                tokio::time::sleep(Duration::from_millis(3)).await;
            }
            (sent, slow_sink)
        });
        // Wait until the slow client's answers overflow.
        let deadline = Instant::now() + Duration::from_secs(90);
        let processed_at_overflow = loop {
            let ((processed, _, replies_dropped), text) = metrics().await;
            if replies_dropped > 0.0 {
                break processed;
            }
            assert!(
                Instant::now() < deadline,
                "no answer was dropped for the client that does not read: {text}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        // Now another stream sends its frames at 20 per second and gets every forecast.
        let hands = |i: usize| hand(0, i);
        let fast = tokio::time::timeout(
            Duration::from_secs(60),
            c.stream(&opts(2, 1), &video, 20.0, Some(&hands), &mut |_| {}),
        )
        .await
        .expect("the other stream stalled")
        .unwrap();
        check_forecasts(&fast, 0, 2, 24 - 6);
        stop.store(true, Ordering::SeqCst);
        let (sent, slow_sink) = slow_sender.await.unwrap();
        // Every frame of both streams is processed or dropped, and the slow stream's frames kept
        // being processed after its answers began to be dropped.
        let deadline = Instant::now() + Duration::from_secs(60);
        let ((processed, dropped, _), text) = loop {
            let (v, text) = metrics().await;
            if v.0 + v.1 >= (sent + 24) as f64 || Instant::now() > deadline {
                break (v, text);
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert_eq!(processed + dropped, (sent + 24) as f64, "{text}");
        assert!(processed >= processed_at_overflow + 24.0 + 20.0, "{processed_at_overflow} then {text}");
        drop((slow_sink, slow_source));
    });
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run trained on precomputed maps (`features.source = "npy"`) is served with the client's
/// maps: zero maps give the forecasts of the same weights without visual input (`none`, whose
/// maps are zeros), other maps change them, and frames without a map, or with a map of the
/// wrong shape or with a NaN, are refused, naming `features`, without harming the stream.
#[test]
fn client_maps_feed_a_run_on_precomputed_maps() {
    let dir = scratch("maps");
    let none =
        CONFIG.replace("source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1", "source = \"none\"");
    let run_dir = tiny_run(&dir, &none);
    // The same weights as a run on precomputed maps.
    let npy_ck = dir.join("npy.safetensors");
    as_npy_run(&run_dir.join("best.safetensors"), &npy_ck);
    let plain = Server::start(&run_dir, &[]);
    // Room for every frame of a stream, so that no frame is dropped while a busy machine runs
    // the first ones: every frame here must be taken with its map.
    let maps_server = Server::start(&npy_ck, &["--queue-depth", "16"]);
    let video = panning(12, (96, 54));
    let zeros = EncodedVideo { maps: vec![vec![0.0; 12 * 84]; 12], ..video.clone() };
    let mut state = 7u32;
    let noisy = EncodedVideo {
        maps: (0..12)
            .map(|_| {
                (0..12 * 84)
                    .map(|_| {
                        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                        (state >> 8) as f32 / (1u32 << 24) as f32 * 4.0 - 2.0
                    })
                    .collect()
            })
            .collect(),
        ..video.clone()
    };
    let rt = runtime();
    rt.block_on(async {
        let hands = |i: usize| hand(0, i);
        let o = opts(3, 1);
        let want =
            ServiceClient::new(&plain.url).stream(&o, &video, 20.0, Some(&hands), &mut |_| {}).await.unwrap();
        let c = ServiceClient::new(&maps_server.url);
        let got = c.stream(&o, &zeros, 20.0, Some(&hands), &mut |_| {}).await.unwrap();
        let other = c.stream(&o, &noisy, 20.0, Some(&hands), &mut |_| {}).await.unwrap();
        for r in [&want, &got, &other] {
            check_forecasts(r, 0, 3, 12 - 6);
        }
        let (mut same, mut moved) = (0f32, 0f32);
        for ((w, g), n) in want.forecasts.iter().zip(&got.forecasts).zip(&other.forecasts) {
            let pts = |f: &madiff_serve::protocol::Forecast| -> Vec<f32> {
                f.hands[0].samples.iter().flatten().flat_map(|p| [p[0], p[1]]).collect()
            };
            for ((a, b), c) in pts(w).iter().zip(pts(g)).zip(pts(n)) {
                same = same.max((a - b).abs());
                moved = moved.max((a - c).abs());
            }
        }
        assert_eq!(same, 0.0, "zero maps against no visual input: bit for bit");
        assert!(moved > 1e-2, "the maps do not reach the model: {moved} px");

        // Bad maps: each refused with its field, and the stream still forecasts.
        let image = &video.frames[0];
        let with_map = |no: u64, shape: [usize; 3], map: &[f32]| {
            let h = FrameHeader {
                frame: no,
                timestamp: 0.0,
                hands: Some(hand(0, no as usize)),
                features: Some(shape),
            };
            Message::Binary(encode_frame_with_features(&h, map, image).into())
        };
        let good = vec![0.5f32; 12 * 84];
        let mut nan = good.clone();
        nan[3] = f32::NAN;
        let mut msgs = vec![
            frame(0, Some(hand(0, 0)), image),
            with_map(1, [3, 7, 12], &good[..3 * 84]),
            with_map(2, [12, 7, 12], &nan),
        ];
        msgs.extend((3..12).map(|i| with_map(i, [12, 7, 12], &good)));
        let answers = raw_stream(&maps_server.url, msgs, true).await;
        let errs = errors(&answers);
        assert_eq!(errs.len(), 3, "{errs:?}");
        assert!(errs[0].1 == "features" && errs[0].2.contains("[12, 7, 12]"), "{errs:?}");
        assert!(errs[1].1 == "features" && errs[1].2.contains("3 channels"), "{errs:?}");
        assert!(errs[2].1 == "features" && errs[2].2.contains("not finite"), "{errs:?}");
        let forecasts = answers.iter().filter(|m| matches!(m, ServerMessage::Forecast(_))).count();
        assert_eq!(forecasts, 3, "frames 3..12 with maps: keyframes 8..12");
        // One request to POST /v1/predict, each frame with its map in base64.
        let b64 = |m: &[f32]| encode_base64(&m.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
        let frames: Vec<serde_json::Value> = (0..8)
            .map(|i| serde_json::json!({"image": encode_base64(&video.frames[i]), "hands": hand(0, i), "features": b64(&noisy.maps[i])}))
            .collect();
        let req = serde_json::json!({"options": {"samples": 2}, "frames": frames});
        let (st, body) = c.request("POST", "/v1/predict", Some(&serde_json::to_vec(&req).unwrap())).await.unwrap();
        assert_eq!(st, 200, "{}", String::from_utf8_lossy(&body));
        assert_eq!(json(&body)["hands"][0]["samples"].as_array().map(Vec::len), Some(2));
        let mut frames = frames;
        frames[2]["features"] = serde_json::json!(b64(&[1.0; 5]));
        let req = serde_json::json!({"options": {"samples": 2}, "frames": frames});
        let (st, body) = c.request("POST", "/v1/predict", Some(&serde_json::to_vec(&req).unwrap())).await.unwrap();
        assert_eq!((st, json(&body)["field"].as_str()), (422, Some("frames[2].features")), "{}", String::from_utf8_lossy(&body));
        // A map sent to a run that computes its features itself.
        let answers = raw_stream(&plain.url, vec![with_map(0, [12, 7, 12], &good)], true).await;
        let errs = errors(&answers);
        assert!(errs.len() == 1 && errs[0].1 == "features" && errs[0].2.contains("send no map"), "{errs:?}");
    });

    // `madiff client --maps`: a folder of frames and a (F, C, 7, 12) file of their maps.
    let frames_dir = dir.join("frames");
    std::fs::create_dir_all(&frames_dir).unwrap();
    for (i, f) in video.frames.iter().enumerate() {
        std::fs::write(frames_dir.join(format!("{i:04}.png")), f).unwrap();
    }
    let maps_file = dir.join("maps.npy");
    let values: Vec<f32> = noisy.maps.iter().flatten().copied().collect();
    let arr = madiff_data::npy::NdArray::from_f32(vec![12, 12, 7, 12], values).unwrap();
    madiff_data::npy::write(&maps_file, &arr).unwrap();
    let answers = dir.join("answers.jsonl");
    // The frames' hands as `madiff hands` writes them, so that no hand tracker is needed.
    let hands_file = dir.join("hands.json");
    let records: Vec<serde_json::Value> = (0..12)
        .map(|i| {
            let [x, y] = hand(0, i)[0].position;
            serde_json::json!({"frame": i, "hands": [{"id": 1, "handedness": "right", "handedness_score": 1.0,
                "score": 1.0, "palm_score": null, "box": [x - 5.0, y - 3.0, x + 5.0, y + 3.0],
                "box_centre": [x, y], "centroid": [x, y], "landmarks": []}]})
        })
        .collect();
    let file = serde_json::json!({"source": "frames", "frame_size": [96, 54], "frames": records});
    std::fs::write(&hands_file, serde_json::to_vec(&file).unwrap()).unwrap();
    let client = |maps: &Path| {
        madiff()
            .args([
                "client",
                "--server",
                &maps_server.url,
                "--png",
                "--every",
                "1",
                "--samples",
                "2",
                "--fps",
                "20",
            ])
            .arg(&frames_dir)
            .arg("--maps")
            .arg(maps)
            .arg("--hands")
            .arg(&hands_file)
            .arg("--out")
            .arg(&answers)
            .output()
            .unwrap()
    };
    let out = client(&maps_file);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&answers).unwrap();
    // Every frame is taken with its map (a frame without one would be refused) and its hand, and
    // every keyframe from the first full window on is forecast.
    assert_eq!(text.lines().filter(|l| l.contains("\"type\":\"observed\"")).count(), 12, "{text}");
    assert_eq!(text.lines().filter(|l| l.contains("\"type\":\"forecast\"")).count(), 12 - 6, "{text}");
    assert!(!text.contains("\"type\":\"error\""), "{text}");
    // Maps of the wrong layout: refused, naming the file, before anything is sent.
    let bad = dir.join("bad.npy");
    madiff_data::npy::write(
        &bad,
        &madiff_data::npy::NdArray::from_f32(vec![12, 84], vec![0.0; 12 * 84]).unwrap(),
    )
    .unwrap();
    let out = client(&bad);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("bad.npy") && e.contains("(F, C, 7, 12)"), "{e}");
    drop((plain, maps_server));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--bf16`: on a CPU with AMX the forecasts stay within bf16 rounding of the f32 service's;
/// elsewhere the service refuses to start, saying what it needs.
#[test]
fn bf16_forecasts_stay_close_to_f32_or_the_flag_is_refused() {
    let dir = scratch("bf16");
    let run_dir = tiny_run(&dir, CONFIG);
    if !madiff_model::ops::bf16_available() {
        let out = madiff()
            .args(["serve", "--bf16", "--listen", "127.0.0.1:0", "--checkpoint"])
            .arg(&run_dir)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && e.contains("--bf16 needs a CPU with AMX"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    let (f32_server, bf16_server) = (Server::start(&run_dir, &[]), Server::start(&run_dir, &["--bf16"]));
    let video = panning(12, (96, 54));
    let rt = runtime();
    let (want, got) = rt.block_on(async {
        let hands = |i: usize| hand(0, i);
        let run = |url: String| {
            let v = video.clone();
            async move {
                ServiceClient::new(&url)
                    .stream(&opts(3, 1), &v, 20.0, Some(&hands), &mut |_| {})
                    .await
                    .unwrap()
            }
        };
        (run(f32_server.url.clone()).await, run(bf16_server.url.clone()).await)
    });
    check_forecasts(&want, 0, 3, 6);
    check_forecasts(&got, 0, 3, 6);
    let (mut worst, mut spread) = (0f32, 0f32);
    for (w, g) in want.forecasts.iter().zip(&got.forecasts) {
        for (ws, gs) in w.hands[0].samples.iter().zip(&g.hands[0].samples) {
            for (p, q) in ws.iter().zip(gs) {
                worst = worst.max((p[0] - q[0]).abs().max((p[1] - q[1]).abs()));
            }
        }
        let s = &w.hands[0].samples;
        spread = spread.max((s[0].last().unwrap()[0] - s[1].last().unwrap()[0]).abs());
    }
    assert!(worst > 0.0, "bf16 gave the f32 forecasts bit for bit: the flag did nothing");
    assert!(
        worst < 0.01 * spread.max(1.0),
        "bf16 moved a waypoint by {worst} px (samples spread {spread} px)"
    );
    drop((f32_server, bf16_server));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_lets_open_streams_finish_and_stops_the_service() {
    let dir = scratch("sigterm");
    let run_dir = tiny_run(&dir, CONFIG);
    let mut server = Server::start(&run_dir, &[]);
    let video = panning(60, (96, 54));
    let pid = server.child.id();
    let rt = runtime();
    let report = rt.block_on(async {
        let c = ServiceClient::new(&server.url);
        let hands = |i: usize| hand(0, i);
        let mut signalled = false;
        c.stream(&opts(2, 2), &video, 20.0, Some(&hands), &mut |m| {
            if matches!(m, ServerMessage::Forecast(_)) && !signalled {
                signalled = true;
                let st = Command::new("kill").args(["-TERM", &pid.to_string()]).status().unwrap();
                assert!(st.success());
            }
        })
        .await
        .unwrap()
    });
    assert!(
        matches!(&report.end, Some(ServerMessage::End { reason, .. }) if reason == "shutdown"),
        "{:?}",
        report.end
    );
    assert!(!report.forecasts.is_empty());
    assert!(report.observed.len() < 60, "the stream was cut short");
    assert!(report.observed.windows(2).all(|w| w[0] < w[1]));
    let t = Instant::now();
    let status = loop {
        if let Some(s) = server.child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "madiff serve did not stop");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The last `frames` frames of tree.avi (a hand reaching into a tree, 320×240 at 15 frames per
/// second) as `name`.
fn tree_clip(dir: &Path, name: &str, frames: usize, codec: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let first = 449 - frames;
    let st = Command::new(asset("ffmpeg/ffmpeg"))
        .args(["-v", "error", "-y", "-i"])
        .arg(asset("opencv-doc/tree.avi"))
        .args(["-vf", &format!("fps=15,select=gte(n\\,{first}),setpts=PTS-STARTPTS")])
        .args(codec)
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    out
}

/// The run a heavy test serves: `MADIFF_SERVE_CHECKPOINT` (e.g. the demo's) or a tiny trained one.
fn served_run(dir: &Path) -> PathBuf {
    match std::env::var_os("MADIFF_SERVE_CHECKPOINT") {
        Some(p) => PathBuf::from(p),
        None => tiny_run(dir, CONFIG),
    }
}

/// The service's forecasts on a video's frames (sent losslessly, one at a time, with its own
/// hand tracker) are those of `madiff predict --video` on the same video, with the service's
/// tracking and egomotion set as predict's (palm search on every frame, SIFT on the upsampled
/// frame).
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_service_forecasts_what_predict_video_forecasts() {
    let dir = scratch("same");
    let run_dir = served_run(&dir);
    let video = tree_clip(&dir, "clip.mp4", 70, &["-pix_fmt", "yuv420p"]);
    let out = dir.join("predict");
    run(madiff()
        .args(["predict", "--samples", "3", "--every", "5", "--seed", "4", "--checkpoint"])
        .arg(&run_dir)
        .arg("--video")
        .arg(&video)
        .arg("--out")
        .arg(&out));
    let want = json(&std::fs::read(out.join("predictions.json")).unwrap());
    let want = want["keyframes"].as_array().unwrap().clone();
    assert!(!want.is_empty());

    let server = Server::start(&run_dir, &["--egomotion-upsample", "--palm-every", "1"]);
    let frames =
        madiff_serve::client::encode_video(&video, None, madiff_serve::client::Encoding::Png, None).unwrap();
    let opts = StreamOptions { samples: 3, every: 5, seed: 4, ..Default::default() };
    let report = runtime().block_on(async {
        ServiceClient::new(&server.url).stream(&opts, &frames, 8.0, None, &mut |_| {}).await.unwrap()
    });
    assert!(frames_accounted(&report) && report.dropped.is_empty(), "{report:?}");
    let got: Vec<_> = report.forecasts.iter().filter(|f| !f.hands.is_empty()).collect();
    assert_eq!(got.len(), want.len(), "keyframes with a forecast");
    let mut worst = 0f64;
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g.frame, w["frame"].as_u64().unwrap());
        let wh = w["hands"].as_array().unwrap();
        assert_eq!(g.hands.len(), wh.len(), "frame {}", g.frame);
        for (gh, wh) in g.hands.iter().zip(wh) {
            assert_eq!(gh.hand_id as u64, wh["hand_id"].as_u64().unwrap());
            let ws = wh["samples"].as_array().unwrap();
            for (gs, ws) in gh.samples.iter().zip(ws) {
                for (p, q) in gs.iter().zip(ws.as_array().unwrap()) {
                    for c in 0..2 {
                        worst = worst.max((p[c] as f64 - q[c].as_f64().unwrap()).abs());
                    }
                }
            }
        }
    }
    assert!(worst < 1e-3, "largest difference {worst} px");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// chromedriver and the browser it started (found by its profile folder), stopped on drop,
/// whether the test passes or not.
struct Driver {
    child: Child,
    profile: PathBuf,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = Command::new("pkill").arg("-f").arg(self.profile.display().to_string()).status();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The live page in headless Chromium: it loads, streams a short clip picked in its file input,
/// and draws the forecasts over the video. Writes the screenshot to
/// `target/serve-page.png`.
#[test]
#[ignore = "needs scripts/setup-assets.sh and Debian's chromium and chromium-driver"]
fn the_live_page_streams_a_clip_and_draws_forecasts() {
    let dir = scratch("page");
    let run_dir = served_run(&dir);
    let video = tree_clip(&dir, "clip.webm", 90, &["-c:v", "libvpx", "-b:v", "2M"]);
    let server = Server::start(&run_dir, &[]);
    let port = free_port();
    let profile = dir.join("chromium-profile");
    let _driver = Driver {
        child: Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver (Debian's chromium-driver) is not installed"),
        profile: profile.clone(),
    };
    let shot = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/serve-page.png"));
    let result = runtime().block_on(async {
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({
                "binary": "/usr/bin/chromium",
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--disable-dev-shm-usage", "--window-size=1000,760",
                    format!("--user-data-dir={}", profile.display())],
            }),
        );
        let mut client = None;
        for _ in 0..50 {
            match fantoccini::ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(caps.clone())
                .connect(&format!("http://127.0.0.1:{port}"))
                .await
            {
                Ok(c) => {
                    client = Some(c);
                    break;
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
            }
        }
        let c = client.expect("no WebDriver session");
        c.goto(&server.url).await.unwrap();
        let title = c.title().await.unwrap();
        assert!(title.contains("madiff"), "{title}");
        let input = c.find(fantoccini::Locator::Css("#file")).await.unwrap();
        input.send_keys(&video.display().to_string()).await.unwrap();
        let status = c.find(fantoccini::Locator::Css("#status")).await.unwrap();
        let t = Instant::now();
        while status.attr("data-state").await.unwrap().as_deref() != Some("ready") {
            assert!(t.elapsed() < Duration::from_secs(30), "the page did not load the clip: {:?}", status.text().await);
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        c.execute("document.getElementById('fps').value = 12; document.getElementById('every').value = 6;", vec![])
            .await
            .unwrap();
        c.find(fantoccini::Locator::Css("#start")).await.unwrap().click().await.unwrap();
        let t = Instant::now();
        loop {
            let state = status.attr("data-state").await.unwrap().unwrap_or_default();
            if state == "done" || state == "closed" || state == "error" {
                break;
            }
            assert!(t.elapsed() < Duration::from_secs(120), "the stream did not end: {:?}", status.text().await);
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let text = status.text().await.unwrap();
        let forecasts: usize = status.attr("data-forecasts").await.unwrap().unwrap_or_default().parse().unwrap();
        // Pixels of the forecast mean's colour on the canvas.
        let drawn = c
            .execute(
                "const v = document.getElementById('view'); const d = v.getContext('2d').getImageData(0, 0, v.width, v.height).data;
                 let n = 0; for (let i = 0; i < d.length; i += 4) { if (d[i] > 230 && d[i+1] > 70 && d[i+1] < 110 && d[i+2] > 150 && d[i+2] < 190) n++; } return n;",
                vec![],
            )
            .await
            .unwrap();
        let png = c.screenshot().await.unwrap();
        let _ = c.close().await;
        (text, forecasts, drawn.as_u64().unwrap_or(0), png)
    });
    let (text, forecasts, drawn, png) = result;
    std::fs::write(&shot, &png).unwrap();
    assert!(forecasts >= 1, "no forecast drawn: {text}");
    assert!(text.contains("stream ended"), "{text}");
    assert!(drawn > 20, "the forecast is not on the canvas ({drawn} pixels): {text}");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every duration, rate and count of `serve` and `client` is checked when the command line is
/// read: a value that would panic, or silently refuse everything, or be taken as another, is
/// refused naming the flag, before any checkpoint is read.
#[test]
fn unusable_durations_rates_and_counts_are_refused_at_parse_time() {
    let cases: &[(&[&str], &str)] = &[
        (&["serve", "--grace", "inf"], "--grace"),
        (&["serve", "--grace=-1"], "--grace"),
        (&["serve", "--idle-timeout", "inf"], "--idle-timeout"),
        (&["serve", "--idle-timeout", "0"], "--idle-timeout"),
        (&["serve", "--ping-interval", "NaN"], "--ping-interval"),
        (&["serve", "--pong-timeout", "1e300"], "--pong-timeout"),
        (&["serve", "--send-timeout=-3"], "--send-timeout"),
        (&["serve", "--stream-fps=-5"], "--stream-fps"),
        (&["serve", "--stream-fps", "NaN"], "--stream-fps"),
        (&["serve", "--global-rps", "NaN"], "--global-rps"),
        (&["serve", "--global-rps", "0"], "--global-rps"),
        (&["serve", "--queue-depth", "0"], "--queue-depth"),
        (&["serve", "--max-hands", "0"], "--max-hands"),
        (&["serve", "--max-streams", "0"], "--max-streams"),
        (&["serve", "--predict-queue", "0"], "--predict-queue"),
        (&["serve", "--palm-every", "0"], "--palm-every"),
        (&["client", "--fps", "1e-300", "clip.mp4"], "--fps"),
        (&["client", "--fps=-1", "clip.mp4"], "--fps"),
        (&["client", "--fps", "inf", "clip.mp4"], "--fps"),
        (&["client", "--streams", "0", "clip.mp4"], "--streams"),
        (&["client", "--width", "0", "clip.mp4"], "--width"),
    ];
    for (args, flag) in cases {
        let mut cmd = madiff();
        cmd.args(*args);
        if args[0] == "serve" {
            cmd.args(["--checkpoint", "no-such-run"]);
        }
        let out = cmd.output().unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(flag) && !e.contains("no-such-run") && !e.contains("panicked"), "{args:?}: {e}");
    }
    let out = madiff().args(["serve", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("stay on the CPU"), "{help}");
}

/// A request still in flight (a body that never completes) holds the drain only until the end of
/// the grace period; a second SIGTERM stops the service at once (exit status 1).
#[test]
fn a_hung_request_holds_shutdown_only_for_the_grace_period_and_a_second_sigterm_ends_it() {
    use std::io::Write;
    let dir = scratch("hung");
    let run_dir = tiny_run(&dir, CONFIG);
    let hang = |url: &str| {
        let mut s = std::net::TcpStream::connect(url.trim_start_matches("http://")).unwrap();
        s.write_all(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Length: 5000\r\n\r\n{\"frames\"")
            .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        s
    };
    let term = |pid: u32| {
        assert!(Command::new("kill").args(["-TERM", &pid.to_string()]).status().unwrap().success())
    };
    let wait = |server: &mut Server, limit: Duration| {
        let t = Instant::now();
        loop {
            if let Some(s) = server.child.try_wait().unwrap() {
                return (s, t.elapsed());
            }
            assert!(t.elapsed() < limit, "madiff serve did not stop within {limit:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    // One signal: the grace period of 1 s, then the request is cut off.
    let mut server = Server::start(&run_dir, &["--grace", "1"]);
    let held = hang(&server.url);
    term(server.child.id());
    let (status, took) = wait(&mut server, Duration::from_secs(10));
    assert!(status.success() && took >= Duration::from_millis(900), "{status:?} after {took:?}");
    drop(held);
    // Two signals: at once, whatever the grace period.
    let mut server = Server::start(&run_dir, &["--grace", "600"]);
    let held = hang(&server.url);
    term(server.child.id());
    std::thread::sleep(Duration::from_millis(300));
    term(server.child.id());
    let (status, took) = wait(&mut server, Duration::from_secs(5));
    assert!(status.code() == Some(1) && took < Duration::from_secs(2), "{status:?} after {took:?}");
    drop(held);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The service's hand trackers are one pool of as many sessions as workers, loaded at start,
/// however many streams track hands.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn streams_share_one_pool_of_hand_trackers() {
    let dir = scratch("trackers");
    let run_dir = tiny_run(&dir, CONFIG);
    let server = Server::start(&run_dir, &["--workers", "2"]);
    let video = panning(8, (96, 54));
    let rt = runtime();
    let sessions = rt.block_on(async {
        let c = ServiceClient::new(&server.url);
        let tasks: Vec<_> = (0..6)
            .map(|_| {
                let (c, v) = (c.clone(), video.clone());
                tokio::spawn(async move { c.stream(&opts(1, 1), &v, 20.0, None, &mut |_| {}).await.unwrap() })
            })
            .collect();
        for t in tasks {
            let r = t.await.unwrap();
            assert!(frames_accounted(&r) && r.errors.is_empty(), "{r:?}");
        }
        let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
        metric(&String::from_utf8(body).unwrap(), "madiff_tracker_sessions ")
    });
    assert_eq!(sessions, 2.0, "6 streams, 2 workers");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
