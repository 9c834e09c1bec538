//! Where the files that `scripts/setup-assets.sh` installs are found at run time.
//!
//! One lookup order for every asset (ffmpeg, ONNX Runtime, the hand models): an environment
//! variable naming the file, then `.assets/<relative>` in the current directory or any folder
//! above it, then the `.assets/` of the repository this binary was built from.

use std::path::{Path, PathBuf};

/// Finds the asset at `.assets/<relative>` (see the module doc), trying `$env_var` first.
/// `None` when no candidate is an existing file.
pub fn find(env_var: &str, relative: &str) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(env_var) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Some(p);
        }
    }
    find_installed(relative)
}

/// Finds `.assets/<relative>` in the current directory or a folder above it, then in the
/// repository this binary was built from.
pub fn find_installed(relative: &str) -> Option<PathBuf> {
    let mut dir = std::env::current_dir().ok();
    while let Some(d) = dir {
        let cand = d.join(".assets").join(relative);
        if cand.is_file() {
            return Some(cand);
        }
        dir = d.parent().map(Path::to_path_buf);
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.assets").join(relative);
    repo.is_file().then(|| std::fs::canonicalize(&repo).unwrap_or(repo))
}

/// The ffmpeg executable: `$MADIFF_FFMPEG`, then `.assets/ffmpeg/ffmpeg` (see the module doc),
/// then `ffmpeg` on PATH.
pub fn ffmpeg() -> Option<PathBuf> {
    if let Some(p) = find("MADIFF_FFMPEG", "ffmpeg/ffmpeg") {
        return Some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join("ffmpeg")).find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variable_wins_when_it_names_a_file() {
        let dir = std::env::temp_dir().join(format!("madiff-assets-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("tool");
        std::fs::write(&file, b"x").unwrap();
        std::env::set_var("MADIFF_TEST_ASSET_A", &file);
        assert_eq!(find("MADIFF_TEST_ASSET_A", "no/such/file"), Some(file.clone()));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_asset_is_none() {
        std::env::set_var("MADIFF_TEST_ASSET_B", "/definitely/not/here");
        assert_eq!(find("MADIFF_TEST_ASSET_B", "no/such/asset-file"), None);
    }
}
