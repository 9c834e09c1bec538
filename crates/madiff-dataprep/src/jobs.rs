//! The per-clip jobs of a split: for each unit the official loaders keep one egomotion file for,
//! which frames to read and where its outputs go.
//!
//! | format | unit | frames | homographies (as the official loaders read them) |
//! |---|---|---|---|
//! | egopat3d, synth | clip | `video_clips_hand/<id>.mp4` or `<id>/` | `motion_feats/video_clips_hand__<scene>__<record>__<clip>.npy`, (F,3,3) f64, frame k → frame 0 |
//! | h2o | video | `video/<sample>.mp4` | `motion_feats/video__<sample>.npy`, (T,3,3) f64, frame t → frame 0 |
//! | ek100, ek55 | observation window | the 10 observed `rgb_frames/…/frame_<n>.jpg` | `data/homos_{train,test}/<participant>/homo/<video>/frame_<first observed>.npy`, (10,3,3), frame k → first observed frame |
//! | egtea | — | none in any released pipeline | none: an error |
//!
//! EgoPAT3D-DT and synth clips are listed from folder names (synth: the manifest) without reading
//! a trajectory file, so a broken one does not stop the others; a clip's frame folder must be
//! numbered from `00000` without a gap. H2O-PT and EK jobs come from the loaders' clips (the
//! annotations decide which videos and frames there are).
//! Hand tracks go to `hands/<name>.json` with `<name>` the job's [`Job::clip`] with `/` → `__`.
//! Jobs are sorted by [`Job::clip`] and unique, so the list (and its shards) is the same in every
//! process.

use madiff_data::adapters::{egopat_clip_ids, read_manifest, EK_PAST, MANIFEST};
use madiff_data::{Clip, Format, FrameSource, LoadOptions, Split};
use madiff_experiment::error::{Result, TrainError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Where a job's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameInput {
    /// A video file or a folder of frames (every frame, in name order).
    Path(PathBuf),
    /// These image files, in order.
    Files(Vec<PathBuf>),
}

/// What one job reads and writes.
#[derive(Debug, Clone, PartialEq)]
pub struct JobInput {
    /// The frames.
    pub frames: FrameInput,
    /// The homography stack to write.
    pub homographies: PathBuf,
    /// The hand tracks to write (or to read the masks from).
    pub hands: PathBuf,
    /// The per-frame feature maps to write, where the format's loader reads any
    /// (`glip_feats/`, the motion file's name); `None` for EK, whose loaders read none.
    pub features: Option<PathBuf>,
}

/// One unit of work.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// What the failure report calls it: the clip id (EgoPAT3D-DT, synth), the sample (H2O-PT), or
    /// `<participant>/<video>/frame_<first observed>` (EK).
    pub clip: String,
    /// The job's files, or why the dataset gives none (reported as this job's failure).
    pub input: std::result::Result<JobInput, String>,
}

/// The jobs of `split` of the dataset in `format` under `root`, sorted and unique.
pub fn split_jobs(format: Format, root: &Path, split: Split, load: &LoadOptions) -> Result<Vec<Job>> {
    match format {
        Format::Egtea => {
            return Err(TrainError::input(
                root,
                "--format egtea",
                "EGTEA Gaze+ has no frames or egomotion files in any released pipeline (no loader; OCT's labels carry their own homographies), so there is nothing to prepare",
            ))
        }
        Format::User => {
            return Err(TrainError::input(root, "--format user", "a user folder is read as it is; prepare works on the benchmark layouts"))
        }
        _ => {}
    }
    if matches!(format, Format::EgoPat3d | Format::Synth) {
        // The clip list from folder names (or the manifest) alone: a bad trajectory file or frame
        // is that clip's failure, not the run's.
        let ids: Vec<String> = if format == Format::Synth {
            let m = read_manifest(&root.join(MANIFEST))?;
            m.clips
                .into_iter()
                .filter(|c| c.split.parse::<Split>().ok() == Some(split))
                .map(|c| c.id)
                .collect()
        } else {
            egopat_clip_ids(root, split)?.into_iter().map(|(id, _)| id).collect()
        };
        return Ok(unique(ids.iter().map(|id| egopat_job(root, id))));
    }
    let clips = madiff_data::load(format, root, split, load)?;
    Ok(unique(clips.iter().map(|c| match format {
        Format::H2o => h2o_job(root, c),
        _ => ek_job(root, split, c),
    })))
}

