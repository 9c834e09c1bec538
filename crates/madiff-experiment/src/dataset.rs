//! Loading a split of a dataset by name, as the CLI and the demo ask for it.

use crate::error::{Result, TrainError};
use madiff_data::{Clip, Format, LoadOptions, Split};
use std::path::Path;

/// Parses a format name (`egopat3d`, `h2o`, `ek100`, `ek55`, `egtea`, `synth`, `user`); `auto`
/// picks `synth` when `root/synth_manifest.json` exists and `egopat3d` otherwise.
pub fn parse_format(name: &str, root: &Path) -> Result<Format> {
    if name == "auto" {
        return Ok(if root.join("synth_manifest.json").exists() { Format::Synth } else { Format::EgoPat3d });
    }
    name.parse::<Format>().map_err(|e| TrainError::config(root, "format", e.to_string()))
}

/// Parses a split name (`train`, `val`, `test`, `test_unseen` / `test_novel`).
pub fn parse_split(name: &str, root: &Path) -> Result<Split> {
    name.parse::<Split>().map_err(|e| TrainError::config(root, "split", e.to_string()))
}

/// The clips of one split.
pub fn load_split(format: Format, root: &Path, split: Split) -> Result<Vec<Clip>> {
    Ok(madiff_data::load(format, root, split, &LoadOptions::default())?)
}
