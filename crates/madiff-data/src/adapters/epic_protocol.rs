//! The OCT protocol shared by EK100, EK55 and EGTEA Gaze+.
//!
//! Per action with start frame s at `fps`: t0 = (s−1)/fps − 1.0 (actions with t0 < 0 are
//! dropped); 10 observed frames at t_k = max(0, t0 − (10−k)/4), k = 1…10, frame number
//! floor(t_k·fps) + 1; 4 future points 0.25 s apart, the last at the action start. `fps` is each
//! video's real rate from the video-info csv by default, or the reference's hard-coded 60 with
//! [`LoadOptions::ek_fps_compat`](super::LoadOptions). Points are normalised coordinates of the
//! 456×256 **last observed frame** (canvas Last). Each action gives two clips, right hand then
//! left hand (OCT's order), with per-point validity.
//!
//! Ground truth: train / val from `labels/label_<uid>.pkl` (track sub-sampled with step
//! `((N−1)/t_ant)//4` from index 0; index 0 is the last observed frame), test (OCT's "eval") from
//! `<ds>_eval_labels.pkl` ((5, 2) normalised; `norm_contacts` as affordance). A missing hand gets
//! OCT's placeholder (0.75, 1.5) right / (0.25, 1.5) left and validity false; a present point is
//! valid when inside [0, 1)² (the point mask of OCT's `traj_eval.py`).
//!
//! Past points other than the last observed one need the hand boxes of OCT's feature LMDB, which
//! this crate does not read; `data/<ds>/hand_boxes.json` (the LMDB's `HAND_{RIGHT,LEFT}_BBOX`
//! fields keyed like the LMDB, see `docs/formats.md`) supplies them, mapped into the canvas with
//! Diff-IP2D's homography cache `data/homos_{train,test}/<participant>/homo/<video>/
//! frame_<first observed>.npy` (chained to the first observed frame, re-based here to the last).
//! Without both, those points carry the placeholder and validity false.

use super::{LoadOptions, Split};
use crate::clip::{Canvas, Clip, FrameSource, Homography};
use crate::csv::Table;
use crate::epic::{
    count_rows, read_actions, read_labelled_uids, read_rulstm_split, read_video_info_csv, EpicAction,
};
use crate::error::{read_bytes, DataError};
use crate::features::read_homographies;
use crate::oct::{read_eval_labels, read_label, EvalLabel, OctLabel, OCT_FRAME};
use madiff_linalg::homography::{apply, compose, invert};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Observed points per clip.
pub const EK_PAST: usize = 10;
/// Future points per clip.
pub const EK_FUTURE: usize = 4;
/// Sampling rate of the protocol.
const SAMPLE_FPS: f64 = 4.0;
/// Anticipation gap between the last observed frame and the action start (s).
const T_ANT: f64 = 1.0;
/// The reference's hard-coded frame rate.
const COMPAT_FPS: f64 = 60.0;

/// Which EK-family dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Dataset {
    Ek100,
    Ek55,
    Egtea,
}

impl Dataset {
    fn key(self) -> &'static str {
        match self {
            Dataset::Ek100 => "ek100",
            Dataset::Ek55 => "ek55",
            Dataset::Egtea => "egtea",
        }
    }
}

/// The observed frame times t_1…t_10 (seconds) for an action starting at 1-based frame
/// `start_frame` of a `fps` video, or `None` when t0 = (s−1)/fps − 1 < 0 (the action is dropped).
pub fn ek_observed_times(start_frame: u64, fps: f64) -> Option<[f64; EK_PAST]> {
    let t0 = (start_frame as f64 - 1.0) / fps - T_ANT;
    if t0 < 0.0 {
        return None;
    }
    let mut t = [0.0; EK_PAST];
    for (i, x) in t.iter_mut().enumerate() {
        let k = (i + 1) as f64;
        *x = (t0 - (EK_PAST as f64 - k) / SAMPLE_FPS).max(0.0);
    }
    Some(t)
}

