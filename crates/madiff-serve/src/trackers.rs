//! The service's hand trackers: one pool of MediaPipe trackers (their ONNX sessions), as many as
//! there are workers, shared by every stream and every predict request. Each stream keeps its own
//! tracks ([`TrackState`]) and lends them to whichever tracker runs its frame, so 64 streams hold
//! as many sessions as the service has workers, not 64, and with [`Trackers::preload`] no frame
//! waits for a model to load.

use crate::pool::SessionPool;
use crate::stream::FrameError;
use madiff_vision::hands::{HandRecord, HandTracker, TrackState, TrackerConfig};
use madiff_vision::Provider;
use std::path::PathBuf;

/// The shared trackers and where they run.
pub struct Trackers {
    pool: SessionPool<HandTracker>,
    provider: Provider,
}

impl Trackers {
    /// At most `sessions` trackers of the models in `models` (`None`: the default places of
    /// `madiff_vision::hands::model_path`) on `provider`, each with `config`. Nothing is loaded
    /// yet.
    pub fn new(models: Option<PathBuf>, provider: Provider, config: TrackerConfig, sessions: usize) -> Self {
        let load = move || {
            madiff_vision::hands::load_tracker(models.as_deref(), provider, 1, config.clone())
                .map_err(|e| e.to_string())
        };
        Self { pool: SessionPool::new(sessions, load), provider }
    }

    /// Loads every tracker now; returns how many there are.
    pub fn preload(&self) -> Result<usize, String> {
        self.pool.preload()
    }

    /// Trackers loaded so far.
    pub fn sessions(&self) -> usize {
        self.pool.loaded()
    }

    /// The most trackers there will be.
    pub fn capacity(&self) -> usize {
        self.pool.capacity()
    }

    /// Where the trackers' models run.
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// The hands of the next frame of the video whose tracks are `state`.
    pub fn track(
        &self,
        state: &mut TrackState,
        rgb: &image::RgbImage,
    ) -> Result<Vec<HandRecord>, FrameError> {
        let out = self
            .pool
            .with(|t| {
                t.swap_state(state);
                let out = madiff_vision::hands::track(t, rgb);
                t.swap_state(state);
                out
            })
            .map_err(|e| {
                FrameError::new(
                    "hands",
                    format!("the frame gives no hand positions and the hand tracker cannot load: {e}"),
                )
            })?;
        out.map(|(h, _)| h).map_err(|e| FrameError::new("hands", e.to_string()))
    }
}
