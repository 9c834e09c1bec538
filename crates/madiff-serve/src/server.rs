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

use crate::limits::{Limits, TokenBucket};
use crate::metrics::Metrics;
use crate::pool::ComputePool;
use crate::predict::{predict, PredictRequest};
use crate::protocol::{
    decode_frame, ClientControl, ErrorBody, Forecast, FrameHeader, ServerMessage, StreamCreated,
    StreamOptions,
};
use crate::stream::{scratch_dir, Shared, StreamState};
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, MatchedPath, Path as UrlPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use futures_util::{SinkExt, StreamExt};
use std::collections::{HashMap, VecDeque};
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

/// A frame waiting in a stream's queue.
struct Pending {
    header: FrameHeader,
    /// The image bytes (the message after its header and feature map).
    image: Bytes,
    /// The client's feature map of the frame, where it sent one.
    features: Option<Vec<f32>>,
    arrived: Instant,
}

/// Where a stream's WebSocket stands. Changed only under the lock of the service's stream map, so
/// that the reaper and an upgrade never race (see [`Service::claim_socket`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Socket {
    /// No socket since this instant: none yet, or its upgrade failed.
    Waiting(Instant),
    /// An upgrade was answered and has not completed yet.
    Upgrading,
    /// Connected.
    Connected,
}

/// A stream's handle, shared by its WebSocket session, its worker and the routes.
struct StreamHandle {
    id: String,
    queue: Mutex<VecDeque<Pending>>,
    wake: Notify,
    /// Set when the stream must stop: the reason given in its last message.
    stop: Mutex<Option<String>>,
    stopped: Notify,
    socket: Mutex<Socket>,
    /// When the oldest unanswered ping was sent.
    ping_sent: Mutex<Option<Instant>>,
    rate: Mutex<TokenBucket>,
    processed: AtomicU64,
    dropped: AtomicU64,
    forecasts: AtomicU64,
    state: Mutex<Option<StreamState>>,
}

impl StreamHandle {
    fn stop_with(&self, reason: &str) {
        if let Ok(mut s) = self.stop.lock() {
            s.get_or_insert_with(|| reason.to_string());
        }
        self.stopped.notify_waiters();
        self.wake.notify_one();
    }

    fn stop_reason(&self) -> Option<String> {
        self.stop.lock().ok().and_then(|s| s.clone())
    }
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

/// An error answer: a status and the JSON body `{"error", "field"}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    body: ErrorBody,
    /// Seconds after which the client may try again (the `Retry-After` header).
    retry_after: Option<u64>,
}

impl ApiError {
    /// An error with `status` about `field`.
    pub fn new(status: StatusCode, field: &str, error: impl Into<String>) -> Self {
        Self { status, body: ErrorBody { error: error.into(), field: field.into() }, retry_after: None }
    }

    /// The same error, telling the client to try again after `secs` seconds.
    pub fn retry_after(mut self, secs: u64) -> Self {
        self.retry_after = Some(secs);
        self
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut resp = (self.status, Json(self.body)).into_response();
        if let Some(s) = self.retry_after {
            resp.headers_mut().insert(header::RETRY_AFTER, header::HeaderValue::from(s));
        }
        resp
    }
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

async fn count_requests(State(svc): State<Arc<Service>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let t = Instant::now();
    let limited =
        route != "/healthz" && route != "/metrics" && !svc.global_rate.lock().map_or(true, |mut b| b.take());
    let resp = if limited {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "rate",
            format!("over the service's limit of {} requests per second", svc.limits.global_rps),
        )
        .into_response()
    } else {
        next.run(req).await
    };
    svc.metrics.request(&route, resp.status().as_u16(), t.elapsed().as_secs_f64());
    resp
}

async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "path", "no such route")
}

async fn page() -> Html<&'static str> {
    Html(crate::page::INDEX_HTML)
}

async fn healthz(State(svc): State<Arc<Service>>) -> Json<serde_json::Value> {
    let status = if svc.draining.load(Ordering::SeqCst) { "draining" } else { "ok" };
    Json(serde_json::json!({
        "status": status,
        "checkpoint": svc.checkpoint.display().to_string(),
        "window": madiff_experiment::prepare::observed_length(svc.shared.exp.cfg.run.max_len),
        "streams": svc.metrics.active_streams.load(Ordering::SeqCst),
        "uptime_s": svc.started.elapsed().as_secs_f64(),
    }))
}

