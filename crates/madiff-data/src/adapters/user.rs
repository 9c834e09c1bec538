//! The user layout: a folder with the clip's images and its past hand waypoints.
//!
//! ```text
//! <root>/frames/            images, any names, in name order = frame 0, 1, …   (or)
//! <root>/video.mp4          a video, frames 0-based
//! <root>/waypoints.csv      header `frame,x,y`: frame number, pixel x, pixel y  (or)
//! <root>/waypoints.json     {"frame_size": [w, h], "hand": "right",
//!                            "waypoints": [{"frame": 0, "x": 412.0, "y": 300.5}, …]}
//! <root>/clip.json          optional {"frame_size": [w, h], "hand": "left|right", "id": "…"}
//! ```
//! All waypoints are observed (n_obs = their count, no future); each is in its own frame's
//! pixels (canvas Local). The frame size comes from `clip.json` / `waypoints.json`, else from
//! the first image's header; with a video and no declared size it is an error.

use super::list_dir;
use crate::clip::{Canvas, Clip, FrameSource, Hand};
use crate::csv::Table;
use crate::error::{read_bytes, DataError};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct ClipMeta {
    #[serde(default)]
    frame_size: Option<(u32, u32)>,
    #[serde(default)]
    hand: Option<Hand>,
    #[serde(default)]
    id: Option<String>,
}

#[derive(Deserialize)]
struct Waypoint {
    frame: u32,
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WaypointsJson {
    #[serde(default)]
    frame_size: Option<(u32, u32)>,
    #[serde(default)]
    hand: Option<Hand>,
    waypoints: Vec<Waypoint>,
}

fn json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, DataError> {
    serde_json::from_slice(&read_bytes(path)?).map_err(|source| DataError::Json { path: path.into(), source })
}

const IMAGE_EXT: [&str; 4] = ["jpg", "jpeg", "png", "JPG"];

pub(super) fn load(root: &Path) -> Result<Vec<Clip>, DataError> {
    let meta_path = root.join("clip.json");
    let meta: ClipMeta = if meta_path.is_file() { json(&meta_path)? } else { ClipMeta::default() };
    let csv_path = root.join("waypoints.csv");
    let json_path = root.join("waypoints.json");
    let (src, waypoints, mut frame_size, mut hand) = if csv_path.is_file() {
        let t = Table::read(&csv_path, true)?;
        let (f, x, y) = (t.column("frame")?, t.column("x")?, t.column("y")?);
        let mut w = Vec::new();
        for row in &t.rows {
            w.push(Waypoint {
                frame: t.parse_field(row, f, "frame")?,
                x: t.parse_field(row, x, "x")?,
                y: t.parse_field(row, y, "y")?,
            });
        }
        (csv_path, w, None, None)
    } else if json_path.is_file() {
        let j: WaypointsJson = json(&json_path)?;
        (json_path, j.waypoints, j.frame_size, j.hand)
    } else {
        return Err(DataError::missing(&csv_path, "user waypoints (waypoints.csv or waypoints.json)"));
    };
    if waypoints.is_empty() {
        return Err(DataError::field(&src, "waypoints", "no waypoints"));
    }
    for (i, w) in waypoints.iter().enumerate() {
        if !(w.x.is_finite() && w.y.is_finite()) {
            return Err(DataError::field(&src, format!("waypoints[{i}]"), "non-finite coordinate"));
        }
        if i > 0 && w.frame <= waypoints[i - 1].frame {
            return Err(DataError::field(
                &src,
                format!("waypoints[{i}].frame"),
                "frame numbers must increase",
            ));
        }
    }
    frame_size = meta.frame_size.or(frame_size);
    hand = meta.hand.or(hand);
    let frames_dir = root.join("frames");
    let video = root.join("video.mp4");
    let last = waypoints[waypoints.len() - 1].frame as usize;
    let frames = if frames_dir.is_dir() {
        let files: Vec<PathBuf> = list_dir(&frames_dir)?
            .into_iter()
            .filter(|(n, _)| IMAGE_EXT.iter().any(|e| n.ends_with(&format!(".{e}"))))
            .map(|(_, p)| p)
            .collect();
        if files.len() <= last {
            return Err(DataError::field(
                &src,
                "frame",
                format!("waypoint frame {last}, but {} has {} images", frames_dir.display(), files.len()),
            ));
        }
        if frame_size.is_none() {
            let (w, h) = image::image_dimensions(&files[0])
                .map_err(|e| DataError::field(&files[0], "(image header)", e.to_string()))?;
            frame_size = Some((w, h));
        }
        Some(FrameSource::Files(waypoints.iter().map(|w| files[w.frame as usize].clone()).collect()))
    } else if video.is_file() {
        Some(FrameSource::Video { path: video, frames: waypoints.iter().map(|w| w.frame as usize).collect() })
    } else {
        None
    };
    let (w, h) = frame_size.filter(|s| s.0 > 0 && s.1 > 0).ok_or_else(|| {
        DataError::field(
            &meta_path,
            "frame_size",
            "unknown: give [w, h] in clip.json (needed for a video or no frames)",
        )
    })?;
    let id = meta.id.unwrap_or_else(|| {
        root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "user".into())
    });
    let n = waypoints.len();
    Ok(vec![Clip {
        id,
        hand,
        frame_size: (w, h),
        points: waypoints.iter().map(|p| [(p.x / w as f64) as f32, (p.y / h as f64) as f32]).collect(),
        point_valid: vec![true; n],
        n_obs: n,
        frame_ids: waypoints.iter().map(|p| p.frame).collect(),
        canvas: Canvas::Local,
        homographies: None,
        features: None,
        frames,
        affordance: Vec::new(),
        verb: None,
    }])
}
