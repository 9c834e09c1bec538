//! The second pass: every frame of the video again, with the latest keyframe's forecasts
//! carried into it by the egomotion since (past red, samples faint, mean bold, hotspot heat),
//! and the frame number and that keyframe's latency in a corner; encoded as MP4 or GIF.

use super::forecast::{between, KeyframeForecast};
use super::observe::Observation;
use madiff_experiment::error::{Result, TrainError};
use madiff_linalg::homography::{apply, invert};
use madiff_viz::{overlay_size, render_overlay, OverlayLayers, VideoWriter};
use std::path::Path;

/// Writes the overlay video of `video` to `out` (GIF when it ends in `.gif`); returns its
/// frame count. `progress` is called after each frame.
pub fn write_overlay(
    video: &Path,
    obs: &Observation,
    forecasts: &[KeyframeForecast],
    out: &Path,
    progress: &dyn Fn(),
) -> Result<usize> {
    let (w, h) = obs.size;
    let (ow, oh) = overlay_size(w, h);
    let fps = obs.fps.unwrap_or(30.0);
    let viz = |e: madiff_viz::VizError| TrainError::input(out, "overlay", e.to_string());
    let mut writer = VideoWriter::create(out, ow, oh, fps).map_err(viz)?;
    let mut reader = madiff_geometry::frames::open(video)?;
    let mut next = 0usize;
    let mut index = 0usize;
    while let Some(rgb) = reader.next_rgb() {
        let rgb = rgb?;
        if index >= obs.frames.len() {
            return Err(TrainError::input(
                video,
                "frames",
                format!("decoded {} frames the second time, {} the first", index + 1, obs.frames.len()),
            ));
        }
        while next < forecasts.len() && forecasts[next].frame <= index {
            next += 1;
        }
        let current = next.checked_sub(1).map(|i| &forecasts[i]);
        let mut img = None;
        if let Some(kf) = current {
            // Keyframe pixels → this frame's: the inverse of (this frame → keyframe).
            let carry = invert(&between(obs, kf.frame, index)).unwrap_or(madiff_linalg::homography::IDENTITY);
            let norm = |p: &[f32; 2]| -> [f32; 2] {
                let q = apply(&carry, [p[0] as f64, p[1] as f64]).unwrap_or([p[0] as f64, p[1] as f64]);
                [(q[0] / w as f64) as f32, (q[1] / h as f64) as f32]
            };
            let caption = format!("frame {index} · keyframe {} · {:.0} ms", kf.frame, kf.latency.total_ms);
            for hand in &kf.hands {
                let past: Vec<[f32; 2]> = hand.past.iter().map(norm).collect();
                let samples: Vec<Vec<[f32; 2]>> =
                    hand.samples.iter().map(|s| s.iter().map(norm).collect()).collect();
                let mean: Vec<[f32; 2]> = hand.mean.iter().map(norm).collect();
                let mut heat = [[0f32; 32]; 32];
                if index == kf.frame {
                    for (r, row) in hand.hotspot.iter().enumerate().take(32) {
                        for (c, v) in row.iter().enumerate().take(32) {
                            heat[r][c] = *v;
                        }
                    }
                }
                let layers = OverlayLayers {
                    past: &past,
                    samples: &samples,
                    mean: &mean,
                    truth: None,
                    heatmap: (index == kf.frame).then_some(&heat),
                    caption: Some(&caption),
                };
                let base = img.take().unwrap_or_else(|| rgb.clone());
                img = Some(render_overlay(out, &base, &layers).map_err(viz)?);
            }
        }
        let img = match img {
            Some(i) => i,
            None => {
                let caption = format!("frame {index}");
                let layers = OverlayLayers {
                    past: &[],
                    samples: &[],
                    mean: &[],
                    truth: None,
                    heatmap: None,
                    caption: Some(&caption),
                };
                render_overlay(out, &rgb, &layers).map_err(viz)?
            }
        };
        writer.push(&img).map_err(viz)?;
        index += 1;
        progress();
    }
    writer.finish().map_err(viz)
}