async fn metrics(State(svc): State<Arc<Service>>) -> impl IntoResponse {
    svc.metrics.tracker_sessions.store(svc.shared.trackers.sessions() as u64, Ordering::Relaxed);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], svc.metrics.render())
}

/// Parses a JSON body (an empty body is `{}`), naming the field at fault; a body the server could
/// not take (over the size limit) gets its status as a JSON error too.
fn parse_body<T: serde::de::DeserializeOwned>(
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<T, ApiError> {
    let body = body.map_err(|e| ApiError::new(e.status(), "body", e.body_text()))?;
    crate::protocol::parse_json(&body).map_err(|(field, m)| ApiError::new(StatusCode::BAD_REQUEST, &field, m))
}

async fn create_stream(
    State(svc): State<Arc<Service>>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<Response, ApiError> {
    if svc.draining.load(Ordering::SeqCst) {
        return Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "service", "shutting down"));
    }
    let opts: StreamOptions = parse_body(body)?;
    svc.limits.check_options(&opts).map_err(|(f, m)| ApiError::new(StatusCode::BAD_REQUEST, &f, m))?;
    let n = svc.next_id.fetch_add(1, Ordering::SeqCst);
    let id = format!("s{n}");
    let shared = svc.shared.clone();
    let dir = scratch_dir(&svc.scratch, &id);
    let o = opts.clone();
    let state = tokio::task::spawn_blocking(move || StreamState::new(&shared, o, dir, true))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "stream", e.to_string()))?
        .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, &e.field, e.message))?;
    let created = StreamCreated {
        ws: format!("/v1/streams/{id}/ws"),
        id: id.clone(),
        window: state.window(),
        first_keyframe: state.first_keyframe(),
        options: opts,
    };
    let handle = Arc::new(StreamHandle {
        id: id.clone(),
        rate: Mutex::new(TokenBucket::new(svc.limits.stream_fps, svc.limits.stream_fps.max(1.0))),
        queue: Mutex::new(VecDeque::new()),
        wake: Notify::new(),
        stop: Mutex::new(None),
        stopped: Notify::new(),
        socket: Mutex::new(Socket::Waiting(Instant::now())),
        ping_sent: Mutex::new(None),
        processed: AtomicU64::new(0),
        dropped: AtomicU64::new(0),
        forecasts: AtomicU64::new(0),
        state: Mutex::new(Some(state)),
    });
    {
        let mut m = svc
            .streams
            .lock()
            .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "streams", "lock"))?;
        if m.len() >= svc.limits.max_streams {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "streams",
                format!("{} streams open: the limit is {}", m.len(), svc.limits.max_streams),
            ));
        }
        m.insert(id.clone(), handle);
    }
    svc.metrics.active_streams.fetch_add(1, Ordering::SeqCst);
    svc.metrics.streams_opened.fetch_add(1, Ordering::SeqCst);
    tracing::info!(stream = %id, "stream created");
    Ok((StatusCode::CREATED, Json(created)).into_response())
}

async fn delete_stream(
    State(svc): State<Arc<Service>>,
    UrlPath(id): UrlPath<String>,
) -> Result<StatusCode, ApiError> {
    match svc.remove(&id, "deleted") {
        Some(h) => {
            h.stop_with("deleted");
            Ok(StatusCode::NO_CONTENT)
        }
        None => Err(ApiError::new(StatusCode::NOT_FOUND, "id", format!("no stream {id:?}"))),
    }
}

async fn open_ws(
    State(svc): State<Arc<Service>>,
    UrlPath(id): UrlPath<String>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    if !svc.streams.lock().is_ok_and(|m| m.contains_key(&id)) {
        return Err(ApiError::new(StatusCode::NOT_FOUND, "id", format!("no stream {id:?}")));
    }
    if svc.draining.load(Ordering::SeqCst) {
        return Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "service", "shutting down"));
    }
    let ws = ws.map_err(|e| ApiError::new(e.status(), "upgrade", format!("not a WebSocket request: {e}")))?;
    let handle = svc.claim_socket(&id)?;
    svc.sessions.fetch_add(1, Ordering::SeqCst);
    let max = svc.limits.max_message_bytes;
    Ok(ws
        .max_message_size(max)
        .max_frame_size(max)
        .on_failed_upgrade({
            let (svc, handle) = (svc.clone(), handle.clone());
            move |e| {
                // The stream waits for a socket again, and is reaped after the idle timeout.
                tracing::info!(stream = %handle.id, "WebSocket upgrade failed: {e}");
                svc.set_socket(&handle, Socket::Waiting(Instant::now()));
                end_session(&svc);
            }
        })
        .on_upgrade(move |socket| async move {
            svc.set_socket(&handle, Socket::Connected);
            session(svc.clone(), handle, socket).await;
            end_session(&svc);
        }))
}

