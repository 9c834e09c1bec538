//! The service's limits, the checks that keep its durations and rates usable, and the token
//! bucket that enforces its request rates.

use std::time::{Duration, Instant};

/// The longest duration a limit may take, in seconds (about 11.6 days): any longer is taken for
/// a mistake, and every duration stays representable.
pub const MAX_SECONDS: f64 = 1e6;

/// The highest rate a limit may take (per second).
pub const MAX_RATE: f64 = 1e9;

/// The most frames one window of a stream may span (`(window - 1) · stride + 1`), and the
/// longest keyframe interval (`every`): bounds on what a stream keeps in memory.
pub const MAX_WINDOW_SPAN: usize = 256;

/// See [`MAX_WINDOW_SPAN`].
pub const MAX_EVERY: usize = 256;

/// Per-stream and global limits; each is answered with a clear status and JSON error.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Streams open at once (HTTP 503 beyond).
    pub max_streams: usize,
    /// Pixels of one frame (width × height; the frame is refused beyond).
    pub max_frame_pixels: u64,
    /// Bytes of one WebSocket message or HTTP body (HTTP 413 beyond; the socket is closed for
    /// an oversized message).
    pub max_message_bytes: usize,
    /// Frames per second one stream may send (frames beyond are refused, not queued).
    pub stream_fps: f64,
    /// HTTP requests per second over the whole service (HTTP 429 beyond).
    pub global_rps: f64,
    /// Frames waiting per stream; a newer frame drops the oldest waiting one.
    pub queue_depth: usize,
    /// Answers waiting per stream for a client that does not read; beyond, answers are dropped
    /// and counted.
    pub reply_buffer: usize,
    /// Seconds a stream may stay without a connected WebSocket before it is removed, and
    /// seconds a connected stream may go without a message from its client (a frame or a
    /// control message) before it ends (reason `idle`).
    pub idle_timeout_s: f64,
    /// Seconds between two WebSocket pings to a connected client.
    pub ping_interval_s: f64,
    /// Seconds a client has to answer a ping (reason `pong timeout` beyond).
    pub pong_timeout_s: f64,
    /// Seconds one message to a client may take to be sent (reason `send timeout` beyond).
    pub send_timeout_s: f64,
    /// Frames of one `POST /v1/predict` request.
    pub max_predict_frames: usize,
    /// `POST /v1/predict` requests waiting or running at once (HTTP 503 with `Retry-After`
    /// beyond).
    pub predict_queue: usize,
    /// Samples one forecast may ask for (a stream's or a predict request's `samples`).
    pub max_samples: usize,
    /// Hands a client may give in one frame (the tracker's `--max-hands`).
    pub max_hands: usize,
}

/// A duration in seconds as a [`Duration`]: finite, at least 0 (more than 0 unless `zero_ok`)
/// and at most [`MAX_SECONDS`]; the error says which.
pub fn seconds(v: f64, zero_ok: bool) -> Result<Duration, String> {
    let least = if zero_ok { "at least 0" } else { "more than 0" };
    if !v.is_finite() || v < 0.0 || (v == 0.0 && !zero_ok) || v > MAX_SECONDS {
        return Err(format!(
            "{v} seconds: a duration must be a number of seconds {least} and at most {MAX_SECONDS}"
        ));
    }
    Ok(Duration::from_secs_f64(v))
}

/// A rate per second: finite, more than 0 and at most [`MAX_RATE`].
pub fn rate(v: f64) -> Result<f64, String> {
    if !v.is_finite() || v <= 0.0 || v > MAX_RATE {
        return Err(format!("{v}: a rate must be a number more than 0 and at most {MAX_RATE} per second"));
    }
    Ok(v)
}

fn number(s: &str) -> Result<f64, String> {
    s.trim().parse::<f64>().map_err(|_| format!("{s:?} is not a number"))
}

/// Parses a duration in seconds for a command-line flag: see [`seconds`] (0 refused).
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    seconds(v, false).map(|_| v)
}

/// Parses a duration in seconds that may be 0: see [`seconds`].
pub fn parse_seconds_or_zero(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    seconds(v, true).map(|_| v)
}

/// Parses a rate per second for a command-line flag: see [`rate`].
pub fn parse_rate(s: &str) -> Result<f64, String> {
    rate(number(s)?)
}

/// Parses a sending pace in frames per second: 0 (as fast as the connection takes them) or a
/// rate from 0.001 (one frame every 1000 s) to [`MAX_RATE`].
pub fn parse_fps(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v == 0.0 || (v.is_finite() && (1e-3..=MAX_RATE).contains(&v)) {
        Ok(v)
    } else {
        Err(format!("{v}: frames per second must be 0 (as fast as possible) or from 0.001 to {MAX_RATE}"))
    }
}

