//! The HTTP and WebSocket service (`madiff serve`) on tokio + axum.
//!
//! Routes: `POST /v1/streams`, `DELETE /v1/streams/{id}`, `GET /v1/streams/{id}/ws`,
//! `POST /v1/predict`, `GET /healthz`, `GET /metrics`, and the live page at `GET /`.
//!
//! Every stream has a bounded queue of frames waiting to be processed (a newer frame drops the
//! oldest one, counted and reported) and a bounded buffer of answers (a client that does not
//! read loses answers, counted, and never holds up the service). Frames are processed on a fixed
//! pool of `workers` threads ([`ComputePool`]), one at a time per stream.
//!
//! Nothing a client does holds a slot for ever: a stream whose WebSocket never connects (or whose
//! upgrade fails) is removed after the idle timeout; a connected stream ends when its client
//! sends nothing for the idle timeout (`idle`), leaves a ping unanswered past the pong timeout
//! (`pong timeout`) or does not take a message within the send timeout (`send timeout`).
//! `POST /v1/predict` requests wait in a bounded queue (`503` with `Retry-After` beyond), and a
//! request whose client has left is dropped before or between its frames. On shutdown, streams
//! and requests in flight share one grace period; a second signal ends the service at once.

mod routes;
mod session;

pub use routes::ApiError;

use crate::limits::{Limits, TokenBucket};
use crate::metrics::Metrics;
use crate::pool::ComputePool;
use crate::stream::Shared;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::{delete, get, post};
use axum::Router;
use routes::*;
use session::{Socket, StreamHandle};
use std::collections::HashMap;
use std::future::IntoFuture;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot, Notify};

/// What the service is started with.
pub struct ServeConfig {
    /// The model and the tracker settings every stream shares.
    pub shared: Shared,
    /// The checkpoint file (reported by `/healthz`).
    pub checkpoint: PathBuf,
    /// Limits.
    pub limits: Limits,
    /// Frames processed at once over all streams (at least 1).
    pub workers: usize,
    /// Threads of each worker's own pool for the parallel kernels of its frames (at least 1).
    pub worker_threads: usize,
    /// Where streams keep their keyframe images while a forecast reads them.
    pub scratch: PathBuf,
}

/// The running service: what every route and stream shares.
pub struct Service {
    shared: Arc<Shared>,
    checkpoint: PathBuf,
    limits: Limits,
    scratch: PathBuf,
    streams: Mutex<HashMap<String, Arc<StreamHandle>>>,
    metrics: Metrics,
    compute: ComputePool,
    global_rate: Mutex<TokenBucket>,
    next_id: AtomicU64,
    /// `POST /v1/predict` requests holding a place in the queue.
    predict_slots: AtomicUsize,
    sessions: AtomicUsize,
    sessions_done: Notify,
    draining: AtomicBool,
    started: Instant,
}

/// How [`serve`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// Every stream and request finished within the grace period.
    Drained,
    /// The grace period ran out with streams or requests still in flight; they were cut off.
    Deadline,
    /// A second signal came during the drain: everything was cut off at once.
    Forced,
}

/// How often the idle and pong deadlines are checked: a quarter of the shortest, between 10 ms
/// and 1 s.
fn check_period(l: &Limits) -> Duration {
    let shortest = l.idle_timeout_s.min(l.pong_timeout_s);
    Limits::duration(shortest / 4.0).clamp(Duration::from_millis(10), Duration::from_secs(1))
}

impl Service {
    /// A service over `cfg` (nothing listens yet: see [`Service::router`] and [`serve`]); the
    /// error names a limit that cannot be used ([`Limits::validate`]).
    pub fn new(cfg: ServeConfig) -> Result<Arc<Self>, String> {
        cfg.limits.validate().map_err(|(field, m)| format!("limit {field}: {m}"))?;
        let rps = cfg.limits.global_rps;
        Ok(Arc::new(Self {
            shared: Arc::new(cfg.shared),
            checkpoint: cfg.checkpoint,
            scratch: cfg.scratch,
            streams: Mutex::new(HashMap::new()),
            metrics: Metrics::default(),
            compute: ComputePool::new(cfg.workers, cfg.worker_threads),
            global_rate: Mutex::new(TokenBucket::new(rps, rps.max(1.0))),
            next_id: AtomicU64::new(1),
            predict_slots: AtomicUsize::new(0),
            sessions: AtomicUsize::new(0),
            sessions_done: Notify::new(),
            draining: AtomicBool::new(false),
            started: Instant::now(),
            limits: cfg.limits,
        }))
    }

