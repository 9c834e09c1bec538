//! `madiff serve` under hostile and careless clients, in process on loopback: each test starts
//! its own service with short deadlines, stops by itself and takes seconds. Every client here
//! misbehaves in one way and the test checks that its slot comes back.

mod support;

use futures_util::{SinkExt, StreamExt};
use madiff_serve::protocol::{ClientHand, ServerMessage, StreamOptions};
use madiff_serve::{Limits, Stopped};
use std::time::{Duration, Instant};
use support::*;
use tokio::io::AsyncWriteExt;
use tokio_tungstenite::tungstenite::Message;

fn opts() -> StreamOptions {
    StreamOptions { samples: 2, every: 1, ..Default::default() }
}

fn ws_url(url: &str, id: &str) -> String {
    format!("{}/v1/streams/{id}/ws", url.replacen("http", "ws", 1))
}

/// Clients that ask for a WebSocket and reset the connection before the upgrade completes:
/// their streams must go back to waiting for a socket and be reaped, so that `--max-streams`
/// such clients do not leave every new stream answered 503. A reset that arrives after the
/// server completed the upgrade ends its stream as `client closed` instead; which one happens
/// is a race, so rounds of resets run until one upgrade has failed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_upgrade_gives_its_slot_back() {
    let limits = Limits { max_streams: 2, idle_timeout_s: 0.3, ..Default::default() };
    let s = start(limits, 1, Duration::from_secs(1)).await;
    let ended = |reason: &'static str| {
        let url = s.url.clone();
        async move { metric(&url, &format!("madiff_streams_ended_total{{reason=\"{reason}\"}}")).await }
    };
    let gone = || async { ended("no socket").await + ended("client closed").await };
    // The test's own streams are deleted as soon as they exist; one the reaper took first
    // (a loaded machine can let the short idle timeout pass) is counted, so that it is never
    // taken for a failed upgrade.
    let mut own_reaped = 0.0;
    let delete = |id: String| {
        let url = s.url.clone();
        async move {
            let c = madiff_serve::client::ServiceClient::new(&url);
            let (status, _) = c.request("DELETE", &format!("/v1/streams/{id}"), None).await.unwrap();
            assert!(status == 204 || status == 200 || status == 404, "DELETE answered {status}");
            if status == 404 {
                1.0
            } else {
                0.0
            }
        }
    };
    let mut resets = 0.0;
    for _round in 0..12 {
        let gone_before = gone().await - own_reaped;
        for _ in 0..2 {
            let id = create(&s.url, &opts()).await.unwrap();
            // The upgrade request, then a reset (linger 0) before reading the answer.
            let tcp = tokio::net::TcpSocket::new_v4().unwrap();
            let mut c = tcp.connect(s.addr).await.unwrap();
            c.write_all(upgrade_request(&id).as_bytes()).await.unwrap();
            // Linger 0: the drop resets the connection at once (it cannot block).
            #[allow(deprecated)]
            c.set_linger(Some(Duration::ZERO)).unwrap();
            drop(c);
            resets += 1.0;
        }
        // Meanwhile the limit holds, unless a reset came after its upgrade completed (that
        // stream ends at once as a closed connection) or the idle timeout passed already:
        // then a reset stream has ended and its slot is free.
        match create(&s.url, &opts()).await {
            Err(e) => assert!(e.contains("503"), "the limit holds meanwhile: {e}"),
            Ok(id) => {
                own_reaped += delete(id).await;
                let t = Instant::now();
                while gone().await - own_reaped <= gone_before {
                    assert!(
                        t.elapsed() < Duration::from_secs(5),
                        "a slot came free while both resets held theirs"
                    );
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        }
        // After the idle timeout both slots are free again.
        let t = Instant::now();
        for _ in 0..2 {
            let id = loop {
                match create(&s.url, &opts()).await {
                    Ok(id) => break id,
                    Err(e) => assert!(
                        t.elapsed() < Duration::from_secs(5),
                        "the failed upgrades still hold their slots: {e}"
                    ),
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            };
            own_reaped += delete(id).await;
        }
        // Every reset stream ended as a failed upgrade (`no socket`) or a closed connection,
        // never as a message the service could not read.
        let t = Instant::now();
        while gone().await - own_reaped < resets {
            assert!(t.elapsed() < Duration::from_secs(5), "a reset stream was not counted");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert_eq!(ended("unreadable message").await, 0.0, "a reset read as an unreadable message");
        if ended("no socket").await - own_reaped >= 1.0 {
            break;
        }
    }
    assert!(ended("no socket").await - own_reaped >= 1.0, "no upgrade failed in {resets} resets");
    // And a new stream still connects and works (a stream the reaper took before the
    // connection, on a loaded machine, is answered 404: then a new one is made).
    let mut ws = None;
    for _ in 0..5 {
        let id = create(&s.url, &opts()).await.unwrap();
        match tokio_tungstenite::connect_async(ws_url(&s.url, &id)).await {
            Ok((w, _)) => {
                ws = Some(w);
                break;
            }
            Err(e) => assert!(e.to_string().contains("404"), "the connection failed: {e}"),
        }
    }
    let mut ws = ws.expect("five new streams were reaped before their connection");
    ws.send(Message::Text(r#"{"type":"end"}"#.into())).await.unwrap();
    let mut reason = None;
    while let Some(Ok(m)) = ws.next().await {
        if let Message::Text(t) = m {
            if let Ok(ServerMessage::End { reason: r, .. }) = serde_json::from_str(&t) {
                reason = Some(r);
            }
        }
    }
    assert_eq!(reason.as_deref(), Some("client"));
}

/// A connected client that sends nothing ends with `idle`; one that never reads (so never
/// answers a ping) ends with `pong timeout`; one that keeps sending but stops reading ends with
/// `send timeout` once its answers cannot be sent. Each frees its slot; a healthy stream beside
/// them is untouched.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connected_clients_that_go_silent_or_stop_reading_lose_their_streams() {
    let limits = Limits {
        max_streams: 3,
        idle_timeout_s: 1.5,
        ping_interval_s: 0.2,
        pong_timeout_s: 0.4,
        stream_fps: 1e6,
        ..Default::default()
    };
    let s = start(limits, 1, Duration::from_secs(1)).await;
    let frames = panning(4, (96, 54));

    // Silent, but reading (so its pings are answered).
    let id = create(&s.url, &opts()).await.unwrap();
    let (ws, _) = tokio_tungstenite::connect_async(ws_url(&s.url, &id)).await.unwrap();
    let (_sink, mut source) = ws.split();
    let silent = tokio::spawn(async move {
        let mut msgs = Vec::new();
        while let Some(Ok(m)) = source.next().await {
            if let Message::Text(t) = m {
                msgs.push(serde_json::from_str::<ServerMessage>(&t).unwrap());
            }
        }
        msgs
    });
    // Never reads: its socket is connected and never polled again.
    let id = create(&s.url, &opts()).await.unwrap();
    let (deaf, _) = tokio_tungstenite::connect_async(ws_url(&s.url, &id)).await.unwrap();
    // A healthy stream: a frame every 100 ms, reading everything.
    let id = create(&s.url, &opts()).await.unwrap();
    let (ws, _) = tokio_tungstenite::connect_async(ws_url(&s.url, &id)).await.unwrap();
    let (mut sink, mut source) = ws.split();
    let healthy = tokio::spawn(async move {
        let reader = tokio::spawn(async move {
            let mut msgs = Vec::new();
            while let Some(Ok(m)) = source.next().await {
                if let Message::Text(t) = m {
                    msgs.push(serde_json::from_str::<ServerMessage>(&t).unwrap());
                }
            }
            msgs
        });
        for i in 0..15u64 {
            let img = &frames[i as usize % frames.len()];
            sink.send(Message::Binary(frame(i, hand(i as usize), img).into())).await.unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        sink.send(Message::Text(r#"{"type":"end"}"#.into())).await.unwrap();
        reader.await.unwrap()
    });
    let silent = tokio::time::timeout(Duration::from_secs(5), silent)
        .await
        .expect("the silent stream was never ended");
    assert_eq!(end_reason(&silent.unwrap()).as_deref(), Some("idle"));
    let pong = wait_metric(
        &s.url,
        "madiff_streams_ended_total{reason=\"pong timeout\"}",
        1.0,
        Duration::from_secs(5),
    )
    .await;
    assert_eq!(pong, 1.0, "the client that never reads kept its stream");
    let healthy = healthy.await.unwrap();
    assert_eq!(end_reason(&healthy).as_deref(), Some("client"));
    let processed = healthy.iter().filter(|m| matches!(m, ServerMessage::Observed { .. })).count();
    assert_eq!(processed, 15);
    assert_eq!(wait_metric(&s.url, "madiff_active_streams", 0.0, Duration::from_secs(5)).await, 0.0);
    drop(deaf);
    // Every slot is free again.
    for _ in 0..3 {
        create(&s.url, &opts()).await.unwrap();
    }
}

/// A client that sends frames and never reads, with pings that would only come late: its
/// answers (large ones: 64 samples each) fill its socket, and the message that cannot be sent
/// within the send timeout ends the stream (`send timeout`) and frees its slot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_ends_at_the_send_timeout() {
    let limits = Limits {
        max_streams: 1,
        idle_timeout_s: 30.0,
        ping_interval_s: 30.0,
        pong_timeout_s: 30.0,
        send_timeout_s: 0.3,
        stream_fps: 1e6,
        queue_depth: 64,
        ..Default::default()
    };
    let s = start(limits, 1, Duration::from_secs(1)).await;
    let frames = panning(4, (96, 54));
    let id = create(&s.url, &StreamOptions { samples: 64, every: 1, ..Default::default() }).await.unwrap();
    let tcp = tokio::net::TcpSocket::new_v4().unwrap();
    tcp.set_recv_buffer_size(4096).unwrap();
    let tcp = tcp.connect(s.addr).await.unwrap();
    let (ws, _) = tokio_tungstenite::client_async(ws_url(&s.url, &id), tcp).await.unwrap();
    let (mut sink, _source) = ws.split();
    let url = s.url.clone();
    let sender = tokio::spawn(async move {
        for i in 0..20_000u64 {
            let img = &frames[i as usize % frames.len()];
            if sink.send(Message::Binary(frame(i, hand(i as usize), img).into())).await.is_err() {
                return i;
            }
            if metric(&url, "madiff_active_streams").await == 0.0 {
                return i;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        20_000
    });
    let ended = wait_metric(
        &s.url,
        "madiff_streams_ended_total{reason=\"send timeout\"}",
        1.0,
        Duration::from_secs(30),
    )
    .await;
    assert_eq!(ended, 1.0, "the stream of a client that does not read was not ended");
    let sent = sender.await.unwrap();
    assert!(sent < 20_000);
    create(&s.url, &opts()).await.expect("the slot is free again");
}

/// `POST /v1/predict` waits in a bounded queue: beyond it, 503 with `Retry-After`; and the work
/// of a client that left before its turn is dropped, not run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_predict_queue_is_bounded_and_work_for_gone_clients_is_dropped() {
    let limits =
        Limits { predict_queue: 2, global_rps: 1e6, max_message_bytes: 64 << 20, ..Default::default() };
    let s = start(limits, 1, Duration::from_secs(1)).await;
    // A request that keeps the one worker busy for a while: many frames, each decoded and
    // chained.
    let frames = panning(120, (320, 180));
    let body = |n: usize| {
        let frames: Vec<_> = frames[..n]
            .iter()
            .enumerate()
            .map(|(i, f)| serde_json::json!({"image": madiff_serve::predict::encode_base64(f), "hands": hand(i)}))
            .collect();
        serde_json::to_vec(&serde_json::json!({"options": {"samples": 2}, "frames": frames})).unwrap()
    };
    let long = body(120);
    let c = madiff_serve::client::ServiceClient::new(&s.url);
    let first = {
        let (c, b) = (c.clone(), long.clone());
        tokio::spawn(async move { c.request("POST", "/v1/predict", Some(&b)).await.unwrap() })
    };
    assert_eq!(wait_metric(&s.url, "madiff_predict_queued", 1.0, Duration::from_secs(5)).await, 1.0);
    // A client that sends its request and leaves while the first one runs.
    let request = |b: &[u8]| {
        let mut r = format!(
            "POST /v1/predict HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            b.len()
        )
        .into_bytes();
        r.extend_from_slice(b);
        r
    };
    let mut gone = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    gone.write_all(&request(&body(8))).await.unwrap();
    assert_eq!(wait_metric(&s.url, "madiff_predict_queued", 2.0, Duration::from_secs(5)).await, 2.0);
    // The queue is full: the next request is refused at once, saying when to come back.
    let answer = raw_http(s.addr, &request(&body(8))).await;
    assert!(answer.starts_with("HTTP/1.1 503"), "{answer}");
    assert!(answer.to_ascii_lowercase().contains("retry-after: 1"), "{answer}");
    assert!(answer.contains("\"field\":\"queue\""), "{answer}");
    drop(gone);
    // Its place comes back as soon as the client is gone.
    assert_eq!(
        {
            let t = Instant::now();
            loop {
                let v = metric(&s.url, "madiff_predict_queued").await;
                if v <= 1.0 || t.elapsed() > Duration::from_secs(5) {
                    break v;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        },
        1.0
    );
    let (st, b) = first.await.unwrap();
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&b));
    assert_eq!(wait_metric(&s.url, "madiff_predict_abandoned_total", 1.0, Duration::from_secs(5)).await, 1.0);
    // Only the first request was forecast.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(metric(&s.url, "madiff_forecasts_total").await, 1.0);
    assert_eq!(metric(&s.url, "madiff_predict_refused_total").await, 1.0);
}

/// A frame (or a predict request's frame) with more hands than `max_hands` is refused, naming
/// the field; one within the limit is taken.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hands_given_by_a_client_are_capped_per_frame() {
    let limits = Limits { max_hands: 2, ..Default::default() };
    let s = start(limits, 1, Duration::from_secs(1)).await;
    let frames = panning(2, (96, 54));
    let many = |n: u32| -> Vec<ClientHand> {
        (0..n)
            .map(|i| ClientHand { id: i, position: [10.0 + i as f32, 20.0], side: None, bbox: None })
            .collect()
    };
    let id = create(&s.url, &opts()).await.unwrap();
    let (mut ws, _) = tokio_tungstenite::connect_async(ws_url(&s.url, &id)).await.unwrap();
    ws.send(Message::Binary(frame(0, many(3), &frames[0]).into())).await.unwrap();
    ws.send(Message::Binary(frame(1, many(2), &frames[1]).into())).await.unwrap();
    ws.send(Message::Text(r#"{"type":"end"}"#.into())).await.unwrap();
    let mut msgs = Vec::new();
    while let Some(Ok(m)) = ws.next().await {
        if let Message::Text(t) = m {
            msgs.push(serde_json::from_str::<ServerMessage>(&t).unwrap());
        }
    }
    let errors: Vec<_> = msgs
        .iter()
        .filter_map(|m| match m {
            ServerMessage::Error { frame, field, message } => Some((*frame, field.clone(), message.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(errors.len(), 1, "{msgs:?}");
    assert_eq!((errors[0].0, errors[0].1.as_str()), (Some(0), "hands"));
    assert!(errors[0].2.contains("3 hands") && errors[0].2.contains("at most 2"), "{errors:?}");
    assert!(msgs
        .iter()
        .any(|m| matches!(m, ServerMessage::Observed { frame: 1, hands, .. } if hands.len() == 2)));
    let frames_json: Vec<_> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| serde_json::json!({"image": madiff_serve::predict::encode_base64(f), "hands": many(1 + 2 * i as u32)}))
        .collect();
    let body = serde_json::to_vec(&serde_json::json!({"frames": frames_json})).unwrap();
    let c = madiff_serve::client::ServiceClient::new(&s.url);
    let (st, b) = c.request("POST", "/v1/predict", Some(&body)).await.unwrap();
    let v: serde_json::Value = serde_json::from_slice(&b).unwrap();
    assert_eq!((st, v["field"].as_str()), (422, Some("frames[1].hands")), "{v}");
}

/// A request still in flight after the drain (a body that never finishes) is cut off at the end
/// of the grace period; the service does not wait for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_in_flight_are_cut_off_at_the_end_of_the_grace_period() {
    let mut s = start(Limits::default(), 1, Duration::from_millis(500)).await;
    let mut slow = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    slow.write_all(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n{\"frames\"")
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let t = Instant::now();
    s.signal.send(()).unwrap();
    let outcome = tokio::time::timeout(Duration::from_secs(5), &mut s.task)
        .await
        .expect("the service waited for the request");
    assert_eq!(outcome.unwrap().unwrap(), Stopped::Deadline);
    assert!(
        t.elapsed() >= Duration::from_millis(450) && t.elapsed() < Duration::from_secs(2),
        "{:?}",
        t.elapsed()
    );
    drop(slow);
}

/// A second signal during the drain stops the service at once, whatever is in flight.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_signal_stops_at_once() {
    let mut s = start(Limits::default(), 1, Duration::from_secs(60)).await;
    let mut slow = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    slow.write_all(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n{").await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    s.signal.send(()).unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t = Instant::now();
    s.signal.send(()).unwrap();
    let outcome = tokio::time::timeout(Duration::from_secs(2), &mut s.task)
        .await
        .expect("the second signal was ignored");
    assert_eq!(outcome.unwrap().unwrap(), Stopped::Forced);
    assert!(t.elapsed() < Duration::from_millis(500), "{:?}", t.elapsed());
    drop(slow);
}

/// With nothing in flight, the first signal drains and the service stops by itself.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_service_drains_at_once() {
    let mut s = start(Limits::default(), 1, Duration::from_secs(30)).await;
    let t = Instant::now();
    s.signal.send(()).unwrap();
    let outcome = tokio::time::timeout(Duration::from_secs(5), &mut s.task).await.unwrap();
    assert_eq!(outcome.unwrap().unwrap(), Stopped::Drained);
    assert!(t.elapsed() < Duration::from_secs(2));
}
