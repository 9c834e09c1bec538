//! Clips → the padded, centred arrays a batch is cut from, computed once per run.
//!
//! Coordinates: the model sees `x − o_x, y − o_y` of the normalised `[0,1]` waypoints, with the
//! origin `o` the canvas centre (0.5, 0.5: the official EgoPAT3D-DT centring, the default) or the
//! clip's last observed waypoint (`run.origin`), and predictions are shifted back by `+o`
//! before evaluation. Padding slots hold zeros (waypoints and homographies), as the
//! official loaders pad.

use crate::config::{MotionUnits, Origin};
use crate::error::{Result, TrainError};
use madiff_data::{Canvas, Clip, FrameSource, Homography};
use rayon::prelude::*;
use std::path::Path;

/// One clip ready for batching.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Index of the clip in the list it was prepared from.
    pub index: usize,
    /// Valid slots used (≤ the padded length).
    pub n_valid: usize,
    /// Observed slots.
    pub n_obs: usize,
    /// (L, 2) waypoints relative to `origin`, zero padded.
    pub traj: Vec<f32>,
    /// (L, 3, 3) homographies frame → canvas, zero padded.
    pub motion: Vec<f32>,
    /// (3, h, w) RGB of the last observed frame in [−0.5, 0.5], when the backbone needs it.
    pub image: Option<Vec<f32>>,
    /// (L, C, 7, 12) precomputed feature maps, when read from `.npy`.
    pub visual: Option<Vec<f32>>,
    /// Frame size in pixels (the units of pixel homographies).
    pub frame_size: (u32, u32),
    /// The point `traj` is measured from (normalised `[0,1]` canvas coordinates).
    pub origin: [f32; 2],
    /// The last future waypoint in the backbone frame's coordinates (`[−0.5, 0.5]`, the
    /// frame's centre at 0): the goal detector's training label, when the whole last observed
    /// frame is loaded and the clip's last point is annotated.
    pub goal: Option<[f32; 2]>,
    /// The goal detector's answer for the last observed frame, `[x, y, confidence]` in the
    /// frame's centred coordinates: an annotation set once per clip by `goal::annotate`
    /// (`None` until then, and in runs without a detector).
    pub located_goal: Option<[f32; 3]>,
    /// Which frame the waypoints are expressed in.
    pub canvas: Canvas,
}

/// What [`prepare_clips`] needs to know.
#[derive(Debug, Clone)]
pub struct ClipPrepOptions {
    /// Padded length L.
    pub max_len: usize,
    /// Units of the homographies.
    pub motion_units: MotionUnits,
    /// Where waypoint coordinates are measured from.
    pub origin: Origin,
    /// Load and resize the last observed frame to `[w, h]` for the backbone.
    pub image_size: Option<[usize; 2]>,
    /// With `image_size`: instead of the whole frame, a window of this fraction of the frame's
    /// width and height centred on the hand's last observed position (`features.glimpse`).
    pub glimpse: Option<f64>,
    /// Load `(L, C, 7, 12)` features with this many channels from each clip's `features`.
    pub npy_channels: Option<usize>,
}

/// Prepares every clip (in parallel), failing on the first clip that cannot be read.
pub fn prepare_clips(clips: &[Clip], opts: &ClipPrepOptions) -> Result<Vec<Prepared>> {
    clips.par_iter().enumerate().map(|(i, c)| prepare_one(i, c, opts)).collect()
}