/// Jobs sorted by name, the first of each name kept.
fn unique(jobs: impl Iterator<Item = Job>) -> Vec<Job> {
    let mut by_name = BTreeMap::new();
    for job in jobs {
        by_name.entry(job.clip.clone()).or_insert(job);
    }
    by_name.into_values().collect()
}

fn hands_path(root: &Path, clip: &str) -> PathBuf {
    root.join("hands").join(format!("{}.json", clip.replace('/', "__")))
}

fn egopat_job(root: &Path, id: &str) -> Job {
    let base = root.join("video_clips_hand").join(id);
    let mut mp4 = base.clone().into_os_string();
    mp4.push(".mp4");
    let mp4 = PathBuf::from(mp4);
    let frames = if mp4.is_file() {
        Ok(FrameInput::Path(mp4))
    } else if base.is_dir() {
        numbered_frames(&base).map(FrameInput::Files)
    } else {
        Err(format!("no frames: neither {0}.mp4 nor a folder {0}/ of 00000.jpg|png", base.display()))
    };
    let motion = root.join("motion_feats").join(format!("video_clips_hand__{}.npy", id.replace('/', "__")));
    Job {
        clip: id.to_owned(),
        input: frames.map(|frames| JobInput {
            frames,
            features: motion.file_name().map(|n| root.join("glip_feats").join(n)),
            homographies: motion,
            hands: hands_path(root, id),
        }),
    }
}

/// The frames `00000.jpg|png`, `00001.…`, … of a clip folder, which must be numbered from 0
/// without a gap (a missing frame would shift every later homography).
fn numbered_frames(dir: &Path) -> std::result::Result<Vec<PathBuf>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| x.eq_ignore_ascii_case("jpg") || x.eq_ignore_ascii_case("png"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!("{}: no 00000.jpg|png frames", dir.display()));
    }
    for (i, f) in files.iter().enumerate() {
        if f.file_stem().and_then(|s| s.to_str()) != Some(format!("{i:05}").as_str()) {
            return Err(format!(
                "{}: frame {i:05}.jpg|png is missing (found {})",
                dir.display(),
                f.display()
            ));
        }
    }
    Ok(files)
}

fn h2o_job(root: &Path, c: &Clip) -> Job {
    let sample = c.id.split('/').next().unwrap_or(&c.id).to_owned();
    let video = root.join("video").join(format!("{sample}.mp4"));
    let input = if video.is_file() {
        Ok(JobInput {
            frames: FrameInput::Path(video),
            homographies: root.join("motion_feats").join(format!("video__{sample}.npy")),
            features: Some(root.join("glip_feats").join(format!("video__{sample}.npy"))),
            hands: hands_path(root, &sample),
        })
    } else {
        Err(format!("no video {}", video.display()))
    };
    Job { clip: sample, input }
}

/// The EK job of a clip: its first [`EK_PAST`] frames, named after the first one, in the cache
/// folder of the split (`homos_train` for train, `homos_test` otherwise, as the loader reads it).
fn ek_job(root: &Path, split: Split, c: &Clip) -> Job {
    let files =
        match &c.frames {
            Some(FrameSource::Files(files)) if files.len() >= EK_PAST => &files[..EK_PAST],
            _ => return Job {
                clip: format!("uid {}", c.id),
                input: Err(
                    "no raw frames folder data/raw_images/EPIC-KITCHENS/<participant>/rgb_frames/<video>/"
                        .into(),
                ),
            },
        };
    // …/EPIC-KITCHENS/<participant>/rgb_frames/<video>/frame_<n>.jpg
    let parts = (|| {
        let video_dir = files[0].parent()?;
        let participant = video_dir.parent()?.parent()?.file_name()?.to_str()?;
        let video = video_dir.file_name()?.to_str()?;
        let first = files[0].file_stem()?.to_str()?;
        Some((participant.to_owned(), video.to_owned(), first.to_owned()))
    })();
    let Some((participant, video, first)) = parts else {
        return Job {
            clip: format!("uid {}", c.id),
            input: Err(format!("unexpected frame path {}", files[0].display())),
        };
    };
    let cache = if split == Split::Train { "homos_train" } else { "homos_test" };
    let clip = format!("{participant}/{video}/{first}");
    let out = root
        .join("data")
        .join(cache)
        .join(&participant)
        .join("homo")
        .join(&video)
        .join(format!("{first}.npy"));
    Job {
        input: Ok(JobInput {
            frames: FrameInput::Files(files.to_vec()),
            homographies: out,
            hands: hands_path(root, &clip),
            features: None,
        }),
        clip,
    }
}