impl Limits {
    /// Refuses options over these limits, naming the option.
    pub fn check_options(&self, opts: &crate::protocol::StreamOptions) -> Result<(), (String, String)> {
        if opts.samples > self.max_samples {
            return Err((
                "samples".into(),
                format!(
                    "{} samples asked; this service draws at most {} per forecast",
                    opts.samples, self.max_samples
                ),
            ));
        }
        if opts.every > MAX_EVERY {
            return Err((
                "every".into(),
                format!("a keyframe every {} frames: at most every {MAX_EVERY}", opts.every),
            ));
        }
        Ok(())
    }

    /// Checks that every limit is usable: durations and rates as [`seconds`] and [`rate`] take
    /// them, counts at least 1. The error names the limit.
    pub fn validate(&self) -> Result<(), (String, String)> {
        fn named(name: &str) -> impl Fn(String) -> (String, String) + '_ {
            move |m| (name.to_string(), m)
        }
        for (name, v) in [
            ("idle_timeout_s", self.idle_timeout_s),
            ("ping_interval_s", self.ping_interval_s),
            ("pong_timeout_s", self.pong_timeout_s),
            ("send_timeout_s", self.send_timeout_s),
        ] {
            seconds(v, false).map_err(named(name))?;
        }
        rate(self.stream_fps).map_err(named("stream_fps"))?;
        rate(self.global_rps).map_err(named("global_rps"))?;
        for (name, v) in [
            ("max_streams", self.max_streams),
            ("max_message_bytes", self.max_message_bytes),
            ("queue_depth", self.queue_depth),
            ("reply_buffer", self.reply_buffer),
            ("max_predict_frames", self.max_predict_frames),
            ("predict_queue", self.predict_queue),
            ("max_samples", self.max_samples),
            ("max_hands", self.max_hands),
        ] {
            if v == 0 {
                return Err((name.into(), "must be at least 1".into()));
            }
        }
        if self.max_frame_pixels == 0 {
            return Err(("max_frame_pixels".into(), "must be at least 1".into()));
        }
        Ok(())
    }

    /// A duration limit as a [`Duration`] (clamped into range: [`Limits::validate`] refuses
    /// what would need clamping).
    pub fn duration(v: f64) -> Duration {
        Duration::from_secs_f64(if v.is_finite() { v.clamp(0.0, MAX_SECONDS) } else { MAX_SECONDS })
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_streams: 64,
            max_frame_pixels: 1920 * 1080,
            max_message_bytes: 8 << 20,
            stream_fps: 60.0,
            global_rps: 500.0,
            queue_depth: 2,
            reply_buffer: 256,
            idle_timeout_s: 60.0,
            ping_interval_s: 15.0,
            pong_timeout_s: 10.0,
            send_timeout_s: 10.0,
            max_predict_frames: 256,
            predict_queue: 8,
            max_samples: 64,
            max_hands: 2,
        }
    }
}

/// A token bucket: `rate` tokens per second, at most `burst` saved.
#[derive(Debug, Clone)]
pub struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    last: Instant,
}

impl TokenBucket {
    /// A full bucket of `burst` tokens refilled at `rate` per second.
    pub fn new(rate: f64, burst: f64) -> Self {
        Self { rate, burst, tokens: burst, last: Instant::now() }
    }

    /// Takes one token if there is one at `now`.
    pub fn take_at(&mut self, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.last).as_secs_f64();
        self.last = now;
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    /// Takes one token if there is one now.
    pub fn take(&mut self) -> bool {
        self.take_at(Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_rates_are_checked_before_use() {
        for bad in ["inf", "-1", "NaN", "1e300", "x", "0"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_seconds("2.5"), Ok(2.5));
        assert_eq!(parse_seconds_or_zero("0"), Ok(0.0));
        assert!(parse_seconds_or_zero("inf").unwrap_err().contains("at most"));
        for bad in ["-5", "NaN", "0", "inf"] {
            assert!(parse_rate(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_rate("60"), Ok(60.0));
        for bad in ["1e-300", "-1", "NaN", "inf"] {
            assert!(parse_fps(bad).is_err(), "{bad}");
        }
        assert_eq!((parse_fps("0"), parse_fps("8")), (Ok(0.0), Ok(8.0)));
        assert!(Limits::default().validate().is_ok());
        let e = Limits { idle_timeout_s: f64::INFINITY, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.0, "idle_timeout_s");
        let e = Limits { global_rps: -1.0, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.0, "global_rps");
        let e = Limits { queue_depth: 0, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.0, "queue_depth");
        assert_eq!(Limits::duration(f64::INFINITY), Duration::from_secs_f64(MAX_SECONDS));
    }

    #[test]
    fn the_bucket_allows_its_burst_then_its_rate() {
        let t0 = Instant::now();
        let mut b = TokenBucket::new(10.0, 3.0);
        b.last = t0;
        assert!((0..3).all(|_| b.take_at(t0)));
        assert!(!b.take_at(t0));
        // 0.1 s later one token is back, and only one.
        let t1 = t0 + Duration::from_millis(100);
        assert!(b.take_at(t1));
        assert!(!b.take_at(t1));
        // A long pause refills to the burst, not beyond.
        let t2 = t1 + Duration::from_secs(10);
        assert_eq!((0..5).filter(|_| b.take_at(t2)).count(), 3);
    }
}