fn frame_at(t: f64, fps: f64) -> u32 {
    (t * fps).floor() as u32 + 1
}

/// An action to turn into clips.
struct Sample {
    uid: u64,
    participant: Option<String>,
    video_id: String,
    start_frame: u64,
    verb: Option<String>,
}

impl From<&EpicAction> for Sample {
    fn from(a: &EpicAction) -> Self {
        Sample {
            uid: a.uid,
            participant: Some(a.participant_id.clone()),
            video_id: a.video_id.clone(),
            start_frame: a.start_frame,
            verb: a.verb.clone().or_else(|| a.verb_class.map(|c| c.to_string())),
        }
    }
}

pub(super) fn load(
    ds: Dataset,
    root: &Path,
    split: Split,
    opts: &LoadOptions,
) -> Result<Vec<Clip>, DataError> {
    let data = root.join("data").join(ds.key());
    let eval_path = data.join(format!("{}_eval_labels.pkl", ds.key()));
    let (samples, fps_of) = match ds {
        Dataset::Ek100 => ek100_samples(root, &data, &eval_path, split)?,
        Dataset::Ek55 => ek55_samples(root, &data, &eval_path, split)?,
        Dataset::Egtea => egtea_samples(root, &eval_path, split, opts)?,
    };
    let eval = if split == Split::Test { Some(read_eval_labels(&eval_path)?) } else { None };
    let boxes_path = data.join("hand_boxes.json");
    let boxes = if boxes_path.is_file() { Some(read_hand_boxes(&boxes_path)?) } else { None };
    let homos = root.join("data").join(if split == Split::Train { "homos_train" } else { "homos_test" });
    let mut out = Vec::new();
    for s in samples {
        let fps = match (ds, opts.ek_fps_compat) {
            (Dataset::Egtea, _) => opts.egtea_fps,
            (_, true) => COMPAT_FPS,
            (_, false) => fps_of(&s.video_id)?,
        };
        let Some(times) = ek_observed_times(s.start_frame, fps) else { continue };
        let past_frames: Vec<u32> = times.iter().map(|&t| frame_at(t, fps)).collect();
        let label_path = data.join("labels").join(format!("label_{}.pkl", s.uid));
        let label =
            if split == Split::Test && !label_path.is_file() { None } else { Some(read_label(&label_path)?) };
        let ctx = SampleCtx {
            root,
            s: &s,
            fps,
            t0: times[EK_PAST - 1],
            past_frames,
            label: label.as_ref(),
            label_path: &label_path,
            eval_path: &eval_path,
            eval: eval.as_ref().map(|e| e.get(&s.uid).cloned().unwrap_or_default()),
            boxes: boxes.as_ref(),
            homos: &homos,
        };
        out.extend(ctx.clips()?);
    }
    Ok(out)
}

type FpsOf = Box<dyn Fn(&str) -> Result<f64, DataError>>;

fn fps_table(path: PathBuf) -> Result<FpsOf, DataError> {
    let table = if path.is_file() { Some(read_video_info_csv(&path)?) } else { None };
    Ok(Box::new(move |video: &str| match &table {
        Some(t) => t.get(video).map(|i| i.fps).ok_or_else(|| {
            DataError::field(
                &path,
                format!("video_id {video}"),
                "no row for this video (or use the 60 fps compatibility option)",
            )
        }),
        None => Err(DataError::missing(&path, "per-video fps (or use the 60 fps compatibility option)")),
    }))
}

fn labelled(data: &Path) -> Result<HashSet<u64>, DataError> {
    Ok(read_labelled_uids(&data.join("video_info.json"))?.into_iter().collect())
}

