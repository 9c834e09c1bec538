//! A stream's WebSocket session: its handle (queue, stop reason, socket state, counters), the
//! reader that queues frames and watches the deadlines, the worker that processes them and the
//! writer that sends the answers and the pings.

use super::{check_period, Service};
use crate::limits::{Limits, TokenBucket};
use crate::protocol::{decode_frame, ClientControl, Forecast, FrameHeader, ServerMessage};
use crate::stream::StreamState;
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket};
use futures_util::{SinkExt, StreamExt};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, Notify};

/// A frame waiting in a stream's queue.
pub(super) struct Pending {
    pub(super) header: FrameHeader,
    /// The image bytes (the message after its header and feature map).
    pub(super) image: Bytes,
    /// The client's feature map of the frame, where it sent one.
    pub(super) features: Option<Vec<f32>>,
    pub(super) arrived: Instant,
}

/// Where a stream's WebSocket stands. Changed only under the lock of the service's stream map, so
/// that the reaper and an upgrade never race (see [`Service::claim_socket`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Socket {
    /// No socket since this instant: none yet, or its upgrade failed.
    Waiting(Instant),
    /// An upgrade was answered and has not completed yet.
    Upgrading,
    /// Connected.
    Connected,
}

/// A stream's handle, shared by its WebSocket session, its worker and the routes.
pub(super) struct StreamHandle {
    pub(super) id: String,
    pub(super) queue: Mutex<VecDeque<Pending>>,
    pub(super) wake: Notify,
    /// Set when the stream must stop: the reason given in its last message.
    pub(super) stop: Mutex<Option<String>>,
    pub(super) stopped: Notify,
    pub(super) socket: Mutex<Socket>,
    /// When the oldest unanswered ping was sent.
    pub(super) ping_sent: Mutex<Option<Instant>>,
    pub(super) rate: Mutex<TokenBucket>,
    pub(super) processed: AtomicU64,
    pub(super) dropped: AtomicU64,
    pub(super) forecasts: AtomicU64,
    pub(super) state: Mutex<Option<StreamState>>,
}

impl StreamHandle {
    pub(super) fn stop_with(&self, reason: &str) {
        if let Ok(mut s) = self.stop.lock() {
            s.get_or_insert_with(|| reason.to_string());
        }
        self.stopped.notify_waiters();
        self.wake.notify_one();
    }

    pub(super) fn stop_reason(&self) -> Option<String> {
        self.stop.lock().ok().and_then(|s| s.clone())
    }
}

pub(super) fn end_session(svc: &Service) {
    svc.sessions.fetch_sub(1, Ordering::SeqCst);
    svc.sessions_done.notify_waiters();
}