/// Prepares one clip.
pub fn prepare_one(index: usize, clip: &Clip, opts: &ClipPrepOptions) -> Result<Prepared> {
    let l = opts.max_len;
    let src = Path::new(&clip.id);
    if clip.n_obs < 1 || clip.n_obs >= clip.n_valid() {
        return Err(TrainError::input(
            src,
            "n_obs",
            format!(
                "{} observed of {} points: need at least one past and one future point",
                clip.n_obs,
                clip.n_valid()
            ),
        ));
    }
    let n = clip.n_valid().min(l);
    let n_obs = clip.n_obs.min(n - 1);
    let mut traj = vec![0f32; l * 2];
    let origin = match opts.origin {
        Origin::CanvasCentre => [0.5, 0.5],
        Origin::LastObserved => clip.points[n_obs - 1],
    };
    for (k, p) in clip.points[..n].iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(TrainError::input(src, format!("points[{k}]"), "non-finite waypoint"));
        }
        traj[k * 2] = p[0] - origin[0];
        traj[k * 2 + 1] = p[1] - origin[1];
    }
    let mut motion = vec![0f32; l * 9];
    for k in 0..n {
        let h = match &clip.homographies {
            Some(hs) => *hs.get(k).ok_or_else(|| {
                TrainError::input(
                    src,
                    "homographies",
                    format!("{} matrices for {} points", hs.len(), clip.n_valid()),
                )
            })?,
            None => IDENTITY,
        };
        let h = match opts.motion_units {
            MotionUnits::Pixels => h,
            MotionUnits::Normalised => in_unit_coordinates(&h, clip.frame_size),
        };
        for (j, v) in h.iter().flatten().enumerate() {
            if !v.is_finite() {
                return Err(TrainError::input(src, format!("homographies[{k}]"), "non-finite entry"));
            }
            motion[k * 9 + j] = *v as f32;
        }
    }
    let mut goal = None;
    let image = match (opts.image_size, opts.glimpse) {
        (Some(size), None) => {
            goal = frame_goal(clip, n_obs - 1, n - 1)?;
            Some(load_frame(clip, n_obs - 1, size)?)
        }
        (Some(size), Some(g)) => {
            let centre = local_point(clip, n_obs - 1)?;
            Some(load_glimpse(clip, n_obs - 1, centre, g, size)?)
        }
        (None, _) => None,
    };
    let visual = match opts.npy_channels {
        Some(c) => Some(load_features(clip, n, l, c)?),
        None => None,
    };
    Ok(Prepared {
        index,
        n_valid: n,
        n_obs,
        traj,
        motion,
        image,
        visual,
        frame_size: clip.frame_size,
        origin,
        goal,
        located_goal: None,
        canvas: clip.canvas,
    })
}

/// The observed waypoints a checkpoint takes (as [`with_future_slots`] keeps of a user's clip).
pub fn observed_length(max_len: usize) -> usize {
    ((max_len as f64) * 0.6).floor().max(1.0) as usize
}

/// A clip to predict from: a clip that already has future slots is returned as it is; one
/// whose points are all observed (a user's clip) keeps its last `floor(0.6·max_len)` points as
/// the past and gets future slots after them, in the official 0.6 ratio (⌈2/3 · past⌉, within
/// `max_len`). Future slots repeat the last point and homography and carry no ground truth.
pub fn with_future_slots(clip: &Clip, max_len: usize) -> Clip {
    if clip.n_obs < clip.n_valid() || clip.n_obs == 0 {
        return clip.clone();
    }
    let n = clip.n_obs;
    let keep = n.min(observed_length(max_len));
    let drop = n - keep;
    let future = (keep * 2).div_ceil(3).max(1).min(max_len.saturating_sub(keep).max(1));
    let mut c = clip.clone();
    c.points.drain(..drop);
    c.point_valid.drain(..drop);
    c.frame_ids.drain(..drop.min(c.frame_ids.len()));
    if let Some(hs) = c.homographies.as_mut() {
        hs.drain(..drop.min(hs.len()));
    }
    match c.frames.as_mut() {
        Some(FrameSource::Files(files)) => {
            files.drain(..drop.min(files.len()));
        }
        Some(FrameSource::Video { frames, .. }) => {
            frames.drain(..drop.min(frames.len()));
        }
        None => {}
    }
    c.n_obs = keep;
    let last = *c.points.last().unwrap_or(&[0.5, 0.5]);
    let last_id = c.frame_ids.last().copied().unwrap_or(0);
    for k in 0..future {
        c.points.push(last);
        c.point_valid.push(false);
        c.frame_ids.push(last_id + 1 + k as u32);
        if let Some(hs) = c.homographies.as_mut() {
            let h = hs.last().copied().unwrap_or(IDENTITY);
            hs.push(h);
        }
    }
    c
}

/// The identity homography.
pub const IDENTITY: Homography = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// S·H·S⁻¹ with S = diag(1/w, 1/h, 1): the same map between normalised coordinates.
pub fn in_unit_coordinates(h: &Homography, (w, hh): (u32, u32)) -> Homography {
    let s = [1.0 / w as f64, 1.0 / hh as f64, 1.0];
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = s[i] * h[i][j] / s[j];
        }
    }
    out
}