fn ek100_samples(
    root: &Path,
    data: &Path,
    eval: &Path,
    split: Split,
) -> Result<(Vec<Sample>, FpsOf), DataError> {
    let ann = root.join("common").join("epic-kitchens-100-annotations");
    let train_csv = ann.join("EPIC_100_train.csv");
    let val_csv = ann.join("EPIC_100_validation.csv");
    let actions = match split {
        Split::Train => filter_labelled(read_actions(&train_csv, 0)?, &labelled(data)?),
        Split::Val => filter_labelled(read_actions(&val_csv, count_rows(&train_csv)?)?, &labelled(data)?),
        Split::Test => {
            let keys: HashSet<u64> = read_eval_labels(eval)?.into_keys().collect();
            read_actions(&val_csv, count_rows(&train_csv)?)?
                .into_iter()
                .filter(|a| keys.contains(&a.uid))
                .collect()
        }
        Split::TestUnseen => return Err(DataError::invalid(root, "EK100 has no unseen test split")),
    };
    Ok((actions.iter().map(Sample::from).collect(), fps_table(ann.join("EPIC_100_video_info.csv"))?))
}

fn filter_labelled(actions: Vec<EpicAction>, keep: &HashSet<u64>) -> Vec<EpicAction> {
    actions.into_iter().filter(|a| keep.contains(&a.uid)).collect()
}

fn ek55_samples(
    root: &Path,
    data: &Path,
    eval: &Path,
    split: Split,
) -> Result<(Vec<Sample>, FpsOf), DataError> {
    let ann = root.join("common").join("epic-kitchens-55-annotations");
    let rulstm = root.join("common").join("rulstm").join("RULSTM").join("data").join("ek55");
    let labels_csv = ann.join("EPIC_train_action_labels.csv");
    let by_uid: HashMap<u64, EpicAction> =
        read_actions(&labels_csv, 0)?.into_iter().map(|a| (a.uid, a)).collect();
    let uids: Vec<u64> = match split {
        Split::Train | Split::Val => {
            let f = rulstm.join(if split == Split::Train { "training.csv" } else { "validation.csv" });
            let keep = labelled(data)?;
            let rows = read_rulstm_split(&f)?;
            let mut uids = Vec::new();
            for r in rows.iter().filter(|r| keep.contains(&r.uid)) {
                if !by_uid.contains_key(&r.uid) {
                    return Err(DataError::field(
                        &f,
                        format!("uid {}", r.uid),
                        format!("not in {}", labels_csv.display()),
                    ));
                }
                uids.push(r.uid);
            }
            uids
        }
        Split::Test => {
            let keys: Vec<u64> = read_eval_labels(eval)?.into_keys().collect();
            let mut v: Vec<u64> = keys.into_iter().filter(|u| by_uid.contains_key(u)).collect();
            v.sort();
            v
        }
        Split::TestUnseen => return Err(DataError::invalid(root, "EK55 has no unseen test split")),
    };
    let samples = uids.iter().map(|u| Sample::from(&by_uid[u])).collect();
    Ok((samples, fps_table(ann.join("EPIC_video_info.csv"))?))
}

fn egtea_samples(
    root: &Path,
    eval: &Path,
    split: Split,
    opts: &LoadOptions,
) -> Result<(Vec<Sample>, FpsOf), DataError> {
    if split != Split::Test {
        return Err(DataError::invalid(
            root,
            "EGTEA Gaze+: only the test split is established (Diff-IP2D evaluates EGTEA only; OCT's train/val uid split is unpublished)",
        ));
    }
    if !(opts.egtea_fps.is_finite() && opts.egtea_fps > 0.0) {
        return Err(DataError::invalid(root, format!("EGTEA fps {} is not positive", opts.egtea_fps)));
    }
    let csv_path = opts.egtea_csv.clone().unwrap_or_else(|| root.join("egtea.csv"));
    let t = Table::read(&csv_path, true)?;
    let (uid, video, start) = (t.column("uid")?, t.column("video_id")?, t.column("start_frame")?);
    let verb = t.column("verb").or_else(|_| t.column("verb_class")).ok();
    let mut by_uid = HashMap::new();
    for row in &t.rows {
        let u: u64 = t.parse_field(row, uid, "uid")?;
        let s = Sample {
            uid: u,
            participant: None,
            video_id: t.field(row, video, "video_id")?.to_owned(),
            start_frame: t.parse_field(row, start, "start_frame")?,
            verb: verb.map(|c| t.field(row, c, "verb").map(str::to_owned)).transpose()?,
        };
        by_uid.insert(u, s);
    }
    let labels: BTreeMap<u64, EvalLabel> = read_eval_labels(eval)?;
    let mut samples = Vec::new();
    for u in labels.keys() {
        match by_uid.remove(u) {
            Some(s) => samples.push(s),
            None => tracing::warn!("{}: eval uid {u} has no row in {}", eval.display(), csv_path.display()),
        }
    }
    let fps = opts.egtea_fps;
    Ok((samples, Box::new(move |_: &str| Ok(fps))))
}