/// One stream's WebSocket: a reader that queues frames and watches the idle and pong
/// deadlines, a worker that processes them, a writer that sends the answers and the pings, each
/// within the send timeout.
pub(super) async fn session(svc: Arc<Service>, handle: Arc<StreamHandle>, socket: WebSocket) {
    let (mut sink, mut source) = socket.split();
    let (tx, mut rx) = mpsc::channel::<ServerMessage>(svc.limits.reply_buffer.max(1));
    let send_timeout = Limits::duration(svc.limits.send_timeout_s);
    let ping_every = Limits::duration(svc.limits.ping_interval_s);
    let writer = {
        let handle = handle.clone();
        tokio::spawn(async move {
            let mut ping = tokio::time::interval_at(tokio::time::Instant::now() + ping_every, ping_every);
            ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut open = true;
            loop {
                let msg = tokio::select! {
                    m = rx.recv() => match m {
                        Some(m) => Message::Text(serde_json::to_string(&m).unwrap_or_default().into()),
                        None => break,
                    },
                    _ = ping.tick() => {
                        if let Ok(mut p) = handle.ping_sent.lock() {
                            p.get_or_insert_with(Instant::now);
                        }
                        Message::Ping(Bytes::new())
                    }
                };
                match tokio::time::timeout(send_timeout, sink.send(msg)).await {
                    Ok(Ok(())) => {}
                    Ok(Err(_)) => {
                        handle.stop_with("client closed");
                        open = false;
                        break;
                    }
                    Err(_) => {
                        handle.stop_with("send timeout");
                        open = false;
                        break;
                    }
                }
            }
            if open {
                let _ = tokio::time::timeout(send_timeout, sink.send(Message::Close(None))).await;
            }
        })
    };
    let worker = tokio::spawn(work(svc.clone(), handle.clone(), tx.clone()));
    let idle = Limits::duration(svc.limits.idle_timeout_s);
    let pong_timeout = Limits::duration(svc.limits.pong_timeout_s);
    let mut check = tokio::time::interval(check_period(&svc.limits));
    check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut heard = Instant::now();
    loop {
        let stopped = handle.stopped.notified();
        tokio::pin!(stopped);
        stopped.as_mut().enable();
        if handle.stop_reason().is_some() {
            break;
        }
        let msg = tokio::select! {
            m = source.next() => m,
            _ = &mut stopped => break,
            _ = check.tick() => {
                let unanswered = handle.ping_sent.lock().ok().and_then(|p| *p);
                if heard.elapsed() >= idle {
                    handle.stop_with("idle");
                    break;
                }
                if unanswered.is_some_and(|t| t.elapsed() >= pong_timeout) {
                    handle.stop_with("pong timeout");
                    break;
                }
                continue;
            }
        };
        // Pings and pongs show the connection is alive, not that the client uses it.
        if !matches!(msg, Some(Ok(Message::Pong(_) | Message::Ping(_)))) {
            heard = Instant::now();
        }
        match msg {
            None | Some(Ok(Message::Close(_))) => {
                handle.stop_with("client closed");
                break;
            }
            Some(Err(e)) if connection_lost(&e) => {
                handle.stop_with("client closed");
                break;
            }
            Some(Err(e)) => {
                svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
                let _ = tx.try_send(ServerMessage::Error {
                    frame: None,
                    field: "message".into(),
                    message: format!(
                        "unreadable message (the limit is {} bytes): {e}",
                        svc.limits.max_message_bytes
                    ),
                });
                handle.stop_with("unreadable message");
                break;
            }
            Some(Ok(Message::Pong(_))) => {
                if let Ok(mut p) = handle.ping_sent.lock() {
                    *p = None;
                }
            }
            Some(Ok(Message::Binary(data))) => accept_frame(&svc, &handle, data, &tx),
            Some(Ok(Message::Text(text))) => match serde_json::from_str::<ClientControl>(&text) {
                Ok(ClientControl::End) => {
                    handle.stop_with("client");
                    break;
                }
                Err(e) => {
                    svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
                    let _ = tx.try_send(ServerMessage::Error {
                        frame: None,
                        field: "control".into(),
                        message: format!("invalid control message: {e}"),
                    });
                }
            },
            Some(Ok(_)) => {}
        }
    }
    let _ = worker.await;
    drop(tx);
    let _ = writer.await;
    let reason = handle.stop_reason().unwrap_or_default();
    if reason == "unreadable message" {
        // The rest of that message is still unread: closing now would reset the connection
        // and could discard the answers just sent before the client reads them.
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    drop(source);
    svc.remove(&handle.id, &reason);
    tracing::info!(stream = %handle.id, reason, "stream ended");
}

/// Whether a WebSocket read error is the connection going away (a reset, an end without the
/// closing handshake) rather than a message the service cannot read.
fn connection_lost(e: &axum::Error) -> bool {
    use tokio_tungstenite::tungstenite::{error::ProtocolError, Error};
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        if let Some(t) = c.downcast_ref::<Error>() {
            return matches!(
                t,
                Error::Io(_)
                    | Error::ConnectionClosed
                    | Error::AlreadyClosed
                    | Error::Protocol(ProtocolError::ResetWithoutClosingHandshake)
            );
        }
        if c.is::<std::io::Error>() {
            return true;
        }
        cause = c.source();
    }
    false
}

