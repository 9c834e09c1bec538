//! EgoPAT3D-DT, as the USST and MADiff loaders read it: `trajectory_repair/<scene>/<record>/
//! <clip>.pkl` per clip, the hard-coded seen/unseen splits, truncation to the first 40 frames,
//! n_obs = floor(0.6 n), targets `traj2d / (960, 540)` in each frame's own pixels (canvas
//! Local; not centred — the model subtracts 0.5).
//!
//! Side files, when present: `motion_feats/video_clips_hand__<scene>__<record>__<clip>.npy`
//! (F, 3, 3) f64 homographies frame → first frame; `glip_feats/<same name>` (F, 256, 7, 12) f32;
//! frames from `video_clips_hand/<scene>/<record>/<clip>.mp4` or a folder
//! `video_clips_hand/<scene>/<record>/<clip>/` of `00000.jpg` / `00000.png` (0-based).
//! The test-time hold of future homographies (motion[n_obs..] ← motion[n_obs−1]) is the model's
//! job (`hold_future_motion`), not the loader's: clips carry the true per-frame homographies.

use super::{list_dir, n_obs_for, Split};
use crate::clip::{Canvas, Clip, FrameSource};
use crate::error::DataError;
use crate::features::{glip_handle, read_homographies};
use crate::usst::read_egopat_trajectory;
use std::path::{Path, PathBuf};

/// The 960×540 clip frames the USST release's `traj2d` refers to.
pub const EGOPAT_FRAME: (u32, u32) = (960, 540);
/// `DATA.max_frames` of every USST / MADiff EgoPAT3D-DT config.
pub const EGOPAT_MAX_FRAMES: usize = 40;

/// The seen scenes of EgoPAT3D-DT (USST `src/EgoPAT3DLoader.py`; scene 8 is absent).
pub const EGOPAT_SEEN_SCENES: [u32; 11] = [1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12];
/// The unseen ("novel") scenes of EgoPAT3D-DT, the whole of [`Split::TestUnseen`].
pub const EGOPAT_UNSEEN_SCENES: [u32; 3] = [13, 14, 15];

/// The record numbers of `scene` in `split`, by the hard-coded rules of USST
/// `src/EgoPAT3DLoader.py`: seen scenes train on records 1–7 (1–6 for scenes 3, 5, 6), validate
/// on 8 (7 for 3, 5, 6) and test on 9, 10 (8, 9 for 5, 6); the unseen scenes 13 and 15 use
/// records 1–10, scene 14 records 2–10. Empty when the scene is not part of the split.
pub fn egopat_split_records(split: Split, scene: u32) -> Vec<u32> {
    let short = matches!(scene, 3 | 5 | 6);
    let seen = EGOPAT_SEEN_SCENES.contains(&scene);
    match split {
        Split::Train if seen => (1..=if short { 6 } else { 7 }).collect(),
        Split::Val if seen => vec![if short { 7 } else { 8 }],
        Split::Test if seen => {
            if matches!(scene, 5 | 6) {
                vec![8, 9]
            } else {
                vec![9, 10]
            }
        }
        Split::TestUnseen => match scene {
            13 | 15 => (1..=10).collect(),
            14 => (2..=10).collect(),
            _ => Vec::new(),
        },
        _ => Vec::new(),
    }
}

/// The record number of a record folder name (`bathroomCabinet_1` → 1).
fn record_number(name: &str) -> Option<u32> {
    name.rsplit_once('_').and_then(|(_, n)| n.parse().ok())
}

/// All clips of `split` (hard-coded splits), in scene / record / clip name order.
pub(super) fn load(root: &Path, split: Split) -> Result<Vec<Clip>, DataError> {
    let frame = super::synth::frame_size_of(root)?.unwrap_or(EGOPAT_FRAME);
    egopat_clip_ids(root, split)?.into_iter().map(|(id, pkl)| load_clip(root, &id, &pkl, frame)).collect()
}

/// The `<scene>/<record>/<clip>` ids of `split` (hard-coded splits) and their trajectory
/// pickles, in scene / record / clip name order, from the folder names alone (no file is read).
pub fn egopat_clip_ids(root: &Path, split: Split) -> Result<Vec<(String, PathBuf)>, DataError> {
    let tr = root.join("trajectory_repair");
    if !tr.is_dir() {
        return Err(DataError::missing(&tr, "EgoPAT3D-DT trajectory folder"));
    }
    let mut scenes: Vec<(u32, PathBuf)> =
        list_dir(&tr)?.into_iter().filter_map(|(n, p)| n.parse().ok().map(|s| (s, p))).collect();
    scenes.sort();
    let mut out = Vec::new();
    for (scene, sdir) in scenes {
        let wanted = egopat_split_records(split, scene);
        if wanted.is_empty() || !sdir.is_dir() {
            continue;
        }
        for (rname, rdir) in list_dir(&sdir)? {
            if !record_number(&rname).is_some_and(|r| wanted.contains(&r)) || !rdir.is_dir() {
                continue;
            }
            for (cname, cpath) in list_dir(&rdir)? {
                if let Some(clip) = cname.strip_suffix(".pkl") {
                    out.push((format!("{scene}/{rname}/{clip}"), cpath));
                }
            }
        }
    }
    Ok(out)
}

