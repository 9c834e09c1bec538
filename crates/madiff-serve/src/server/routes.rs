//! The routes: streams created, deleted and upgraded to WebSockets, `POST /v1/predict` with its
//! bounded queue, `/healthz`, `/metrics`, the live page, and the error answers.

use super::session::{end_session, session, Socket, StreamHandle};
use super::Service;
use crate::limits::TokenBucket;
use crate::predict::{predict, PredictRequest};
use crate::protocol::{ErrorBody, StreamCreated, StreamOptions};
use crate::stream::{scratch_dir, StreamState};
use axum::body::Bytes;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{MatchedPath, Path as UrlPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Response};
use axum::Json;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::Notify;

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

pub(super) async fn count_requests(State(svc): State<Arc<Service>>, req: Request, next: Next) -> Response {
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

pub(super) async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "path", "no such route")
}

pub(super) async fn page() -> Html<&'static str> {
    Html(crate::page::INDEX_HTML)
}

pub(super) async fn healthz(State(svc): State<Arc<Service>>) -> Json<serde_json::Value> {
    let status = if svc.draining.load(Ordering::SeqCst) { "draining" } else { "ok" };
    Json(serde_json::json!({
        "status": status,
        "checkpoint": svc.checkpoint.display().to_string(),
        "window": madiff_experiment::prepare::observed_length(svc.shared.exp.cfg.run.max_len),
        "streams": svc.metrics.active_streams.load(Ordering::SeqCst),
        "uptime_s": svc.started.elapsed().as_secs_f64(),
    }))
}

pub(super) async fn metrics(State(svc): State<Arc<Service>>) -> impl IntoResponse {
    svc.metrics.tracker_sessions.store(svc.shared.trackers.sessions() as u64, Ordering::Relaxed);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], svc.metrics.render())
}

/// Parses a JSON body (an empty body is `{}`), naming the field at fault; a body the server could
/// not take (over the size limit) gets its status as a JSON error too.
pub(super) fn parse_body<T: serde::de::DeserializeOwned>(
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<T, ApiError> {
    let body = body.map_err(|e| ApiError::new(e.status(), "body", e.body_text()))?;
    crate::protocol::parse_json(&body).map_err(|(field, m)| ApiError::new(StatusCode::BAD_REQUEST, &field, m))
}

pub(super) async fn create_stream(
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

pub(super) async fn delete_stream(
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

pub(super) async fn open_ws(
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

/// A place in the predict queue, given back on drop.
pub(super) struct PredictSlot<'a>(&'a Service);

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
pub(super) struct PredictWork {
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

pub(super) async fn predict_route(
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