/// `hand_boxes.json`: LMDB key → `{HAND_RIGHT_BBOX, HAND_LEFT_BBOX}` normalised x1, y1, x2, y2.
type HandBoxes = HashMap<String, [Option<[f64; 4]>; 2]>;

fn read_hand_boxes(path: &Path) -> Result<HandBoxes, DataError> {
    let v: serde_json::Value = serde_json::from_slice(&read_bytes(path)?)
        .map_err(|source| DataError::Json { path: path.into(), source })?;
    let obj = v
        .as_object()
        .ok_or_else(|| DataError::field(path, "(top level)", "expected an object keyed by frame"))?;
    let mut out = HashMap::new();
    for (k, rec) in obj {
        let side = |name: &str| -> Result<Option<[f64; 4]>, DataError> {
            match rec.get(name) {
                None | Some(serde_json::Value::Null) => Ok(None),
                Some(b) => {
                    let f = format!("{k}.{name}");
                    let a = b
                        .as_array()
                        .filter(|a| a.len() == 4)
                        .ok_or_else(|| DataError::field(path, &f, "expected [x1, y1, x2, y2]"))?;
                    let mut r = [0.0; 4];
                    for (i, x) in a.iter().enumerate() {
                        r[i] = x
                            .as_f64()
                            .filter(|x| x.is_finite())
                            .ok_or_else(|| DataError::field(path, &f, "not a finite number"))?;
                    }
                    Ok(Some(r))
                }
            }
        };
        out.insert(k.clone(), [side("HAND_RIGHT_BBOX")?, side("HAND_LEFT_BBOX")?]);
    }
    Ok(out)
}

struct SampleCtx<'a> {
    root: &'a Path,
    s: &'a Sample,
    fps: f64,
    /// Time of the last observed frame.
    t0: f64,
    past_frames: Vec<u32>,
    label: Option<&'a OctLabel>,
    label_path: &'a Path,
    eval_path: &'a Path,
    eval: Option<EvalLabel>,
    boxes: Option<&'a HandBoxes>,
    homos: &'a Path,
}

/// OCT's placeholder for a missing hand (below the image): right (0.75, 1.5), left (0.25, 1.5).
const PLACEHOLDER: [[f32; 2]; 2] = [[0.75, 1.5], [0.25, 1.5]];

fn inside(p: [f32; 2]) -> bool {
    (0.0..1.0).contains(&p[0]) && (0.0..1.0).contains(&p[1])
}

