//! H2O-PT, as the USST and MADiff loaders read it: `splits/<split>.txt` sample names,
//! `traj/<sample>.pkl` hand segments; each point is projected into its own frame with that
//! frame's pose (world → camera by inverse(cam2world), u = X·fx/(Z + 1e−6) + cx, v likewise),
//! clipped to [0, W−1] × [0, H−1], floored and divided by (W, H) (canvas Local; not centred —
//! the model maps to [−1, 1]). Segments are cut into 64-frame windows with stride 15
//! (`[ps, ps+63]` while `ps + 63 < k`; a shorter segment is one window of its own length);
//! all left-hand windows of a sample come first, then the right-hand ones.
//!
//! Side files, when present (root-relative video path with `/` → `__`):
//! `motion_feats/video__<sample>.npy` (T, 3, 3) per video, re-anchored to the window start as
//! inverse(H_ps)·H_{ps+j} (as the MADiff H2O loader does); `glip_feats/video__<sample>.npy` rows
//! [ps, pe]; frames from `video/<sample>.mp4`.

use super::{n_obs_for, Split};
use crate::clip::{Canvas, Clip, FrameSource, Hand, Homography};
use crate::error::{read_bytes, DataError};
use crate::features::{glip_handle, read_homographies};
use crate::usst::{read_h2o_trajectory, H2oSegment, Intrinsics};
use madiff_linalg::homography::{compose, invert};
use madiff_linalg::matrix::{inverse, transform_point};
use std::path::Path;

/// `DATA.max_frames` of the H2O configs.
pub const H2O_WINDOW: usize = 64;
/// Window stride.
pub const H2O_STRIDE: usize = 15;

/// The `(start, length)` windows of a `k`-frame segment.
pub fn h2o_windows(k: usize) -> Vec<(usize, usize)> {
    if k == 0 {
        return Vec::new();
    }
    if k < H2O_WINDOW {
        return vec![(0, k)];
    }
    (0..)
        .map(|i| i * H2O_STRIDE)
        .take_while(|ps| ps + H2O_WINDOW - 1 < k)
        .map(|ps| (ps, H2O_WINDOW))
        .collect()
}

/// Project a world point into the pixels of the frame with pose `cam2world`, clip, floor; `None`
/// when the pose is singular or the result is not finite.
pub fn h2o_project(world: [f64; 3], cam2world: &[[f64; 4]; 4], k: &Intrinsics) -> Option<[f64; 2]> {
    let c = transform_point(&inverse(cam2world)?, world);
    let u = c[0] * k.fx / (c[2] + 1e-6) + k.cx;
    let v = c[1] * k.fy / (c[2] + 1e-6) + k.cy;
    if !(u.is_finite() && v.is_finite()) {
        return None;
    }
    Some([u.clamp(0.0, k.width as f64 - 1.0).floor(), v.clamp(0.0, k.height as f64 - 1.0).floor()])
}

fn read_split(path: &Path) -> Result<Vec<String>, DataError> {
    let text =
        String::from_utf8(read_bytes(path)?).map_err(|_| DataError::field(path, "(text)", "not UTF-8"))?;
    let names: Vec<String> =
        text.lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_owned).collect();
    if let Some(bad) = names.iter().find(|n| n.contains('/') || n.contains('\\') || *n == "..") {
        return Err(DataError::field(path, "(line)", format!("`{bad}` is not a sample name")));
    }
    Ok(names)
}