    /// What every stream shares (the model, the trackers).
    pub fn shared(&self) -> &Shared {
        &self.shared
    }

    /// The service's metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// The routes of the service.
    pub fn router(self: &Arc<Self>) -> Router {
        Router::new()
            .route("/", get(page))
            .route("/healthz", get(healthz))
            .route("/metrics", get(metrics))
            .route("/v1/streams", post(create_stream))
            .route("/v1/streams/{id}", delete(delete_stream))
            .route("/v1/streams/{id}/ws", get(open_ws))
            .route("/v1/predict", post(predict_route))
            .fallback(not_found)
            .layer(axum::middleware::from_fn_with_state(self.clone(), count_requests))
            .layer(DefaultBodyLimit::max(self.limits.max_message_bytes))
            .with_state(self.clone())
    }

    /// Stops taking frames and streams, lets every stream finish the frame it is processing,
    /// and waits (at most `grace`) until every stream has said its last message.
    pub async fn drain(&self, grace: Duration) {
        self.drain_until(tokio::time::Instant::now() + grace).await
    }

    async fn drain_until(&self, deadline: tokio::time::Instant) {
        self.draining.store(true, Ordering::SeqCst);
        let handles: Vec<_> = self.streams.lock().map(|m| m.values().cloned().collect()).unwrap_or_default();
        for h in &handles {
            h.stop_with("shutdown");
        }
        while self.sessions.load(Ordering::SeqCst) > 0 {
            let wait = self.sessions_done.notified();
            if self.sessions.load(Ordering::SeqCst) == 0 {
                break;
            }
            if tokio::time::timeout_at(deadline, wait).await.is_err() {
                tracing::warn!(
                    "{} streams still open after the grace period",
                    self.sessions.load(Ordering::SeqCst)
                );
                break;
            }
        }
    }

    /// Removes streams that have had no WebSocket for the idle timeout: never connected, or
    /// whose upgrade failed that long ago.
    fn reap_idle(&self) {
        let timeout = Limits::duration(self.limits.idle_timeout_s);
        let removed: Vec<Arc<StreamHandle>> = match self.streams.lock() {
            Ok(mut m) => {
                let idle: Vec<String> = m
                    .iter()
                    .filter(|(_, h)| {
                        matches!(h.socket.lock().map(|s| *s), Ok(Socket::Waiting(since)) if since.elapsed() >= timeout)
                    })
                    .map(|(id, _)| id.clone())
                    .collect();
                idle.iter().filter_map(|id| m.remove(id)).collect()
            }
            Err(_) => Vec::new(),
        };
        for h in &removed {
            h.stop_with("no socket");
            self.metrics.active_streams.fetch_sub(1, Ordering::SeqCst);
            self.metrics.stream_ended("no socket");
        }
        if !removed.is_empty() {
            tracing::info!("removed {} streams without a WebSocket for {:?}", removed.len(), timeout);
        }
    }