/// Loads frame `k` of a clip, resized to `[w, h]`, as (3, h, w) values in [−0.5, 0.5]
/// ([`frame_values`]).
pub fn load_frame(clip: &Clip, k: usize, size: [usize; 2]) -> Result<Vec<f32>> {
    Ok(frame_values(&crate::frames::clip_frame(clip, k)?, size))
}

/// A frame resized to `[w, h]` (triangle filter) as (3, h, w) values in [−0.5, 0.5]: what a
/// backbone is given as a clip's frame ([`Prepared::image`]).
pub fn frame_values(img: &image::RgbImage, [w, h]: [usize; 2]) -> Vec<f32> {
    madiff_vision::input::chw_input(img, [w as u32, h as u32], madiff_vision::input::InputScale::Centred)
}

/// Waypoint `k` in pixels of its own frame (see [`point_in_frame`]).
fn local_point(clip: &Clip, k: usize) -> Result<[f64; 2]> {
    point_in_frame(clip, k, k)
}

/// Waypoint `goal` (when annotated) in frame `k`'s coordinates, centred and normalised to
/// `[−0.5, 0.5]` (outside when the point lies outside that frame).
fn frame_goal(clip: &Clip, k: usize, goal: usize) -> Result<Option<[f32; 2]>> {
    if !clip.point_valid.get(goal).copied().unwrap_or(false) {
        return Ok(None);
    }
    let (w, h) = clip.frame_size;
    let q = point_in_frame(clip, k, goal)?;
    Ok(Some([(q[0] / w as f64 - 0.5) as f32, (q[1] / h as f64 - 0.5) as f32]))
}

/// Waypoint `point` in pixels of frame `k`. Waypoints in their own frames
/// ([`Canvas::Local`]) go to the canvas through their frame's frame → canvas homography first;
/// canvas points come back into frame `k` through the inverse of frame `k`'s (the identity
/// without homographies).
fn point_in_frame(clip: &Clip, k: usize, point: usize) -> Result<[f64; 2]> {
    let (w, h) = clip.frame_size;
    let p = [clip.points[point][0] as f64 * w as f64, clip.points[point][1] as f64 * h as f64];
    let at = |i: usize| match &clip.homographies {
        Some(hs) => hs.get(i).copied().unwrap_or(IDENTITY),
        None => IDENTITY,
    };
    let bad = || TrainError::input(Path::new(&clip.id), format!("homographies[{k}]"), "not invertible");
    if clip.canvas == Canvas::Local && point == k {
        return Ok(p);
    }
    let p = match clip.canvas {
        Canvas::Local => madiff_linalg::homography::apply(&at(point), p).ok_or_else(bad)?,
        Canvas::First | Canvas::Last => p,
    };
    madiff_linalg::homography::invert(&at(k))
        .and_then(|inv| madiff_linalg::homography::apply(&inv, p))
        .filter(|q| q[0].is_finite() && q[1].is_finite())
        .ok_or_else(bad)
}

/// Loads frame `k` of a clip and samples the window of `fraction` × its size centred on `centre`
/// (pixels) at `[w, h]`, as (3, h, w) values in [−0.5, 0.5]: bilinear, 2×2 samples per output
/// pixel, mid-grey (0) outside the frame.
pub fn load_glimpse(
    clip: &Clip,
    k: usize,
    centre: [f64; 2],
    fraction: f64,
    [w, h]: [usize; 2],
) -> Result<Vec<f32>> {
    let img = crate::frames::clip_frame(clip, k)?;
    let (fw, fh) = (img.width() as f64, img.height() as f64);
    // The frame may be stored at another size than the clip's coordinates: scale the centre.
    let (cw, ch) = (clip.frame_size.0.max(1) as f64, clip.frame_size.1.max(1) as f64);
    let c = [centre[0] * fw / cw, centre[1] * fh / ch];
    let (gw, gh) = (fraction * fw, fraction * fh);
    let (sx, sy) = (gw / w as f64, gh / h as f64);
    let (x0, y0) = (c[0] - gw / 2.0, c[1] - gh / 2.0);
    let at = |x: i64, y: i64, ch: usize| -> f32 {
        if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
            0.0
        } else {
            img.get_pixel(x as u32, y as u32).0[ch] as f32 / 255.0 - 0.5
        }
    };
    let mut out = vec![0f32; 3 * h * w];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0f32; 3];
            for (oy, ox) in [(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)] {
                // Pixel centres at integer + 0.5.
                let u = x0 + (x as f64 + ox) * sx - 0.5;
                let v = y0 + (y as f64 + oy) * sy - 0.5;
                let (ui, vi) = (u.floor(), v.floor());
                let (fu, fv) = ((u - ui) as f32, (v - vi) as f32);
                let (ui, vi) = (ui as i64, vi as i64);
                for (c, a) in acc.iter_mut().enumerate() {
                    let top = at(ui, vi, c) * (1.0 - fu) + at(ui + 1, vi, c) * fu;
                    let bottom = at(ui, vi + 1, c) * (1.0 - fu) + at(ui + 1, vi + 1, c) * fu;
                    *a += 0.25 * (top * (1.0 - fv) + bottom * fv);
                }
            }
            for (c, a) in acc.iter().enumerate() {
                out[(c * h + y) * w + x] = *a;
            }
        }
    }
    Ok(out)
}