impl SampleCtx<'_> {
    fn frame_key(&self, frame: u32) -> Option<String> {
        self.s
            .participant
            .as_ref()
            .map(|p| format!("{p}/rgb_frames/{}/frame_{frame:010}.jpg", self.s.video_id))
    }

    /// Step of the label track sub-sampling, `int(((N−1)/t_ant)//4)`.
    fn label_step(&self, n: usize, field: &str) -> Result<usize, DataError> {
        let step = (((n as f64 - 1.0) / T_ANT) / EK_FUTURE as f64).floor() as usize;
        if n == 0 || step == 0 || step * EK_FUTURE >= n {
            return Err(DataError::field(
                self.label_path,
                field,
                format!("{n} points cannot give {} samples", EK_FUTURE + 1),
            ));
        }
        Ok(step)
    }

    /// The five canvas points (last observed + 4 future) of hand `side` (0 right, 1 left).
    fn ground_truth(&self, side: usize) -> Result<Option<Vec<[f32; 2]>>, DataError> {
        if let Some(e) = &self.eval {
            let t = if side == 0 { &e.right } else { &e.left };
            return match t {
                Some(t) if t.len() == EK_FUTURE + 1 => {
                    Ok(Some(t.iter().map(|p| [p[0] as f32, p[1] as f32]).collect()))
                }
                Some(t) => Err(DataError::field(
                    self.eval_path,
                    format!("[{}].{}", self.s.uid, if side == 0 { "RIGHT" } else { "LEFT" }),
                    format!("{} points, expected {}", t.len(), EK_FUTURE + 1),
                )),
                None => Ok(None),
            };
        }
        let Some(l) = self.label else { return Ok(None) };
        let (track, name) = if side == 0 { (&l.right, "RIGHT") } else { (&l.left, "LEFT") };
        let Some(track) = track else { return Ok(None) };
        let field = format!("hand_trajs.{name}.traj");
        let step = self.label_step(track.traj.len(), &field)?;
        let (w, h) = (OCT_FRAME.0 as f64, OCT_FRAME.1 as f64);
        Ok(Some(
            (0..=EK_FUTURE)
                .map(|j| track.traj[j * step])
                .map(|p| [(p[0] / w) as f32, (p[1] / h) as f32])
                .collect(),
        ))
    }

    /// Future frame numbers and their homographies into the canvas (from the label window).
    fn future(&self) -> Result<(Vec<u32>, Option<Vec<Homography>>), DataError> {
        if let Some(l) = self.label {
            if !l.frame_indices.is_empty() {
                let step = self.label_step(l.frame_indices.len(), "frame_indices")?;
                let frames = (1..=EK_FUTURE)
                    .map(|j| {
                        u32::try_from(l.frame_indices[j * step]).map_err(|_| {
                            DataError::field(self.label_path, "frame_indices", "frame number out of range")
                        })
                    })
                    .collect::<Result<_, _>>()?;
                let hs = (l.homography.len() == l.frame_indices.len())
                    .then(|| (1..=EK_FUTURE).map(|j| l.homography[j * step]).collect());
                return Ok((frames, hs));
            }
        }
        let frames = (1..=EK_FUTURE).map(|j| frame_at(self.t0 + j as f64 / SAMPLE_FPS, self.fps)).collect();
        Ok((frames, None))
    }

    /// Homographies of the observed frames into the last observed frame, from Diff-IP2D's cache.
    fn past_homographies(&self) -> Result<Option<Vec<Homography>>, DataError> {
        let Some(p) = &self.s.participant else { return Ok(None) };
        let path = self
            .homos
            .join(p)
            .join("homo")
            .join(&self.s.video_id)
            .join(format!("frame_{:010}.npy", self.past_frames[0]));
        if !path.is_file() {
            return Ok(None);
        }
        let m = read_homographies(&path)?;
        if m.len() != EK_PAST {
            return Err(DataError::field(
                &path,
                "(array)",
                format!("{} matrices, expected {EK_PAST}", m.len()),
            ));
        }
        let last = invert(&m[EK_PAST - 1])
            .ok_or_else(|| DataError::field(&path, format!("[{}]", EK_PAST - 1), "singular"))?;
        Ok(Some(m.iter().map(|mk| compose(&last, mk)).collect()))
    }

    fn frames(&self, ids: &[u32]) -> Result<Option<FrameSource>, DataError> {
        let Some(p) = &self.s.participant else { return Ok(None) };
        let dir = self
            .root
            .join("data")
            .join("raw_images")
            .join("EPIC-KITCHENS")
            .join(p)
            .join("rgb_frames")
            .join(&self.s.video_id);
        if !dir.is_dir() {
            return Ok(None);
        }
        let files: Vec<PathBuf> = ids.iter().map(|f| dir.join(format!("frame_{f:010}.jpg"))).collect();
        if let Some(m) = files.iter().find(|f| !f.is_file()) {
            return Err(DataError::missing(m, "EPIC frame of the clip"));
        }
        Ok(Some(FrameSource::Files(files)))
    }

    fn clips(&self) -> Result<Vec<Clip>, DataError> {
        let (future_frames, future_h) = self.future()?;
        let past_h = self.past_homographies()?;
        let mut frame_ids = self.past_frames.clone();
        frame_ids.extend(&future_frames);
        let homographies = match (&past_h, &future_h) {
            (Some(p), Some(f)) => Some(p.iter().chain(f.iter()).copied().collect::<Vec<_>>()),
            _ => None,
        };
        let affordance: Vec<[f32; 2]> = match (&self.eval, self.label) {
            (Some(e), _) => e.norm_contacts.iter().map(|p| [p[0] as f32, p[1] as f32]).collect(),
            (None, Some(l)) => l
                .contact_points
                .iter()
                .map(|p| [(p[0] / OCT_FRAME.0 as f64) as f32, (p[1] / OCT_FRAME.1 as f64) as f32])
                .collect(),
            _ => Vec::new(),
        };
        let frames = self.frames(&frame_ids)?;
        let mut out = Vec::with_capacity(2);
        for side in 0..2 {
            let gt = self.ground_truth(side)?;
            let mut points = vec![PLACEHOLDER[side]; EK_PAST + EK_FUTURE];
            let mut valid = vec![false; EK_PAST + EK_FUTURE];
            // Observed points before the last one: hand-box centres mapped into the canvas.
            if let (Some(boxes), Some(ph)) = (self.boxes, &past_h) {
                for k in 0..EK_PAST - 1 {
                    let b = self
                        .frame_key(self.past_frames[k])
                        .and_then(|key| boxes.get(&key))
                        .and_then(|b| b[side]);
                    if let Some(b) = b {
                        let (w, h) = (OCT_FRAME.0 as f64, OCT_FRAME.1 as f64);
                        let centre = [(b[0] + b[2]) / 2.0 * w, (b[1] + b[3]) / 2.0 * h];
                        if let Some(c) = apply(&ph[k], centre) {
                            points[k] = [(c[0] / w) as f32, (c[1] / h) as f32];
                            valid[k] = inside(points[k]);
                        }
                    }
                }
            }
            if let Some(gt) = gt {
                for (j, p) in gt.iter().enumerate() {
                    points[EK_PAST - 1 + j] = *p;
                    valid[EK_PAST - 1 + j] = inside(*p);
                }
            }
            out.push(Clip {
                id: self.s.uid.to_string(),
                hand: Some(if side == 0 { crate::clip::Hand::Right } else { crate::clip::Hand::Left }),
                frame_size: OCT_FRAME,
                points,
                point_valid: valid,
                n_obs: EK_PAST,
                frame_ids: frame_ids.clone(),
                canvas: Canvas::Last,
                homographies: homographies.clone(),
                features: None,
                frames: frames.clone(),
                affordance: affordance.clone(),
                verb: self.s.verb.clone(),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observed_times_end_one_second_before_the_action() {
        // s = 301 at 60 fps: t0 = 300/60 − 1 = 4.0; t_1 = 4 − 9/4 = 1.75; frame = floor(t·60) + 1.
        let t = ek_observed_times(301, 60.0).unwrap();
        assert_eq!(t[9], 4.0);
        assert_eq!(t[0], 1.75);
        let f: Vec<u32> = t.iter().map(|&x| frame_at(x, 60.0)).collect();
        assert_eq!(f, vec![106, 121, 136, 151, 166, 181, 196, 211, 226, 241]);
        // Early action: times clip at 0.
        let t = ek_observed_times(91, 60.0).unwrap();
        assert_eq!(t[0], 0.0);
        assert_eq!(t[9], 0.5);
        assert!(ek_observed_times(60, 60.0).is_none());
    }
}
