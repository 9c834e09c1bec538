//! Forecasts on a user's own video (`madiff predict --video`): decode, track the hands,
//! homographies with the hands masked ([`observe`]), clips at every keyframe and their
//! forecasts ([`forecast`]), then `predictions.json` and an overlay video ([`overlay`]).

pub mod forecast;
pub mod observe;
pub mod overlay;

use candle_core::Device;
use forecast::{forecast_keyframes, keyframes, ForecastOptions, KeyframeForecast, Skipped};
use madiff_experiment::config::FeatureKind;
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::experiment::Experiment;
use madiff_experiment::prepare::observed_length;
use madiff_geometry::PairParams;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What `predict --video` writes as `predictions.json`.
#[derive(Debug, Serialize)]
pub struct VideoPredictions {
    /// The video read.
    pub video: String,
    /// The checkpoint used.
    pub checkpoint: String,
    /// Frame size `[w, h]`.
    pub frame_size: [u32; 2],
    /// Frames decoded.
    pub frames: usize,
    /// Frames with at least one tracked hand.
    pub tracked_frames: usize,
    /// Frames whose homography into the previous frame was estimated (not the identity).
    pub estimated_homographies: usize,
    /// Observed waypoints per forecast (the checkpoint's).
    pub window: usize,
    /// Frames between waypoints.
    pub stride: usize,
    /// Frames between keyframes.
    pub every: usize,
    /// Samples per forecast.
    pub samples: usize,
    /// Median per-stage latency over the forecast keyframes (ms).
    pub median_latency: forecast::Latency,
    /// Every keyframe with a forecast.
    pub keyframes: Vec<KeyframeForecast>,
    /// Keyframes without one, and why.
    pub skipped: Vec<Skipped>,
}

/// Settings of [`predict_video`].
pub struct VideoOptions {
    /// Keyframes, windows and sampling.
    pub forecast: ForecastOptions,
    /// The overlay file name inside the output folder (`overlay.mp4` or `overlay.gif`).
    pub overlay: String,
    /// Egomotion settings.
    pub pair: PairParams,
    /// Folder of the hand models (`None`: the default places of `madiff_vision::hands::model_path`).
    pub models: Option<PathBuf>,
    /// Where the hand models run.
    pub provider: madiff_vision::Provider,
    /// Show progress bars.
    pub progress: bool,
}

/// The feature sources a video can feed (everything but precomputed `.npy` maps).
pub fn video_sources() -> &'static str {
    "backbone, mobilenet_v2, handfeat, onnx, none"
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

/// Runs the whole video pipeline into `out` (`predictions.json` and the overlay); nothing is
/// left in `out` when it fails.
pub fn predict_video(
    checkpoint: &Path,
    video: &Path,
    opts: &VideoOptions,
    out: &Path,
    device: &Device,
) -> Result<VideoPredictions> {
    let file = madiff_experiment::runs::resolve_checkpoint(checkpoint)?;
    let (exp, _) = Experiment::load(&file, device, false)?;
    if exp.cfg.features.source == FeatureKind::Npy {
        return Err(TrainError::input(
            &file,
            "features.source",
            format!(
                "\"npy\" (precomputed maps) cannot be computed from a video; train with one of: {}",
                video_sources()
            ),
        ));
    }
    let f = &opts.forecast;
    if f.every == 0 || f.stride == 0 || f.samples == 0 || !(0.0..=1.0).contains(&f.min_coverage) {
        return Err(TrainError::input(
            video,
            "options",
            "--every, --stride and --samples must be at least 1",
        ));
    }
    if !video.is_file() {
        return Err(TrainError::input(video, "video", "no such file"));
    }
    let mut tracker =
        madiff_vision::hands::load_tracker(opts.models.as_deref(), opts.provider, 1, Default::default())?;
    let window = observed_length(exp.cfg.run.max_len);
    let needed = (window - 1) * f.stride + 1;
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let scratch = tempdir(out)?;
    let result = (|| {
        let bar = madiff_experiment::progress::bar(
            0,
            opts.progress,
            "observe {spinner} {pos} frames {per_sec} {elapsed}",
        );
        // Keep the frame of every keyframe for the feature source.
        let keep = |i: usize| forecast::is_keyframe(i, window, f);
        let obs = observe::observe(video, &mut tracker, &opts.pair, &keep, &scratch, &|_| bar.inc(1))?;
        bar.finish_and_clear();
        let n = obs.frames.len();
        if n < needed {
            return Err(TrainError::input(
                video,
                "frames",
                format!(
                    "{n} frames: a forecast needs {needed} ({window} waypoints, one every {} frames)",
                    f.stride
                ),
            ));
        }
        let tracked = obs.frames.iter().filter(|o| !o.hands.is_empty()).count();
        if tracked == 0 {
            return Err(TrainError::input(
                video,
                "hands",
                format!("no hand was tracked in any of its {n} frames"),
            ));
        }
        let keys = keyframes(n, window, f);
        let bar = madiff_experiment::progress::bar(
            keys.len() as u64,
            opts.progress,
            "forecast {bar:30} {pos}/{len} keyframes {per_sec}",
        );
        let (done, skipped) = forecast_keyframes(&exp, &obs, f, &scratch, &|| bar.inc(1))?;
        bar.finish_and_clear();
        if done.is_empty() {
            return Err(TrainError::input(
                video,
                "hands",
                format!(
                    "no keyframe had a hand seen in {:.0} % of its window ({tracked} of {n} frames tracked)",
                    f.min_coverage * 100.0
                ),
            ));
        }
        let bar = madiff_experiment::progress::bar(
            n as u64,
            opts.progress,
            "overlay {bar:30} {pos}/{len} frames {per_sec}",
        );
        overlay::write_overlay(video, &obs, &done, &out.join(&opts.overlay), &|| bar.inc(1))?;
        bar.finish_and_clear();
        let lat =
            |g: &dyn Fn(&forecast::Latency) -> f64| median(done.iter().map(|k| g(&k.latency)).collect());
        let median_latency = forecast::Latency {
            decode_ms: lat(&|l| l.decode_ms),
            tracking_ms: lat(&|l| l.tracking_ms),
            homography_ms: lat(&|l| l.homography_ms),
            features_ms: lat(&|l| l.features_ms),
            forecast_ms: lat(&|l| l.forecast_ms),
            total_ms: lat(&|l| l.total_ms),
        };
        let preds = VideoPredictions {
            video: video.display().to_string(),
            checkpoint: file.display().to_string(),
            frame_size: [obs.size.0, obs.size.1],
            frames: n,
            tracked_frames: tracked,
            estimated_homographies: obs.frames.iter().filter(|o| o.estimated).count(),
            window,
            stride: f.stride,
            every: f.every,
            samples: f.samples,
            median_latency,
            keyframes: done,
            skipped,
        };
        let json = serde_json::to_vec_pretty(&preds)
            .map_err(|e| TrainError::input_from(out, "json", "cannot be written", e))?;
        madiff_files::write_atomic(&out.join("predictions.json"), &json)?;
        Ok(preds)
    })();
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

/// A fresh scratch folder for the keyframe images, inside `out`.
fn tempdir(out: &Path) -> Result<PathBuf> {
    let d = out.join(format!(".frames-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).map_err(|e| TrainError::io(&d, e))?;
    Ok(d)
}
