//! The service's counters and latency histograms, rendered in the Prometheus text format
//! (`GET /metrics`).

use crate::protocol::StageLatency;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Upper bounds (seconds) of the latency buckets.
pub const BUCKETS: [f64; 14] =
    [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

/// A cumulative histogram of durations.
#[derive(Debug, Default, Clone)]
pub struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

impl Histogram {
    /// Records one duration in seconds.
    pub fn observe(&mut self, secs: f64) {
        for (c, &b) in self.counts.iter_mut().zip(&BUCKETS) {
            if secs <= b {
                *c += 1;
            }
        }
        self.count += 1;
        self.sum += secs;
    }

    /// Observations recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (c, b) in self.counts.iter().zip(&BUCKETS) {
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {c}");
        }
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}", self.count);
        let braces = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
        let _ = writeln!(out, "{name}_sum{braces} {}", self.sum);
        let _ = writeln!(out, "{name}_count{braces} {}", self.count);
    }
}

/// Every metric of the service.
#[derive(Debug, Default)]
pub struct Metrics {
    /// HTTP requests by (route, status).
    requests: Mutex<BTreeMap<(String, u16), u64>>,
    /// Request latency by route.
    request_latency: Mutex<BTreeMap<String, Histogram>>,
    /// Keyframe latency by stage.
    stages: Mutex<BTreeMap<&'static str, Histogram>>,
    /// Frames processed.
    pub frames_processed: AtomicU64,
    /// Frames dropped because newer ones arrived faster than they could be processed.
    pub frames_dropped: AtomicU64,
    /// Frames or messages refused (malformed, wrong size, over a limit).
    pub frames_rejected: AtomicU64,
    /// Forecasts sent.
    pub forecasts: AtomicU64,
    /// Answers not sent because a client did not read them in time.
    pub replies_dropped: AtomicU64,
    /// Streams open now.
    pub active_streams: AtomicU64,
    /// Streams opened since start.
    pub streams_opened: AtomicU64,
    /// Streams ended since start, by the reason of their `end` message.
    streams_ended: Mutex<BTreeMap<String, u64>>,
    /// `POST /v1/predict` requests waiting or running now.
    pub predict_queued: AtomicU64,
    /// `POST /v1/predict` requests refused because the queue was full.
    pub predict_refused: AtomicU64,
    /// `POST /v1/predict` requests whose work was dropped because their client left.
    pub predict_abandoned: AtomicU64,
    /// Hand tracker sessions loaded.
    pub tracker_sessions: AtomicU64,
}

impl Metrics {
    /// Counts one HTTP request on `route` answered with `status` after `secs`.
    pub fn request(&self, route: &str, status: u16, secs: f64) {
        if let Ok(mut m) = self.requests.lock() {
            *m.entry((route.to_string(), status)).or_default() += 1;
        }
        if let Ok(mut m) = self.request_latency.lock() {
            m.entry(route.to_string()).or_default().observe(secs);
        }
    }

    /// Counts one stream ended for `reason`.
    pub fn stream_ended(&self, reason: &str) {
        if let Ok(mut m) = self.streams_ended.lock() {
            *m.entry(reason.to_string()).or_default() += 1;
        }
    }

    /// Streams ended for `reason` so far.
    pub fn streams_ended(&self, reason: &str) -> u64 {
        self.streams_ended.lock().map(|m| m.get(reason).copied().unwrap_or(0)).unwrap_or(0)
    }

    /// Records the stages of one keyframe.
    pub fn keyframe(&self, l: &StageLatency) {
        let Ok(mut m) = self.stages.lock() else { return };
        let s = &l.stages;
        for (stage, ms) in [
            ("queue", l.queue_ms),
            ("decode", s.decode_ms),
            ("tracking", s.tracking_ms),
            ("homography", s.homography_ms),
            ("features", s.features_ms),
            ("forecast", s.forecast_ms),
            ("total", s.total_ms),
        ] {
            m.entry(stage).or_default().observe(ms / 1e3);
        }
    }

