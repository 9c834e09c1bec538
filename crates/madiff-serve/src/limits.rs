//! The service's limits and the token bucket that enforces its request rates.

use std::time::Instant;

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
    /// Seconds a stream may stay without a connected WebSocket before it is removed.
    pub idle_timeout_s: f64,
    /// Frames of one `POST /v1/predict` request.
    pub max_predict_frames: usize,
    /// Samples one forecast may ask for (a stream's or a predict request's `samples`).
    pub max_samples: usize,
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
        Ok(())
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
            max_predict_frames: 256,
            max_samples: 64,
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
    use std::time::Duration;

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
