//! EPIC-KITCHENS annotation files: the EK100 train / validation / test
//! csvs, the EK55 action-label csv (explicit `uid` column), RULSTM split csvs (no header),
//! `EPIC_100_video_info.csv` / `EPIC_video_info.csv`, and OCT's `video_info.json` (the list of
//! labelled uids).

use crate::csv::Table;
use crate::error::{read_bytes, DataError};
use std::collections::HashMap;
use std::path::Path;

/// One action segment of an EPIC annotation csv.
#[derive(Debug, Clone, PartialEq)]
pub struct EpicAction {
    /// Sample identity: the csv's `uid` column (EK55) or the assigned row uid (EK100).
    pub uid: u64,
    /// `participant_id` (`P01`).
    pub participant_id: String,
    /// `video_id` (`P01_01`).
    pub video_id: String,
    /// `start_frame` (1-based frame number of the action start).
    pub start_frame: u64,
    /// `stop_frame`.
    pub stop_frame: u64,
    /// `verb` text, when the file has it (not in the test timestamps).
    pub verb: Option<String>,
    /// `verb_class`, when present.
    pub verb_class: Option<i64>,
    /// `noun` text, when present.
    pub noun: Option<String>,
    /// `noun_class`, when present.
    pub noun_class: Option<i64>,
}

/// Read an EPIC annotation csv with a header. Rows get `uid` from a `uid` column when there is
/// one (EK55), otherwise `uid_base + row index` (EK100's assignment: train rows 0…N_train−1,
/// validation rows N_train + row, test rows N_train + N_val + row; `dataset_utils.py`).
pub fn read_actions(path: &Path, uid_base: u64) -> Result<Vec<EpicAction>, DataError> {
    actions_in(&Table::read(path, true)?, uid_base)
}

/// The action segments of a parsed EPIC annotation csv (see [`read_actions`]).
pub fn actions_in(t: &Table, uid_base: u64) -> Result<Vec<EpicAction>, DataError> {
    let uid_col = t.column("uid").ok();
    let part = t.column("participant_id")?;
    let video = t.column("video_id")?;
    let start = t.column("start_frame")?;
    let stop = t.column("stop_frame")?;
    let opt = |name: &str| t.column(name).ok();
    let (verb, verb_class, noun, noun_class) =
        (opt("verb"), opt("verb_class"), opt("noun"), opt("noun_class"));
    let mut out = Vec::with_capacity(t.rows.len());
    for (i, row) in t.rows.iter().enumerate() {
        let uid = match uid_col {
            Some(c) => t.parse_field(row, c, "uid")?,
            None => uid_base + i as u64,
        };
        out.push(EpicAction {
            uid,
            participant_id: t.field(row, part, "participant_id")?.to_owned(),
            video_id: t.field(row, video, "video_id")?.to_owned(),
            start_frame: t.parse_field(row, start, "start_frame")?,
            stop_frame: t.parse_field(row, stop, "stop_frame")?,
            verb: verb.map(|c| t.field(row, c, "verb").map(str::to_owned)).transpose()?,
            verb_class: verb_class.map(|c| t.parse_field(row, c, "verb_class")).transpose()?,
            noun: noun.map(|c| t.field(row, c, "noun").map(str::to_owned)).transpose()?,
            noun_class: noun_class.map(|c| t.parse_field(row, c, "noun_class")).transpose()?,
        });
    }
    Ok(out)
}

/// Number of data rows of a csv with a header (for EK100 uid offsets).
pub fn count_rows(path: &Path) -> Result<u64, DataError> {
    Ok(Table::read(path, true)?.rows.len() as u64)
}

/// One row of a RULSTM split csv (`training.csv` / `validation.csv`, no header).
#[derive(Debug, Clone, PartialEq)]
pub struct RulstmRow {
    /// Column 0: uid.
    pub uid: u64,
    /// Column 1: video id.
    pub video_id: String,
    /// Column 2: start frame.
    pub start_frame: u64,
    /// Column 3: stop frame.
    pub stop_frame: u64,
    /// Column 4: verb class.
    pub verb_class: i64,
    /// Column 5: noun class.
    pub noun_class: i64,
    /// Column 6: action class.
    pub action_class: i64,
}

/// Read a RULSTM split csv.
pub fn read_rulstm_split(path: &Path) -> Result<Vec<RulstmRow>, DataError> {
    rulstm_rows_in(&Table::read(path, false)?)
}