/// Reads rows of a `(F, C, 7, 12)` feature file for the clip's `n` valid slots, padded to `l`.
fn load_features(clip: &Clip, n: usize, l: usize, channels: usize) -> Result<Vec<f32>> {
    let src = Path::new(&clip.id);
    let fr = clip.features.as_ref().ok_or_else(|| {
        TrainError::input(src, "features", "the run reads .npy features but this clip has none")
    })?;
    let arr = madiff_data::npy::read(&fr.path)?;
    let want = [channels, 7, 12];
    if arr.shape.len() != 4 || arr.shape[1..] != want {
        return Err(TrainError::input(
            &fr.path,
            "shape",
            format!("{:?}, expected (F, {channels}, 7, 12)", arr.shape),
        ));
    }
    if fr.frames.end > arr.shape[0] || fr.frames.len() < n {
        return Err(TrainError::input(
            &fr.path,
            "frames",
            format!("rows {:?} needed for {n} slots, the file has {}", fr.frames, arr.shape[0]),
        ));
    }
    let values = arr.to_f32();
    let per = channels * 84;
    let mut out = vec![0f32; l * per];
    for k in 0..n {
        let row = fr.frames.start + k;
        out[k * per..(k + 1) * per].copy_from_slice(&values[row * per..(row + 1) * per]);
    }
    if let Some(bad) = out.iter().position(|v| !v.is_finite()) {
        return Err(TrainError::input(&fr.path, "values", format!("non-finite value at {bad}")));
    }
    Ok(out)
}