fn end_session(svc: &Service) {
    svc.sessions.fetch_sub(1, Ordering::SeqCst);
    svc.sessions_done.notify_waiters();
}

/// One stream's WebSocket: a reader that queues frames and watches the idle and pong
/// deadlines, a worker that processes them, a writer that sends the answers and the pings, each
/// within the send timeout.
async fn session(svc: Arc<Service>, handle: Arc<StreamHandle>, socket: WebSocket) {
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

/// Queues a frame message, or answers why it is refused.
fn accept_frame(svc: &Service, handle: &StreamHandle, data: Bytes, tx: &mpsc::Sender<ServerMessage>) {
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
async fn work(svc: Arc<Service>, handle: Arc<StreamHandle>, tx: mpsc::Sender<ServerMessage>) {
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

/// A place in the predict queue, given back on drop.
struct PredictSlot<'a>(&'a Service);

impl<'a> PredictSlot<'a> {
    fn take(svc: &'a Service) -> Option<Self> {
        let limit = svc.limits.predict_queue;
        svc.predict_slots
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| (n < limit).then_some(n + 1))
            .ok()?;
        svc.metrics.predict_queued.fetch_add(1, Ordering::Relaxed);
        Some(Self(svc))
    }
}

impl Drop for PredictSlot<'_> {
    fn drop(&mut self) {
        self.0.predict_slots.fetch_sub(1, Ordering::SeqCst);
        self.0.metrics.predict_queued.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A predict request's work as its handler sees it: dropped with the handler (the client has
/// left) before the work is done, it marks the work cancelled and frees the request's body, so
/// that a worker never starts it and stops it between frames.
struct PredictWork {
    cancelled: Arc<AtomicBool>,
    request: Arc<Mutex<Option<PredictRequest>>>,
    done: bool,
}

impl Drop for PredictWork {
    fn drop(&mut self) {
        if !self.done {
            self.cancelled.store(true, Ordering::SeqCst);
            if let Ok(mut r) = self.request.lock() {
                r.take();
            }
        }
    }
}

async fn predict_route(
    State(svc): State<Arc<Service>>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    if svc.draining.load(Ordering::SeqCst) {
        return Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "service", "shutting down"));
    }
    let req: PredictRequest = parse_body(body)?;
    if req.frame_count() > svc.limits.max_predict_frames {
        return Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "frames",
            format!("{} frames: the limit is {}", req.frame_count(), svc.limits.max_predict_frames),
        ));
    }
    let Some(slot) = PredictSlot::take(&svc) else {
        svc.metrics.predict_refused.fetch_add(1, Ordering::Relaxed);
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "queue",
            format!(
                "{} predict requests waiting or running: the limit is {} (--predict-queue)",
                svc.limits.predict_queue, svc.limits.predict_queue
            ),
        )
        .retry_after(1));
    };
    let mut work = PredictWork {
        cancelled: Arc::new(AtomicBool::new(false)),
        request: Arc::new(Mutex::new(Some(req))),
        done: false,
    };
    let job = {
        let (svc, cancelled, request) = (svc.clone(), work.cancelled.clone(), work.request.clone());
        let dir =
            scratch_dir(&svc.scratch, &format!("predict-{}", svc.next_id.fetch_add(1, Ordering::SeqCst)));
        move || {
            let Some(req) = request.lock().ok().and_then(|mut r| r.take()) else {
                svc.metrics.predict_abandoned.fetch_add(1, Ordering::Relaxed);
                return None;
            };
            let out = predict(&svc.shared, req, &svc.limits, dir, &|| cancelled.load(Ordering::SeqCst));
            if cancelled.load(Ordering::SeqCst) {
                svc.metrics.predict_abandoned.fetch_add(1, Ordering::Relaxed);
            }
            Some(out)
        }
    };
    let out = svc.compute.run(job).await;
    work.done = true;
    drop(slot);
    let out = out.flatten().ok_or_else(|| {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "predict", "the request's work failed")
    })?;
    match out {
        Ok(f) => {
            svc.metrics.keyframe(&f.latency);
            svc.metrics.forecasts.fetch_add(1, Ordering::Relaxed);
            Ok(Json(serde_json::to_value(f).unwrap_or_default()))
        }
        Err(e) => Err(ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, &e.field, e.message)),
    }
}