/// Queues a frame message, or answers why it is refused.
pub(super) fn accept_frame(
    svc: &Service,
    handle: &StreamHandle,
    data: Bytes,
    tx: &mpsc::Sender<ServerMessage>,
) {
    let reply = |m: ServerMessage| {
        if tx.try_send(m).is_err() {
            svc.metrics.replies_dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    let (header, features, image) = match decode_frame(&data) {
        Ok(p) => (p.header, p.features, data.slice(data.len() - p.image.len()..)),
        Err((field, message)) => {
            svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
            return reply(ServerMessage::Error { frame: None, field, message });
        }
    };
    if let Err(e) = crate::stream::check_hand_count(header.hands.as_deref(), svc.limits.max_hands, "hands") {
        svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
        return reply(ServerMessage::Error { frame: Some(header.frame), field: e.field, message: e.message });
    }
    if !handle.rate.lock().map_or(false, |mut b| b.take()) {
        svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
        return reply(ServerMessage::Error {
            frame: Some(header.frame),
            field: "rate".into(),
            message: format!("over the limit of {} frames per second per stream", svc.limits.stream_fps),
        });
    }
    let dropped: Vec<u64> = {
        let Ok(mut q) = handle.queue.lock() else { return };
        q.push_back(Pending { header, image, features, arrived: Instant::now() });
        let mut out = Vec::new();
        while q.len() > svc.limits.queue_depth.max(1) {
            if let Some(p) = q.pop_front() {
                out.push(p.header.frame);
            }
        }
        out
    };
    if !dropped.is_empty() {
        let n = dropped.len() as u64;
        svc.metrics.frames_dropped.fetch_add(n, Ordering::Relaxed);
        let total = handle.dropped.fetch_add(n, Ordering::Relaxed) + n;
        reply(ServerMessage::Dropped { frames: dropped, total });
    }
    handle.wake.notify_one();
}

/// The stream's worker: processes queued frames one at a time until the stream stops; a client
/// that ends the stream has its queue processed first.
pub(super) async fn work(svc: Arc<Service>, handle: Arc<StreamHandle>, tx: mpsc::Sender<ServerMessage>) {
    let reply = |m: ServerMessage| {
        if tx.try_send(m).is_err() {
            svc.metrics.replies_dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    loop {
        let reason = handle.stop_reason();
        let finish_queue = matches!(reason.as_deref(), None | Some("client"));
        let next = if finish_queue { handle.queue.lock().ok().and_then(|mut q| q.pop_front()) } else { None };
        let Some(job) = next else {
            if reason.is_some() {
                break;
            }
            handle.wake.notified().await;
            continue;
        };
        let Some(mut state) = handle.state.lock().ok().and_then(|mut s| s.take()) else { break };
        let shared = svc.shared.clone();
        let max_pixels = svc.limits.max_frame_pixels;
        let done = svc
            .compute
            .run(move || {
                let queue_ms = job.arrived.elapsed().as_secs_f64() * 1e3;
                let out = state.process(&shared, &job.header, job.features, &job.image, max_pixels);
                (state, job.header, out, queue_ms)
            })
            .await;
        let Some((state, header, out, queue_ms)) = done else {
            tracing::error!(stream = %handle.id, "a frame's processing panicked; the stream ends");
            handle.stop_with("internal error");
            break;
        };
        if let Ok(mut s) = handle.state.lock() {
            *s = Some(state);
        }
        match out {
            Err(e) => {
                svc.metrics.frames_rejected.fetch_add(1, Ordering::Relaxed);
                reply(ServerMessage::Error { frame: Some(header.frame), field: e.field, message: e.message });
            }
            Ok(o) => {
                svc.metrics.frames_processed.fetch_add(1, Ordering::Relaxed);
                handle.processed.fetch_add(1, Ordering::Relaxed);
                reply(ServerMessage::Observed {
                    frame: header.frame,
                    hands: o.hands,
                    estimated: o.estimated,
                });
                if let Some(k) = o.forecast {
                    let mut latency = k.latency;
                    latency.queue_ms = queue_ms;
                    latency.stages.total_ms += queue_ms;
                    svc.metrics.keyframe(&latency);
                    svc.metrics.forecasts.fetch_add(1, Ordering::Relaxed);
                    handle.forecasts.fetch_add(1, Ordering::Relaxed);
                    reply(ServerMessage::Forecast(Forecast {
                        frame: header.frame,
                        timestamp: header.timestamp,
                        keyframe: k.keyframe,
                        hands: k.hands,
                        skipped: o.skipped,
                        latency,
                    }));
                }
            }
        }
    }
    // Frames still queued when the stream stopped are dropped, and said so.
    let left: Vec<u64> =
        handle.queue.lock().map(|mut q| q.drain(..).map(|p| p.header.frame).collect()).unwrap_or_default();
    if !left.is_empty() {
        let n = left.len() as u64;
        svc.metrics.frames_dropped.fetch_add(n, Ordering::Relaxed);
        let total = handle.dropped.fetch_add(n, Ordering::Relaxed) + n;
        reply(ServerMessage::Dropped { frames: left, total });
    }
    let end = ServerMessage::End {
        processed: handle.processed.load(Ordering::Relaxed),
        dropped: handle.dropped.load(Ordering::Relaxed),
        forecasts: handle.forecasts.load(Ordering::Relaxed),
        reason: handle.stop_reason().unwrap_or_else(|| "client".into()),
    };
    let wait = Limits::duration(svc.limits.send_timeout_s).min(Duration::from_secs(5));
    let _ = tokio::time::timeout(wait, tx.send(end)).await;
}
