//! A bounded load test: N concurrent streams of the same frames at a set pace against one
//! service, each stopping by itself at the end of its frames; latency percentiles per stage,
//! throughput, and drops.

use crate::client::{ClientError, EncodedVideo, ServiceClient, StreamReport};
use crate::protocol::{ServerMessage, StreamOptions};
use serde::Serialize;
use std::time::Instant;

/// p50 / p99 of one quantity (ms).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    /// Of `v` (nearest rank); zeros when empty.
    pub fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[(((q * v.len() as f64).ceil() as usize).max(1) - 1).min(v.len() - 1)];
        Self { p50: rank(0.5), p99: rank(0.99), max: v[v.len() - 1] }
    }
}

/// What a load test measured.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    /// Concurrent streams.
    pub streams: usize,
    /// Frames per second each stream sent.
    pub fps: f64,
    /// Keyframes per second each stream asked for (fps / every).
    pub keyframes_per_s: f64,
    /// Frame size.
    pub frame_size: [u32; 2],
    /// Frames sent in all.
    pub sent: usize,
    /// Frames processed in all.
    pub processed: usize,
    /// Frames dropped in all.
    pub dropped: usize,
    /// Forecasts received in all.
    pub forecasts: usize,
    /// Keyframes the streams asked for in all (keyframes of the frames sent).
    pub keyframes_asked: usize,
    /// Wall time of the test (s).
    pub wall_s: f64,
    /// Forecasts per second over all streams.
    pub forecasts_per_s: f64,
    /// Keyframe latency by stage as the service measured it (ms).
    pub stages: Vec<(String, Percentiles)>,
    /// From sending a keyframe to receiving its forecast, as the client measured it (ms).
    pub round_trip: Percentiles,
    /// Whether every stream got back exactly its own frames, each once, in order, each either
    /// processed or dropped.
    pub frames_accounted: bool,
    /// Error messages received.
    pub errors: usize,
}

/// Checks one stream's answers: every frame it sent was processed, dropped or refused, exactly
/// once, and the service's frame numbers are the stream's own (0..sent), processed ones in order.
pub fn frames_accounted(r: &StreamReport) -> bool {
    let mut seen = vec![0u32; r.sent];
    let refused = r.errors.iter().filter_map(|e| match e {
        ServerMessage::Error { frame: Some(f), .. } => Some(f),
        _ => None,
    });
    for &f in r.observed.iter().chain(&r.dropped).chain(refused) {
        match seen.get_mut(f as usize) {
            Some(c) => *c += 1,
            None => return false,
        }
    }
    let ordered = r.observed.windows(2).all(|w| w[0] < w[1]);
    let ended = matches!(&r.end, Some(ServerMessage::End { processed, dropped, .. })
        if *processed as usize == r.observed.len() && *dropped as usize == r.dropped.len());
    ordered && ended && seen.iter().all(|&c| c == 1)
}

/// Runs `streams` concurrent streams of `video` at `fps` against the service at `server`.
pub async fn run_load(
    server: &str,
    opts: &StreamOptions,
    video: &EncodedVideo,
    streams: usize,
    fps: f64,
) -> Result<(LoadReport, Vec<StreamReport>), ClientError> {
    let client = ServiceClient::new(server);
    let t = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..streams {
        let (c, o, v) = (client.clone(), opts.clone(), video.clone());
        tasks.push(tokio::spawn(async move { c.stream(&o, &v, fps, None, &mut |_| {}).await }));
    }
    let mut reports = Vec::new();
    for task in tasks {
        let r =
            task.await.map_err(|e| ClientError::Service { url: server.into(), message: e.to_string() })??;
        reports.push(r);
    }
    let wall_s = t.elapsed().as_secs_f64();
    let all = |f: &dyn Fn(&crate::protocol::StageLatency) -> f64| {
        Percentiles::of(reports.iter().flat_map(|r| r.forecasts.iter().map(|k| f(&k.latency))).collect())
    };
    let stages = vec![
        ("queue".to_string(), all(&|l| l.queue_ms)),
        ("decode".to_string(), all(&|l| l.stages.decode_ms)),
        ("tracking".to_string(), all(&|l| l.stages.tracking_ms)),
        ("homography".to_string(), all(&|l| l.stages.homography_ms)),
        ("features".to_string(), all(&|l| l.stages.features_ms)),
        ("forecast".to_string(), all(&|l| l.stages.forecast_ms)),
        ("total".to_string(), all(&|l| l.stages.total_ms)),
    ];
    let forecasts: usize = reports.iter().map(|r| r.forecasts.len()).sum();
    let every = opts.every.max(1);
    let keyframes_asked = reports
        .iter()
        .map(|r| if r.sent >= r.first_keyframe { (r.sent - r.first_keyframe) / every + 1 } else { 0 })
        .sum::<usize>();
    let report = LoadReport {
        streams,
        fps,
        keyframes_per_s: fps / opts.every.max(1) as f64,
        frame_size: [video.size.0, video.size.1],
        sent: reports.iter().map(|r| r.sent).sum(),
        processed: reports.iter().map(|r| r.observed.len()).sum(),
        dropped: reports.iter().map(|r| r.dropped.len()).sum(),
        forecasts,
        keyframes_asked,
        wall_s,
        forecasts_per_s: forecasts as f64 / wall_s.max(1e-9),
        stages,
        round_trip: Percentiles::of(reports.iter().flat_map(|r| r.round_trip_ms.iter().copied()).collect()),
        frames_accounted: reports.iter().all(frames_accounted),
        errors: reports.iter().map(|r| r.errors.len()).sum(),
    };
    Ok((report, reports))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let p = Percentiles::of((1..=100).map(f64::from).collect());
        assert_eq!((p.p50, p.p99, p.max), (50.0, 99.0, 100.0));
        assert_eq!(Percentiles::of(vec![]).p99, 0.0);
        assert_eq!(Percentiles::of(vec![3.0]).p50, 3.0);
    }

    #[test]
    fn a_frame_lost_twice_seen_or_foreign_is_caught() {
        let end = |p: u64, d: u64| {
            Some(ServerMessage::End { processed: p, dropped: d, forecasts: 0, reason: "client".into() })
        };
        let ok = StreamReport {
            sent: 4,
            observed: vec![0, 2, 3],
            dropped: vec![1],
            end: end(3, 1),
            ..Default::default()
        };
        assert!(frames_accounted(&ok));
        let lost = StreamReport { observed: vec![0, 2], end: end(2, 1), ..ok.clone() };
        assert!(!frames_accounted(&lost));
        let twice = StreamReport { observed: vec![0, 1, 2, 3], end: end(4, 1), ..ok.clone() };
        assert!(!frames_accounted(&twice));
        let foreign = StreamReport { observed: vec![0, 2, 9], end: end(3, 1), ..ok.clone() };
        assert!(!frames_accounted(&foreign));
        let unordered = StreamReport { observed: vec![0, 3, 2], end: end(3, 1), ..ok.clone() };
        assert!(!frames_accounted(&unordered));
        let no_end = StreamReport { end: None, ..ok };
        assert!(!frames_accounted(&no_end));
    }
}