    /// Takes stream `id`'s socket for an upgrade: under the map's lock, so that the reaper
    /// cannot remove the stream between the look-up and the claim.
    fn claim_socket(&self, id: &str) -> Result<Arc<StreamHandle>, ApiError> {
        let m = self
            .streams
            .lock()
            .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "streams", "lock"))?;
        let h = m
            .get(id)
            .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, "id", format!("no stream {id:?}")))?;
        let mut socket = h
            .socket
            .lock()
            .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "socket", "lock"))?;
        match *socket {
            Socket::Waiting(_) => {
                *socket = Socket::Upgrading;
                Ok(h.clone())
            }
            _ => Err(ApiError::new(
                StatusCode::CONFLICT,
                "id",
                format!("stream {id:?} already has a WebSocket"),
            )),
        }
    }

    /// Sets a claimed socket's state (connected, or waiting again after a failed upgrade).
    fn set_socket(&self, h: &StreamHandle, to: Socket) {
        let _map = self.streams.lock();
        if let Ok(mut s) = h.socket.lock() {
            *s = to;
        }
    }

    /// Removes stream `id` from the map, counting it as ended for `reason`.
    fn remove(&self, id: &str, reason: &str) -> Option<Arc<StreamHandle>> {
        let h = self.streams.lock().ok()?.remove(id);
        if h.is_some() {
            self.metrics.active_streams.fetch_sub(1, Ordering::SeqCst);
            self.metrics.stream_ended(reason);
        }
        h
    }
}

/// Serves `service` on `listener`. The first message on `signals` starts the shutdown: streams
/// end (reason `shutdown`), then requests in flight finish, all within `grace` of the signal; a
/// second message ends everything at once. Returns how it ended.
pub async fn serve(
    service: Arc<Service>,
    listener: tokio::net::TcpListener,
    mut signals: mpsc::UnboundedReceiver<()>,
    grace: Duration,
) -> std::io::Result<Stopped> {
    let reaper = {
        let s = service.clone();
        let every = check_period(&s.limits);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                s.reap_idle();
            }
        })
    };
    let (first_tx, first_rx) = oneshot::channel::<()>();
    let (force_tx, force_rx) = oneshot::channel::<()>();
    let listen = tokio::spawn(async move {
        if signals.recv().await.is_some() {
            let _ = first_tx.send(());
            if signals.recv().await.is_some() {
                let _ = force_tx.send(());
            }
        }
        // No more signals can come: never resolve.
        std::future::pending::<()>().await
    });
    let (drained_tx, drained_rx) = oneshot::channel::<tokio::time::Instant>();
    let svc = service.clone();
    let graceful = async move {
        if first_rx.await.is_err() {
            std::future::pending::<()>().await;
        }
        let deadline = tokio::time::Instant::now() + grace;
        tracing::info!("shutting down: draining the open streams (a second signal stops at once)");
        // Streams end first (their sockets are upgraded connections the server does not wait for).
        svc.drain_until(deadline).await;
        let _ = drained_tx.send(deadline);
    };
    let server = axum::serve(listener, service.router()).with_graceful_shutdown(graceful).into_future();
    let cut_off = async move {
        match drained_rx.await {
            Ok(deadline) => tokio::time::sleep_until(deadline).await,
            Err(_) => std::future::pending().await,
        }
    };
    let forced = async move {
        if force_rx.await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    let outcome = tokio::select! {
        r = server => r.map(|_| Stopped::Drained),
        _ = cut_off => {
            tracing::warn!(
                "requests or streams still in flight after the grace period of {:?}: cut off",
                grace
            );
            Ok(Stopped::Deadline)
        }
        _ = forced => {
            tracing::warn!("a second signal: stopping at once");
            Ok(Stopped::Forced)
        }
    };
    reaper.abort();
    listen.abort();
    outcome
}

/// Every SIGTERM and Ctrl-C (SIGINT) from now on, one message each (for [`serve`]). Must be
/// called inside a tokio runtime.
pub fn signals() -> mpsc::UnboundedReceiver<()> {
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, Signal, SignalKind};
            async fn next(s: &mut Option<Signal>) {
                let got = match s {
                    Some(s) => s.recv().await.is_some(),
                    None => false,
                };
                if !got {
                    std::future::pending::<()>().await;
                }
            }
            let mut term = signal(SignalKind::terminate()).ok();
            let mut int = signal(SignalKind::interrupt()).ok();
            loop {
                tokio::select! { _ = next(&mut term) => {}, _ = next(&mut int) => {} }
                if tx.send(()).is_err() {
                    break;
                }
            }
        }
        #[cfg(not(unix))]
        loop {
            if tokio::signal::ctrl_c().await.is_err() || tx.send(()).is_err() {
                break;
            }
        }
    });
    rx
}
