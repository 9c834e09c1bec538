//! The demo's two synthetic worlds: one to learn on (train and val splits), one of another
//! seed to test on (seen and unseen scene families), written once and reused by a rerun.

use crate::options::DemoOptions;
use madiff_data::{Clip, Format, Split};
use madiff_experiment::{Result, TrainError};
use std::path::Path;

/// The clips of both worlds, by split.
pub struct Worlds {
    /// Training clips of the training world.
    pub train: Vec<Clip>,
    /// Validation clips of the training world.
    pub val: Vec<Clip>,
    /// Test clips of the held-out world, seen scene families.
    pub seen: Vec<Clip>,
    /// Test clips of the held-out world, unseen scene families.
    pub unseen: Vec<Clip>,
}

/// The synthesiser's settings for one of the demo's worlds.
pub fn world_config(
    o: &DemoOptions,
    clips: usize,
    seed: u64,
    split_mix: madiff_synth::SplitMix,
) -> madiff_synth::SynthConfig {
    madiff_synth::SynthConfig {
        clips,
        seed,
        width: o.size.0,
        height: o.size.1,
        frames: o.frames,
        split_mix,
        photo_dir: o.photos.clone(),
        ego: o.world.behaviour(),
        ..Default::default()
    }
}

/// Writes both worlds under `o.out` (`data-train/`, `data-test/`) and loads their splits.
pub fn make(o: &DemoOptions) -> Result<Worlds> {
    if let Some(p) = &o.photos {
        if !p.is_dir() {
            return Err(TrainError::input(p, "photos", "not a folder"));
        }
    }
    let train_root = o.out.join("data-train");
    let test_root = o.out.join("data-test");
    let train_mix = madiff_synth::SplitMix { train: 0.85, val: 0.15, test: 0.0, test_unseen: 0.0 };
    let test_mix = madiff_synth::SplitMix { train: 0.0, val: 0.0, test: 0.7, test_unseen: 0.3 };
    synthesise(
        &train_root,
        &world_config(o, o.train_clips, o.seed, train_mix),
        o.progress,
        "training world",
    )?;
    synthesise(&test_root, &world_config(o, o.test_clips, o.seed + 1, test_mix), o.progress, "test world")?;
    let load = |root: &Path, split: Split| -> Result<Vec<Clip>> {
        Ok(madiff_data::load(Format::Synth, root, split, &madiff_data::LoadOptions::default())?)
    };
    Ok(Worlds {
        train: load(&train_root, Split::Train)?,
        val: load(&train_root, Split::Val)?,
        seen: load(&test_root, Split::Test)?,
        unseen: load(&test_root, Split::TestUnseen)?,
    })
}

/// Writes the synthetic world `cfg` to `root`, unless `root` already holds exactly that world
/// (its `.complete` marker records the same configuration: the generator is deterministic,
/// so the files would be the same) — a rerun of the demo then skips this stage.
fn synthesise(root: &Path, cfg: &madiff_synth::SynthConfig, progress: bool, what: &str) -> Result<()> {
    let marker = root.join(".complete");
    if std::fs::read_to_string(&marker).ok().as_deref() == Some(format!("{cfg:?}").as_str()) {
        tracing::info!("{what}: reusing {}", root.display());
        return Ok(());
    }
    let bar = madiff_experiment::progress::bar(
        cfg.clips as u64,
        progress,
        "{bar:30} {pos}/{len} clips {msg} {elapsed}",
    );
    bar.set_message(what.to_string());
    madiff_synth::write_dataset_with_progress(root, cfg, &|| bar.inc(1))
        .map_err(|e| TrainError::input(root, "synth", e.to_string()))?;
    madiff_files::write_atomic(&marker, format!("{cfg:?}").as_bytes())?;
    bar.finish_and_clear();
    Ok(())
}
