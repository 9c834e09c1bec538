//! Clips a run cannot use, found together before training or evaluation starts.
//!
//! A dataset prepared from low-texture video may hold a few motion files whose homographies
//! are not invertible or send a waypoint to infinity. Rather than stopping on the first such
//! clip, [`prepare_checked`] screens every clip's homographies (already read by the loader) and
//! prepares the rest, collecting every failure; then either all of them are reported in one
//! error, naming each clip, or — with `skip` (`--skip-bad-clips`) — the run goes on with the
//! others and the caller says how many were left out.

use crate::error::{Result, TrainError};
use crate::prepare::{prepare_one, ClipPrepOptions, Prepared};
use madiff_data::{Canvas, Clip};
use madiff_linalg::homography::{apply, invert};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One clip left out of a run, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BadClip {
    /// The clip's id.
    pub id: String,
    /// What is wrong with it (the field at fault and the reason).
    pub reason: String,
}

/// The first problem of a clip's homographies, as `field: reason`, or `None` when every matrix
/// the clip's valid slots use is finite and invertible and maps its waypoint (for per-frame
/// waypoints) to a finite canvas point. Clips without homographies have none.
pub fn motion_problem(clip: &Clip) -> Option<String> {
    let hs = clip.homographies.as_ref()?;
    let n = clip.n_valid();
    if hs.len() < n {
        return Some(format!("homographies: {} matrices for {n} points", hs.len()));
    }
    let (w, h) = clip.frame_size;
    for (k, m) in hs.iter().enumerate().take(n) {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Some(format!("homographies[{k}]: non-finite entry"));
        }
        if invert(m).is_none() {
            return Some(format!("homographies[{k}]: not invertible"));
        }
        if clip.canvas == Canvas::Local {
            let p = clip.points[k];
            let px = [p[0] as f64 * w as f64, p[1] as f64 * h as f64];
            let valid = clip.point_valid.get(k).copied().unwrap_or(false);
            if valid && px.iter().all(|v| v.is_finite()) {
                let q = apply(m, px).filter(|q| q[0].is_finite() && q[1].is_finite());
                if q.is_none() {
                    return Some(format!("homographies[{k}]: maps points[{k}] to infinity"));
                }
            }
        }
    }
    None
}

/// Clips that a run uses, their preparations, and the clips it left out.
#[derive(Debug)]
pub struct Checked {
    /// The usable clips, in their order.
    pub clips: Vec<Clip>,
    /// Their preparations (`index` into [`Checked::clips`]).
    pub prepared: Vec<Prepared>,
    /// The clips left out (empty unless `skip` was given).
    pub left_out: Vec<BadClip>,
}

/// Screens every clip's homographies, prepares the others (in parallel) and collects every
/// clip that failed either step. With failures and without `skip`: one error under `root`,
/// field `split`, listing every bad clip and how to go on without them. With `skip`: the usable
/// clips and the left-out ones.
pub fn prepare_checked(
    clips: Vec<Clip>,
    opts: &ClipPrepOptions,
    root: &Path,
    split: &str,
    skip: bool,
) -> Result<Checked> {
    let outcomes: Vec<std::result::Result<Prepared, String>> = clips
        .par_iter()
        .enumerate()
        .map(|(i, c)| match motion_problem(c) {
            Some(reason) => Err(reason),
            None => prepare_one(i, c, opts).map_err(|e| e.to_string()),
        })
        .collect();
    let mut kept = Vec::with_capacity(clips.len());
    let mut prepared = Vec::with_capacity(clips.len());
    let mut left_out = Vec::new();
    for (clip, outcome) in clips.into_iter().zip(outcomes) {
        match outcome {
            Ok(mut p) => {
                p.index = kept.len();
                kept.push(clip);
                prepared.push(p);
            }
            Err(reason) => left_out.push(BadClip { id: clip.id.clone(), reason }),
        }
    }
    if !left_out.is_empty() && !skip {
        let total = kept.len() + left_out.len();
        let list: Vec<String> = left_out.iter().map(|b| format!("  {}: {}", b.id, b.reason)).collect();
        return Err(TrainError::input(
            root,
            split,
            format!(
                "{} of {total} clips cannot be used:\n{}\npass --skip-bad-clips to go on with the other {}",
                left_out.len(),
                list.join("\n"),
                kept.len()
            ),
        ));
    }
    Ok(Checked { clips: kept, prepared, left_out })
}

#[cfg(test)]
mod tests {
    use super::*;
    use madiff_linalg::homography::IDENTITY;

    fn clip(id: &str, hs: Vec<madiff_data::Homography>) -> Clip {
        let n = hs.len();
        Clip {
            id: id.into(),
            hand: None,
            frame_size: (320, 180),
            points: (0..n).map(|k| [0.2 + 0.01 * k as f32, 0.5]).collect(),
            point_valid: vec![true; n],
            n_obs: n / 2,
            frame_ids: (0..n as u32).collect(),
            canvas: Canvas::Local,
            homographies: Some(hs),
            features: None,
            frames: None,
            affordance: Vec::new(),
            verb: None,
        }
    }

    #[test]
    fn motion_problems_name_the_matrix() {
        let good = clip("a", vec![IDENTITY; 4]);
        assert_eq!(motion_problem(&good), None);
        let mut hs = vec![IDENTITY; 4];
        hs[2] = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]];
        assert_eq!(motion_problem(&clip("b", hs)).as_deref(), Some("homographies[2]: not invertible"));
        let mut hs = vec![IDENTITY; 4];
        hs[1][0][0] = f64::NAN;
        assert_eq!(motion_problem(&clip("c", hs)).as_deref(), Some("homographies[1]: non-finite entry"));
        // Invertible, but the waypoint of frame 3 lies on its horizon.
        let mut hs = vec![IDENTITY; 4];
        let x = (0.2f32 + 0.01 * 3.0) as f64 * 320.0;
        hs[3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / x, 0.0, 1.0]];
        assert!(motion_problem(&clip("d", hs)).unwrap().contains("to infinity"));
        let short = Clip { homographies: Some(vec![IDENTITY; 2]), ..clip("e", vec![IDENTITY; 4]) };
        assert!(motion_problem(&short).unwrap().contains("2 matrices for 4 points"));
    }
}