pub(super) fn load(root: &Path, split: Split) -> Result<Vec<Clip>, DataError> {
    let name = match split {
        Split::Train => "train",
        Split::Val => "val",
        Split::Test => "test",
        Split::TestUnseen => return Err(DataError::invalid(root, "H2O-PT has no unseen test split")),
    };
    let samples = read_split(&root.join("splits").join(format!("{name}.txt")))?;
    let mut out = Vec::new();
    for s in samples {
        let pkl = root.join("traj").join(format!("{s}.pkl"));
        let t = read_h2o_trajectory(&pkl)?;
        let motion_path = root.join("motion_feats").join(format!("video__{s}.npy"));
        let motion = if motion_path.is_file() { Some(read_homographies(&motion_path)?) } else { None };
        let visual = root.join("glip_feats").join(format!("video__{s}.npy"));
        let video = root.join("video").join(format!("{s}.mp4"));
        let ctx = Ctx {
            sample: &s,
            pkl: &pkl,
            k: t.intrinsics,
            motion: motion.as_deref(),
            motion_path: &motion_path,
            visual: &visual,
            video: &video,
        };
        for (hand, segs, key) in [(Hand::Left, &t.left, "left_hand"), (Hand::Right, &t.right, "right_hand")] {
            for (si, seg) in segs.iter().enumerate() {
                for (ps, len) in h2o_windows(seg.traj3d.len()) {
                    out.push(ctx.window(hand, seg, &format!("{key}[{si}]"), ps, len)?);
                }
            }
        }
    }
    Ok(out)
}

struct Ctx<'a> {
    sample: &'a str,
    pkl: &'a Path,
    k: Intrinsics,
    motion: Option<&'a [Homography]>,
    motion_path: &'a Path,
    visual: &'a Path,
    video: &'a Path,
}

impl Ctx<'_> {
    fn window(
        &self,
        hand: Hand,
        seg: &H2oSegment,
        field: &str,
        ps: usize,
        len: usize,
    ) -> Result<Clip, DataError> {
        let (w, h) = (self.k.width as f64, self.k.height as f64);
        let mut points = Vec::with_capacity(len);
        for j in ps..ps + len {
            let p = h2o_project(seg.traj3d[j], &seg.cam2world[j], &self.k).ok_or_else(|| {
                DataError::field(
                    self.pkl,
                    format!("{field}.cam2world[{j}]"),
                    "singular pose or non-finite projection",
                )
            })?;
            points.push([(p[0] / w) as f32, (p[1] / h) as f32]);
        }
        let start = seg.start as usize + ps;
        let homographies = match self.motion {
            Some(m) => {
                if m.len() < start + len {
                    return Err(DataError::field(
                        self.motion_path,
                        "(array)",
                        format!("{} homographies, window needs frames {start}..{}", m.len(), start + len),
                    ));
                }
                let base = invert(&m[start]).ok_or_else(|| {
                    DataError::field(
                        self.motion_path,
                        format!("[{start}]"),
                        "singular homography at the window start",
                    )
                })?;
                Some(m[start..start + len].iter().map(|hj| compose(&base, hj)).collect())
            }
            None => None,
        };
        let features =
            if self.visual.is_file() { Some(glip_handle(self.visual, start..start + len)?) } else { None };
        let frames = self.video.is_file().then(|| FrameSource::Video {
            path: self.video.to_path_buf(),
            frames: (start..start + len).collect(),
        });
        let hand_name = match hand {
            Hand::Left => "left",
            Hand::Right => "right",
        };
        Ok(Clip {
            id: format!("{}/{hand_name}/{start}", self.sample),
            hand: Some(hand),
            frame_size: (self.k.width, self.k.height),
            points,
            point_valid: vec![true; len],
            n_obs: n_obs_for(len),
            frame_ids: (start as u32..(start + len) as u32).collect(),
            canvas: Canvas::Local,
            homographies,
            features,
            frames,
            affordance: Vec::new(),
            verb: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_as_the_usst_loader_cuts_them() {
        assert_eq!(h2o_windows(80), vec![(0, 64), (15, 64)]);
        assert_eq!(h2o_windows(70), vec![(0, 64)]);
        assert_eq!(h2o_windows(40), vec![(0, 40)]);
        assert_eq!(h2o_windows(64), vec![(0, 64)]);
        assert_eq!(h2o_windows(79), vec![(0, 64), (15, 64)]);
        assert_eq!(h2o_windows(78), vec![(0, 64)]);
        assert!(h2o_windows(0).is_empty());
    }
}