    /// Keyframes recorded by [`Metrics::keyframe`].
    pub fn keyframes(&self) -> u64 {
        self.stages.lock().map(|m| m.get("total").map_or(0, Histogram::count)).unwrap_or(0)
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let counter = |out: &mut String, name: &str, help: &str, v: &AtomicU64, kind: &str| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {}",
                v.load(Ordering::Relaxed)
            );
        };
        let _ = writeln!(out, "# HELP madiff_requests_total HTTP requests by route and status.");
        let _ = writeln!(out, "# TYPE madiff_requests_total counter");
        if let Ok(m) = self.requests.lock() {
            for ((route, status), n) in m.iter() {
                let _ = writeln!(out, "madiff_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}");
            }
        }
        let _ = writeln!(out, "# HELP madiff_request_duration_seconds HTTP request latency by route.");
        let _ = writeln!(out, "# TYPE madiff_request_duration_seconds histogram");
        if let Ok(m) = self.request_latency.lock() {
            for (route, h) in m.iter() {
                h.render(&mut out, "madiff_request_duration_seconds", &format!("route=\"{route}\""));
            }
        }
        let _ = writeln!(out, "# HELP madiff_keyframe_stage_seconds Keyframe latency by stage.");
        let _ = writeln!(out, "# TYPE madiff_keyframe_stage_seconds histogram");
        if let Ok(m) = self.stages.lock() {
            for (stage, h) in m.iter() {
                h.render(&mut out, "madiff_keyframe_stage_seconds", &format!("stage=\"{stage}\""));
            }
        }
        counter(
            &mut out,
            "madiff_frames_processed_total",
            "Frames processed.",
            &self.frames_processed,
            "counter",
        );
        counter(
            &mut out,
            "madiff_frames_dropped_total",
            "Frames dropped unprocessed (newer frames arrived faster than they could be processed).",
            &self.frames_dropped,
            "counter",
        );
        counter(
            &mut out,
            "madiff_frames_rejected_total",
            "Frames or messages refused as malformed or over a limit.",
            &self.frames_rejected,
            "counter",
        );
        counter(&mut out, "madiff_forecasts_total", "Forecasts sent.", &self.forecasts, "counter");
        counter(
            &mut out,
            "madiff_replies_dropped_total",
            "Answers not sent because the client did not read them in time.",
            &self.replies_dropped,
            "counter",
        );
        counter(&mut out, "madiff_streams_opened_total", "Streams opened.", &self.streams_opened, "counter");
        counter(&mut out, "madiff_active_streams", "Streams open now.", &self.active_streams, "gauge");
        let _ = writeln!(out, "# HELP madiff_streams_ended_total Streams ended, by reason.");
        let _ = writeln!(out, "# TYPE madiff_streams_ended_total counter");
        if let Ok(m) = self.streams_ended.lock() {
            for (reason, n) in m.iter() {
                let _ = writeln!(out, "madiff_streams_ended_total{{reason=\"{reason}\"}} {n}");
            }
        }
        counter(
            &mut out,
            "madiff_predict_queued",
            "POST /v1/predict requests waiting or running.",
            &self.predict_queued,
            "gauge",
        );
        counter(
            &mut out,
            "madiff_predict_refused_total",
            "POST /v1/predict requests refused with 503: the queue was full.",
            &self.predict_refused,
            "counter",
        );
        counter(
            &mut out,
            "madiff_predict_abandoned_total",
            "POST /v1/predict requests whose work was dropped: their client left.",
            &self.predict_abandoned,
            "counter",
        );
        counter(
            &mut out,
            "madiff_tracker_sessions",
            "Hand tracker sessions loaded (shared by every stream).",
            &self.tracker_sessions,
            "gauge",
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_are_cumulative_and_the_text_format_parses() {
        let m = Metrics::default();
        m.request("/healthz", 200, 0.002);
        m.request("/healthz", 200, 0.3);
        let stages =
            madiff_video::forecast::Latency { total_ms: 120.0, forecast_ms: 80.0, ..Default::default() };
        m.keyframe(&StageLatency { queue_ms: 0.0, stages });
        m.frames_dropped.fetch_add(3, Ordering::Relaxed);
        let text = m.render();
        assert!(text.contains("madiff_requests_total{route=\"/healthz\",status=\"200\"} 2"), "{text}");
        assert!(text.contains("madiff_request_duration_seconds_bucket{route=\"/healthz\",le=\"0.0025\"} 1"));
        assert!(text.contains("madiff_request_duration_seconds_bucket{route=\"/healthz\",le=\"0.5\"} 2"));
        assert!(text.contains("madiff_keyframe_stage_seconds_bucket{stage=\"total\",le=\"0.1\"} 0"));
        assert!(text.contains("madiff_keyframe_stage_seconds_bucket{stage=\"total\",le=\"0.15\"} 1"));
        assert!(text.contains("madiff_frames_dropped_total 3"));
        assert_eq!(m.keyframes(), 1);
        // Every sample line is `name{labels} value` or `name value` with a numeric value.
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            let value = line.rsplit(' ').next().unwrap();
            assert!(value.parse::<f64>().is_ok(), "{line}");
        }
    }
}