/// The rows of a parsed RULSTM split csv (read without a header).
pub fn rulstm_rows_in(t: &Table) -> Result<Vec<RulstmRow>, DataError> {
    let names = ["uid", "video_id", "start_frame", "stop_frame", "verb_class", "noun_class", "action_class"];
    t.rows
        .iter()
        .map(|row| {
            Ok(RulstmRow {
                uid: t.parse_field(row, 0, names[0])?,
                video_id: t.field(row, 1, names[1])?.to_owned(),
                start_frame: t.parse_field(row, 2, names[2])?,
                stop_frame: t.parse_field(row, 3, names[3])?,
                verb_class: t.parse_field(row, 4, names[4])?,
                noun_class: t.parse_field(row, 5, names[5])?,
                action_class: t.parse_field(row, 6, names[6])?,
            })
        })
        .collect()
}

/// One row of `EPIC_100_video_info.csv` (`video_id, duration, fps, resolution`) or EK55's
/// `EPIC_video_info.csv` (`video, resolution, duration, fps`).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// Duration in seconds.
    pub duration: f64,
    /// Frames per second (not constant across EPIC videos: 59.94, 50, 29.97, …).
    pub fps: f64,
    /// `resolution`, e.g. `1920x1080`.
    pub resolution: String,
}

/// Read a video-info csv into `video_id → info`.
pub fn read_video_info_csv(path: &Path) -> Result<HashMap<String, VideoInfo>, DataError> {
    video_info_in(&Table::read(path, true)?)
}

/// `video_id → info` of a parsed video-info csv (see [`read_video_info_csv`]).
pub fn video_info_in(t: &Table) -> Result<HashMap<String, VideoInfo>, DataError> {
    let path = t.path.as_path();
    let id = t.column("video_id").or_else(|_| t.column("video"))?;
    let (dur, fps, res) = (t.column("duration")?, t.column("fps")?, t.column("resolution")?);
    let mut out = HashMap::new();
    for row in &t.rows {
        let fps_v: f64 = t.parse_field(row, fps, "fps")?;
        if !(fps_v.is_finite() && fps_v > 0.0) {
            return Err(DataError::Csv {
                path: path.into(),
                line: row.0,
                msg: format!("column `fps`: {fps_v} is not positive"),
            });
        }
        out.insert(
            t.field(row, id, "video_id")?.to_owned(),
            VideoInfo {
                duration: t.parse_field(row, dur, "duration")?,
                fps: fps_v,
                resolution: t.field(row, res, "resolution")?.to_owned(),
            },
        );
    }
    Ok(out)
}

/// Read OCT's `video_info.json`: a JSON list of the uids that have labels.
pub fn read_labelled_uids(path: &Path) -> Result<Vec<u64>, DataError> {
    labelled_uids_in(path, &read_bytes(path)?)
}

/// The uids of the bytes of a `video_info.json`; `path` names it in errors.
pub fn labelled_uids_in(path: &Path, bytes: &[u8]) -> Result<Vec<u64>, DataError> {
    let v: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|source| DataError::Json { path: path.into(), source })?;
    let items = match &v {
        serde_json::Value::Array(a) => a.as_slice(),
        serde_json::Value::Object(m) => {
            // Tolerate a dict keyed by uid (its keys are the labelled uids).
            return m
                .keys()
                .map(|k| {
                    k.parse().map_err(|_| DataError::field(path, format!("[{k:?}]"), "key is not a uid"))
                })
                .collect();
        }
        _ => return Err(DataError::field(path, "(top level)", "expected a list of uids")),
    };
    items
        .iter()
        .enumerate()
        .map(|(i, x)| match x {
            serde_json::Value::Number(n) => {
                n.as_u64().ok_or_else(|| DataError::field(path, format!("[{i}]"), "not a uid"))
            }
            serde_json::Value::String(s) => {
                s.parse().map_err(|_| DataError::field(path, format!("[{i}]"), "not a uid"))
            }
            _ => Err(DataError::field(path, format!("[{i}]"), "not a uid")),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ek100_rows_get_offset_uids_and_ek55_keeps_its_own() {
        let dir = std::env::temp_dir().join(format!("madiff-epic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("v.csv");
        std::fs::write(
            &p,
            "narration_id,participant_id,video_id,start_frame,stop_frame,verb,verb_class,noun,noun_class\n\
             P01_01_0,P01,P01_01,100,200,open,3,tap,4\nP01_01_1,P01,P01_01,300,400,take,0,cup,7\n",
        )
        .unwrap();
        let a = read_actions(&p, 10).unwrap();
        assert_eq!(a.iter().map(|x| x.uid).collect::<Vec<_>>(), vec![10, 11]);
        assert_eq!(a[1].verb.as_deref(), Some("take"));
        std::fs::write(&p, "uid,participant_id,video_id,start_frame,stop_frame\n42,P02,P02_01,5,9\n")
            .unwrap();
        let a = read_actions(&p, 10).unwrap();
        assert_eq!((a[0].uid, a[0].verb_class), (42, None));
        std::fs::write(&p, "uid,participant_id,video_id,start_frame,stop_frame\n42,P02,P02_01,five,9\n")
            .unwrap();
        let e = read_actions(&p, 0).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("start_frame"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