/// Checks that [`FrameSource`] paths exist, naming the first missing one.
pub fn check_frames(clip: &Clip) -> Result<()> {
    match &clip.frames {
        Some(FrameSource::Files(files)) => match files.iter().find(|p| !p.exists()) {
            Some(p) => Err(TrainError::input(p, "frames", format!("missing frame of clip {}", clip.id))),
            None => Ok(()),
        },
        Some(FrameSource::Video { path, .. }) if !path.exists() => {
            Err(TrainError::input(path, "frames", format!("missing video of clip {}", clip.id)))
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use madiff_data::Canvas;

    fn clip(n: usize, n_obs: usize) -> Clip {
        Clip {
            id: "s/r/c".into(),
            hand: None,
            frame_size: (320, 180),
            points: (0..n).map(|k| [0.1 * k as f32, 0.5]).collect(),
            point_valid: vec![true; n],
            n_obs,
            frame_ids: (0..n as u32).collect(),
            canvas: Canvas::Local,
            homographies: Some(vec![[[1.0, 0.0, 32.0], [0.0, 1.0, -18.0], [0.0, 0.0, 1.0]]; n]),
            features: None,
            frames: None,
            affordance: vec![],
            verb: None,
        }
    }

    /// Options with no frame and no feature files.
    fn options(max_len: usize, motion_units: MotionUnits, origin: Origin) -> ClipPrepOptions {
        ClipPrepOptions { max_len, motion_units, origin, image_size: None, glimpse: None, npy_channels: None }
    }

    #[test]
    fn centres_pads_and_normalises() {
        let opts = options(8, MotionUnits::Normalised, Origin::CanvasCentre);
        let p = prepare_one(0, &clip(5, 3), &opts).unwrap();
        assert_eq!((p.n_valid, p.n_obs), (5, 3));
        assert!((p.traj[2] - (0.1 - 0.5)).abs() < 1e-6 && p.traj[3] == 0.0);
        assert_eq!(&p.traj[10..], &[0.0; 6]);
        // Translation (32, −18) px of a 320×180 frame is (0.1, −0.1) normalised.
        assert!((p.motion[2] - 0.1).abs() < 1e-6 && (p.motion[5] + 0.1).abs() < 1e-6);
        assert_eq!(&p.motion[45..], &[0.0; 27]);
    }

    #[test]
    fn a_last_observed_origin_measures_displacements_from_the_hand() {
        let opts = options(8, MotionUnits::Normalised, Origin::LastObserved);
        let c = clip(5, 3);
        let p = prepare_one(0, &c, &opts).unwrap();
        assert_eq!(p.origin, c.points[2]);
        for k in 0..5 {
            for j in 0..2 {
                assert!((p.traj[k * 2 + j] - (c.points[k][j] - c.points[2][j])).abs() < 1e-6);
            }
        }
        assert_eq!(&p.traj[4..6], &[0.0, 0.0]);
        assert_eq!(&p.traj[10..], &[0.0; 6]);
    }

    #[test]
    fn long_clips_are_truncated_and_bad_clips_named() {
        let opts = options(4, MotionUnits::Pixels, Origin::CanvasCentre);
        let p = prepare_one(0, &clip(10, 6), &opts).unwrap();
        assert_eq!((p.n_valid, p.n_obs), (4, 3));
        let e = prepare_one(0, &clip(3, 3), &opts).unwrap_err().to_string();
        assert!(e.contains("s/r/c") && e.contains("n_obs"), "{e}");
        let mut c = clip(5, 3);
        c.points[1][0] = f32::NAN;
        let e = prepare_one(0, &c, &opts).unwrap_err().to_string();
        assert!(e.contains("points[1]"), "{e}");
    }

    #[test]
    fn a_glimpse_is_centred_on_the_hand_in_its_own_frame() {
        // Frames 320×180, black with a white 6×6 square at the hand's position in frame 2's own
        // pixels. Waypoints in their own frames (Local) are there already; a canvas point (First)
        // moves back through the (32, −18) px frame → canvas translation.
        for (canvas, local) in [
            (Canvas::Local, [0.3f32 * 320.0, 0.3f32 * 180.0]),
            (Canvas::First, [0.3f32 * 320.0 - 32.0, 0.3f32 * 180.0 + 18.0]),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let mut c = clip(5, 3);
            c.canvas = canvas;
            c.points[2] = [0.3, 0.3];
            let mut files = Vec::new();
            for k in 0..5 {
                let mut img = image::RgbImage::new(320, 180);
                for y in 0..6 {
                    for x in 0..6 {
                        img.put_pixel(local[0] as u32 - 3 + x, local[1] as u32 - 3 + y, image::Rgb([255; 3]));
                    }
                }
                let f = dir.path().join(format!("{k:05}.png"));
                img.save(&f).unwrap();
                files.push(f);
            }
            c.frames = Some(FrameSource::Files(files));
            let opts = ClipPrepOptions {
                image_size: Some([24, 14]),
                glimpse: Some(0.25),
                ..options(8, MotionUnits::Normalised, Origin::LastObserved)
            };
            let g = prepare_one(0, &c, &opts).unwrap().image.unwrap();
            assert_eq!(g.len(), 3 * 14 * 24);
            // The 80×45 px window maps 6 px to about 1.8 output pixels around (12, 7).
            let at = |x: usize, y: usize| g[y * 24 + x];
            assert!(
                at(11, 6) > 0.0 && at(12, 7) > 0.0,
                "{canvas:?}: centre not bright: {} {}",
                at(11, 6),
                at(12, 7)
            );
            assert_eq!(at(0, 0), -0.5);
            assert_eq!(at(23, 13), -0.5);
            let bright = (0..14 * 24).filter(|&i| g[i] > -0.4).count();
            assert!((2..=16).contains(&bright), "{canvas:?}: {bright} bright pixels");
            // The whole-frame path sees the square off-centre.
            let whole =
                prepare_one(0, &c, &ClipPrepOptions { glimpse: None, ..opts }).unwrap().image.unwrap();
            assert_ne!(whole, g);
        }
    }

    #[test]
    fn the_goal_label_is_the_last_point_in_the_last_observed_frame() {
        // Frame k → canvas is a translation of (8k, −4k) px; the last point (k = 4) is in its own
        // frame, so in frame 2 (the last observed) it sits (16, −8) px further.
        let mut c = clip(5, 3);
        c.homographies = Some(
            (0..5)
                .map(|k| [[1.0, 0.0, 8.0 * k as f64], [0.0, 1.0, -4.0 * k as f64], [0.0, 0.0, 1.0]])
                .collect(),
        );
        c.points[4] = [0.5, 0.5];
        let g = frame_goal(&c, 2, 4).unwrap().unwrap();
        assert!((g[0] - 16.0 / 320.0).abs() < 1e-6 && (g[1] + 8.0 / 180.0).abs() < 1e-6, "{g:?}");
        c.canvas = Canvas::First;
        let g = frame_goal(&c, 2, 4).unwrap().unwrap();
        assert!((g[0] + 16.0 / 320.0).abs() < 1e-6 && (g[1] - 8.0 / 180.0).abs() < 1e-6, "{g:?}");
        c.point_valid[4] = false;
        assert_eq!(frame_goal(&c, 2, 4).unwrap(), None);
    }

    #[test]
    fn npy_features_are_sliced_by_the_clip_rows_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("video_clips_hand__1__r_1__c.npy");
        // (F = 7, C = 2, 7, 12): value = row·1000 + flat index within the row.
        let data: Vec<f32> = (0..7).flat_map(|r| (0..168).map(move |i| (r * 1000 + i) as f32)).collect();
        let arr = madiff_data::NdArray { shape: vec![7, 2, 7, 12], data: madiff_data::ArrayData::F32(data) };
        madiff_data::npy::write(&path, &arr).unwrap();
        let mut c = clip(5, 3);
        c.features = Some(madiff_data::FeatureRef { path: path.clone(), frames: 2..7 });
        let opts = ClipPrepOptions {
            npy_channels: Some(2),
            ..options(6, MotionUnits::Pixels, Origin::CanvasCentre)
        };
        let g = prepare_one(0, &c, &opts).unwrap().visual.unwrap();
        assert_eq!(g.len(), 6 * 168);
        assert_eq!((g[0], g[167], g[168], g[4 * 168 + 5]), (2000.0, 2167.0, 3000.0, 6005.0));
        assert!(g[5 * 168..].iter().all(|&v| v == 0.0));
        let opts3 = ClipPrepOptions { npy_channels: Some(3), ..opts };
        let e = prepare_one(0, &c, &opts3).unwrap_err().to_string();
        assert!(e.contains("video_clips_hand__1__r_1__c.npy") && e.contains("shape"), "{e}");
    }

    #[test]
    fn observed_only_clips_get_future_slots_in_the_official_ratio() {
        let mut c = clip(30, 30);
        c.frames = Some(FrameSource::Files((0..30).map(|k| format!("{k}.png").into()).collect()));
        let p = with_future_slots(&c, 40);
        // The last 24 observed points are kept (floor(0.6 · 40)), then 16 future slots.
        assert_eq!((p.n_obs, p.n_valid()), (24, 40));
        assert_eq!(p.points[0], c.points[6]);
        assert_eq!(p.points[39], c.points[29]);
        assert!(p.point_valid[..24].iter().all(|&v| v) && p.point_valid[24..].iter().all(|&v| !v));
        assert_eq!(p.homographies.as_ref().unwrap().len(), 40);
        assert_eq!(p.frame_ids[24], 30);
        match &p.frames {
            Some(FrameSource::Files(f)) => assert_eq!((f.len(), f[0].to_str()), (24, Some("6.png"))),
            other => panic!("{other:?}"),
        }
        assert_eq!(masks_ratio(&with_future_slots(&clip(6, 6), 40)), (6, 10));
        // A clip with a future is left alone.
        assert_eq!(with_future_slots(&clip(10, 6), 40), clip(10, 6));
    }

    fn masks_ratio(c: &Clip) -> (usize, usize) {
        (c.n_obs, c.n_valid())
    }
}
