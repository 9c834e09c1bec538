//! The training operation behind `madiff train`, as a library function (the CLI only parses
//! arguments and prints).

use crate::trainer::{train, TrainOptions, TrainSummary};
use candle_core::Device;
use madiff_data::{Format, Split};
use madiff_experiment::bad_clips::{prepare_checked, BadClip};
use madiff_experiment::config::TrainConfig;
use madiff_experiment::dataset::load_split;
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::experiment::Experiment;
use madiff_experiment::runs::resolve_checkpoint;
use std::path::Path;

/// `madiff train`: trains the experiment of `config` on `root`'s train split, validating on its
/// val split, into the run folder `out`, on `device`. Every clip that cannot be used is
/// reported in one error ([`train_run_checked`] can leave them out instead).
pub fn train_run(
    config: &Path,
    format: Format,
    root: &Path,
    out: &Path,
    resume: bool,
    progress: bool,
    device: &Device,
) -> Result<TrainSummary> {
    train_run_checked(config, format, root, out, resume, progress, device, false, None).map(|(s, _)| s)
}

/// [`train_run`], where `skip_bad_clips` trains and validates on the usable clips only; returns
/// the clips left out (train split first, then val) with the summary. Without it, the clips
/// that cannot be used (homographies not invertible, non-finite waypoints, missing frames …)
/// are all named in one error before anything is written. `init` starts the run from a
/// checkpoint's weights ([`Experiment::init_from`]) instead of the seeded initialisation; it
/// cannot be combined with `resume`.
#[allow(clippy::too_many_arguments)]
pub fn train_run_checked(
    config: &Path,
    format: Format,
    root: &Path,
    out: &Path,
    resume: bool,
    progress: bool,
    device: &Device,
    skip_bad_clips: bool,
    init: Option<&Path>,
) -> Result<(TrainSummary, Vec<BadClip>)> {
    let cfg = TrainConfig::load(config)?;
    let mut exp = Experiment::new(&cfg, device, true)?;
    if let Some(init) = init {
        if resume {
            return Err(TrainError::input(init, "init", "a resumed run continues from its own weights"));
        }
        exp.init_from(&resolve_checkpoint(init)?)?;
    }
    let train_clips = load_split(format, root, Split::Train)?;
    let val_clips = load_split(format, root, Split::Val).unwrap_or_default();
    let opts = exp.prepare_options();
    // Both splits are checked before either error is raised, so one run names every bad clip.
    let train_c = prepare_checked(train_clips, &opts, root, "train", skip_bad_clips);
    let val_c = prepare_checked(val_clips, &opts, root, "val", skip_bad_clips);
    let (train_c, val_c) = match (train_c, val_c) {
        (Ok(t), Ok(v)) => (t, v),
        (Err(TrainError::Input { path, msg: a, .. }), Err(TrainError::Input { msg: b, .. })) => {
            return Err(TrainError::input(path, "train and val", format!("train: {a}\nval: {b}")));
        }
        (Err(e), _) | (_, Err(e)) => return Err(e),
    };
    if train_c.clips.is_empty() {
        return Err(TrainError::input(root, "train", "no usable clip to train on"));
    }
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let text = std::fs::read(config).map_err(|e| TrainError::io(config, e))?;
    madiff_files::write_atomic(&out.join("config.toml"), &text)?;
    let frame_size = train_c.clips.first().map_or((960, 540), |c| c.frame_size);
    let summary = train(
        &mut exp,
        &train_c.prepared,
        &val_c.prepared,
        out,
        &TrainOptions { resume, progress, stop_after: None, frame_size },
    )?;
    let mut left_out = train_c.left_out;
    left_out.extend(val_c.left_out);
    Ok((summary, left_out))
}