/// One clip `<scene>/<record>/<clip>` from its trajectory pickle and side files.
pub(super) fn load_clip(root: &Path, id: &str, pkl: &Path, frame: (u32, u32)) -> Result<Clip, DataError> {
    let t = read_egopat_trajectory(pkl)?;
    let n = t.traj2d.len().min(t.num_preserve).min(EGOPAT_MAX_FRAMES);
    if n == 0 {
        return Err(DataError::field(pkl, "traj2d", "no frames"));
    }
    let (w, h) = (frame.0 as f64, frame.1 as f64);
    let points = t.traj2d[..n].iter().map(|p| [(p[0] / w) as f32, (p[1] / h) as f32]).collect();
    let flat = format!("video_clips_hand__{}.npy", id.replace('/', "__"));
    let motion = root.join("motion_feats").join(&flat);
    let homographies = if motion.is_file() {
        let hs = read_homographies(&motion)?;
        if hs.len() < n {
            return Err(DataError::field(
                &motion,
                "(array)",
                format!("{} homographies for a {n}-frame clip", hs.len()),
            ));
        }
        Some(hs[..n].to_vec())
    } else {
        None
    };
    let visual = root.join("glip_feats").join(&flat);
    let features = if visual.is_file() { Some(glip_handle(&visual, 0..n)?) } else { None };
    Ok(Clip {
        id: id.to_owned(),
        hand: None,
        frame_size: frame,
        points,
        point_valid: vec![true; n],
        n_obs: n_obs_for(n),
        frame_ids: (0..n as u32).collect(),
        canvas: Canvas::Local,
        homographies,
        features,
        frames: frame_source(&root.join("video_clips_hand").join(id), n)?,
        affordance: Vec::new(),
        verb: None,
    })
}

/// `<base>.mp4`, else the folder `<base>/` of `00000.jpg|png` frames, else none.
pub(super) fn frame_source(base: &Path, n: usize) -> Result<Option<FrameSource>, DataError> {
    let mut name = base.as_os_str().to_owned();
    name.push(".mp4");
    let mp4 = PathBuf::from(name);
    if mp4.is_file() {
        return Ok(Some(FrameSource::Video { path: mp4, frames: (0..n).collect() }));
    }
    if !base.is_dir() {
        return Ok(None);
    }
    let mut files = Vec::with_capacity(n);
    for i in 0..n {
        let jpg = base.join(format!("{i:05}.jpg"));
        let png = base.join(format!("{i:05}.png"));
        if jpg.is_file() {
            files.push(jpg);
        } else if png.is_file() {
            files.push(png);
        } else {
            return Err(DataError::missing(&jpg, format!("frame {i} of a {n}-frame clip (.jpg or .png)")));
        }
    }
    Ok(Some(FrameSource::Files(files)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_records_follow_the_usst_loader() {
        assert_eq!(egopat_split_records(Split::Train, 1), (1..=7).collect::<Vec<_>>());
        assert_eq!(egopat_split_records(Split::Train, 3), (1..=6).collect::<Vec<_>>());
        assert_eq!(egopat_split_records(Split::Val, 3), vec![7]);
        assert_eq!(egopat_split_records(Split::Test, 3), vec![9, 10]);
        assert_eq!(egopat_split_records(Split::Test, 5), vec![8, 9]);
        assert_eq!(egopat_split_records(Split::Val, 12), vec![8]);
        assert_eq!(egopat_split_records(Split::TestUnseen, 14), (2..=10).collect::<Vec<_>>());
        assert_eq!(egopat_split_records(Split::TestUnseen, 15), (1..=10).collect::<Vec<_>>());
        assert!(egopat_split_records(Split::Train, 8).is_empty());
        assert!(egopat_split_records(Split::Train, 13).is_empty());
        assert!(egopat_split_records(Split::TestUnseen, 12).is_empty());
        for scene in EGOPAT_UNSEEN_SCENES {
            assert!(!EGOPAT_SEEN_SCENES.contains(&scene));
        }
    }
}
