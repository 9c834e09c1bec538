//! The soak of `madiff serve`: 8 streams at once for `MADIFF_SOAK_SECONDS` (default 60) against
//! one service: 4 healthy clients that stream, end and reconnect, and 4 that misbehave in turn
//! (abort mid-stream, go silent, stop reading, never connect their socket). It records the
//! server process's resident memory once a second and the healthy streams' round-trip latency,
//! writes them under `target/serve-soak/` (`rss.csv`, `latency.csv`, `summary.json`, `rss.png`),
//! and checks that memory stays flat, the healthy p99 holds, and every slot comes back.
//!
//! `MADIFF_SOAK_SECONDS=600 cargo test -p madiff-cli --test serve_soak -- --ignored --nocapture`

mod common;

use common::*;
use futures_util::{SinkExt, StreamExt};
use madiff_serve::client::{EncodedVideo, ServiceClient};
use madiff_serve::load::{frames_accounted, Percentiles};
use madiff_serve::protocol::{encode_frame, ClientHand, FrameHeader, StreamOptions};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio_tungstenite::tungstenite::Message;

fn hand(i: usize) -> Vec<ClientHand> {
    vec![ClientHand { id: 1, position: [10.0 + i as f32, 20.0], side: None, bbox: None }]
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

async fn metric(c: &ServiceClient, name: &str) -> f64 {
    let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
    let text = String::from_utf8(body).unwrap();
    text.lines().find(|l| l.starts_with(name)).and_then(|l| l.rsplit(' ').next()?.parse().ok()).unwrap_or(0.0)
}

/// One misbehaving client's turn: `kind` 0 aborts mid-stream, 1 goes silent, 2 stops reading,
/// 3 never connects its socket (and its stream is reaped).
async fn misbehave(url: &str, kind: usize, video: &EncodedVideo) {
    let c = ServiceClient::new(url);
    let Ok(created) = c.create_stream(&StreamOptions { samples: 4, every: 2, ..Default::default() }).await
    else {
        // All slots taken for now: wait and try again.
        tokio::time::sleep(Duration::from_millis(200)).await;
        return;
    };
    let ws = format!("{}{}", url.replacen("http", "ws", 1), created.ws);
    let send = |i: usize| {
        Message::Binary(
            encode_frame(
                &FrameHeader { frame: i as u64, timestamp: 0.0, hands: Some(hand(i)), features: None },
                &video.frames[i % video.frames.len()],
            )
            .into(),
        )
    };
    match kind {
        0 => {
            let Ok((mut s, _)) = tokio_tungstenite::connect_async(&ws).await else { return };
            for i in 0..10 {
                if s.send(send(i)).await.is_err() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            // Abort: the connection goes without a close.
            drop(s);
        }
        1 => {
            let Ok((mut s, _)) = tokio_tungstenite::connect_async(&ws).await else { return };
            let _ = s.send(send(0)).await;
            // Reads (answering pings) and sends nothing more, until the service ends it.
            while let Some(Ok(_)) = s.next().await {}
        }
        2 => {
            let Ok((s, _)) = tokio_tungstenite::connect_async(&ws).await else { return };
            let (mut sink, source) = s.split();
            for i in 0..60 {
                if sink.send(send(i)).await.is_err() {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(30)).await;
            }
            // Holds the socket, never reading, until the service gives up on it.
            tokio::time::sleep(Duration::from_secs(4)).await;
            drop((sink, source));
        }
        _ => {
            // Never connects; half the time starts an upgrade and resets it.
            if created.id.trim_start_matches('s').parse::<u64>().unwrap_or(0) % 2 == 0 {
                let addr: std::net::SocketAddr = url.trim_start_matches("http://").parse().unwrap();
                if let Ok(mut t) = tokio::net::TcpStream::connect(addr).await {
                    let req = format!(
                        "GET {} HTTP/1.1\r\nHost: x\r\nConnection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
                        created.ws
                    );
                    let _ = t.write_all(req.as_bytes()).await;
                    #[allow(deprecated)]
                    let _ = t.set_linger(Some(Duration::ZERO));
                }
            }
            tokio::time::sleep(Duration::from_secs(3)).await;
        }
    }
}

#[test]
#[ignore = "a soak: MADIFF_SOAK_SECONDS (default 60) of load"]
fn eight_streams_of_careless_clients_keep_memory_flat_and_healthy_latency() {
    let secs: u64 = std::env::var("MADIFF_SOAK_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    let out = std::env::var_os("MADIFF_SOAK_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/serve-soak")));
    std::fs::create_dir_all(&out).unwrap();
    let dir = scratch("soak");
    let run_dir = tiny_run(&dir, CONFIG);
    let mut child = madiff()
        .args(["serve", "--checkpoint"])
        .arg(&run_dir)
        .args([
            "--listen",
            "127.0.0.1:0",
            "--max-streams",
            "8",
            "--idle-timeout",
            "2",
            "--ping-interval",
            "0.5",
        ])
        .args(["--pong-timeout", "1", "--send-timeout", "1", "--stream-fps", "1000"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let url = loop {
        let line = lines.next().expect("madiff serve ended before listening").unwrap();
        if let Some(rest) = line.split(" on ").nth(1).filter(|_| line.contains("http://")) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    let video = panning(40, (96, 54));
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs(secs);
    let rss: Arc<Mutex<Vec<(f64, f64)>>> = Arc::default();
    let latency: Arc<Mutex<Vec<(f64, f64)>>> = Arc::default();
    let (healthy_runs, accounted, turns) = rt.block_on(async {
        let sampler = {
            let rss = rss.clone();
            tokio::spawn(async move {
                while Instant::now() < deadline {
                    if let Some(k) = rss_kib(pid) {
                        rss.lock().unwrap().push((t0.elapsed().as_secs_f64(), k as f64 / 1024.0));
                    }
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            })
        };
        let mut healthy = Vec::new();
        for s in 0..4 {
            let (url, video, latency) = (url.clone(), video.clone(), latency.clone());
            healthy.push(tokio::spawn(async move {
                let c = ServiceClient::new(&url);
                let (mut runs, mut ok) = (0, 0);
                let hands = |i: usize| hand(i);
                while Instant::now() < deadline {
                    let opts = StreamOptions { samples: 4, every: 2, seed: s, ..Default::default() };
                    match c.stream(&opts, &video, 10.0, Some(&hands), &mut |_| {}).await {
                        Ok(r) => {
                            runs += 1;
                            ok += frames_accounted(&r) as usize;
                            let now = t0.elapsed().as_secs_f64();
                            latency.lock().unwrap().extend(r.round_trip_ms.iter().map(|&ms| (now, ms)));
                        }
                        Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
                    }
                }
                (runs, ok)
            }));
        }
        let mut bad = Vec::new();
        for k in 0..4usize {
            let (url, video) = (url.clone(), video.clone());
            bad.push(tokio::spawn(async move {
                let mut turns = [0usize; 4];
                let mut kind = k;
                while Instant::now() < deadline {
                    misbehave(&url, kind % 4, &video).await;
                    turns[kind % 4] += 1;
                    kind += 1;
                }
                turns
            }));
        }
        let (mut runs, mut ok) = (0, 0);
        for h in healthy {
            let (r, o) = h.await.unwrap();
            runs += r;
            ok += o;
        }
        let mut turns = [0usize; 4];
        for b in bad {
            for (t, n) in turns.iter_mut().zip(b.await.unwrap()) {
                *t += n;
            }
        }
        sampler.await.unwrap();
        (runs, ok, turns)
    });
    // Every slot comes back once the clients are gone.
    let c = ServiceClient::new(&url);
    let (active, ended) = rt.block_on(async {
        let t = Instant::now();
        while metric(&c, "madiff_active_streams").await > 0.0 && t.elapsed() < Duration::from_secs(10) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let (_, body) = c.request("GET", "/metrics", None).await.unwrap();
        let text = String::from_utf8(body).unwrap();
        let ended: Vec<String> =
            text.lines().filter(|l| l.starts_with("madiff_streams_ended_total{")).map(String::from).collect();
        (metric(&c, "madiff_active_streams").await, ended)
    });
    let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
    let _ = child.wait();

    let rss = rss.lock().unwrap().clone();
    let latency = latency.lock().unwrap().clone();
    let mut csv = String::from("t_s,rss_mib\n");
    for (t, m) in &rss {
        csv.push_str(&format!("{t:.1},{m:.1}\n"));
    }
    std::fs::write(out.join("rss.csv"), &csv).unwrap();
    let mut lat = String::from("t_s,round_trip_ms\n");
    for (t, ms) in &latency {
        lat.push_str(&format!("{t:.1},{ms:.1}\n"));
    }
    std::fs::write(out.join("latency.csv"), &lat).unwrap();
    let plot = madiff_viz::loss::LossPlot { x_label: "seconds".into(), ..Default::default() };
    let _ = madiff_viz::loss::loss_curves_with(
        &out.join("rss.png"),
        &format!("madiff serve: resident memory (MiB), 8 streams, {secs} s"),
        &[("RSS MiB", &rss[..])],
        &plot,
    );
    // Memory: after the first tenth (warm-up), the largest RSS of the second half is within 10 %
    // (and 16 MiB) of the largest of the first half.
    let warm = secs as f64 / 10.0;
    let half = secs as f64 / 2.0;
    let peak =
        |lo: f64, hi: f64| rss.iter().filter(|(t, _)| *t >= lo && *t < hi).map(|p| p.1).fold(0f64, f64::max);
    let (first, second) = (peak(warm, half), peak(half, f64::MAX));
    let quarter = |q: usize| {
        let lo = secs as f64 * q as f64 / 4.0;
        Percentiles::of(
            latency.iter().filter(|(t, _)| *t >= lo && *t < lo + secs as f64 / 4.0).map(|p| p.1).collect(),
        )
    };
    let quarters: Vec<Percentiles> = (0..4).map(quarter).collect();
    let all = Percentiles::of(latency.iter().map(|p| p.1).collect());
    let summary = serde_json::json!({
        "seconds": secs,
        "rss_mib": {"first_sample": rss.first().map(|p| p.1), "peak_first_half": first, "peak_second_half": second,
                    "last": rss.last().map(|p| p.1)},
        "healthy": {"streams_run": healthy_runs, "frames_accounted": accounted, "forecasts": latency.len(),
                    "round_trip_ms": all, "by_quarter": quarters},
        "misbehaving_turns": {"abort": turns[0], "silent": turns[1], "stop_reading": turns[2], "no_socket": turns[3]},
        "streams_ended": ended,
        "active_streams_after": active,
    });
    let text = serde_json::to_string_pretty(&summary).unwrap();
    std::fs::write(out.join("summary.json"), &text).unwrap();
    println!("{text}");
    let _ = std::fs::remove_dir_all(&dir);

    assert_eq!(active, 0.0, "slots still held after the clients left");
    assert!(healthy_runs > 0 && accounted == healthy_runs, "{text}");
    assert!(turns.iter().all(|&n| n > 0), "every misbehaviour ran: {text}");
    assert!(second <= first * 1.1 + 16.0, "resident memory grew: {first:.1} then {second:.1} MiB");
    let (q1, q4) = (quarters[0].p99, quarters[3].p99);
    assert!(q4 <= 2.0 * q1 + 100.0, "healthy p99 went from {q1:.0} to {q4:.0} ms");
}
