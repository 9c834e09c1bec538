//! Where the files that `scripts/setup-assets.sh` installs are found at run time.
//!
//! One convention for every asset ([`Asset`]): its own variable naming the file
//! (`$MADIFF_FFMPEG`, `$MADIFF_ONNXRUNTIME`, `$MADIFF_PALM_MODEL`, `$MADIFF_LANDMARK_MODEL`,
//! `$MADIFF_MOBILENET_V2`), then `<relative>` below the assets folder `$MADIFF_ASSETS`, then
//! below `.assets/` in the current directory or any folder above it (a clone of madiff and the
//! folders inside it). Nothing is looked up at a path fixed when the binary was built.

use std::path::{Path, PathBuf};

/// An installed file: its path below the assets folder and the variable that can name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Asset {
    /// Path below the assets folder, e.g. `hands/palm_detection_full.onnx`.
    pub relative: &'static str,
    /// The environment variable naming the file itself.
    pub env_var: &'static str,
}

/// The variable naming the assets folder (what `scripts/setup-assets.sh` writes as `.assets/`).
pub const ASSETS_DIR_VAR: &str = "MADIFF_ASSETS";

/// A static ffmpeg build.
pub const FFMPEG: Asset = Asset { relative: "ffmpeg/ffmpeg", env_var: "MADIFF_FFMPEG" };
/// ONNX Runtime's shared library (from the PyPI `onnxruntime` wheel).
pub const ONNXRUNTIME: Asset =
    Asset { relative: "onnxruntime/libonnxruntime.so", env_var: "MADIFF_ONNXRUNTIME" };
/// MediaPipe's palm detector.
pub const PALM_MODEL: Asset =
    Asset { relative: "hands/palm_detection_full.onnx", env_var: "MADIFF_PALM_MODEL" };
/// MediaPipe's hand landmark model.
pub const LANDMARK_MODEL: Asset =
    Asset { relative: "hands/hand_landmark_full.onnx", env_var: "MADIFF_LANDMARK_MODEL" };
/// torchvision's ImageNet MobileNetV2 weights.
pub const MOBILENET_V2: Asset =
    Asset { relative: "mobilenet/mobilenet_v2-b0353104.pth", env_var: "MADIFF_MOBILENET_V2" };

impl Asset {
    /// The file's name, e.g. `palm_detection_full.onnx`.
    pub fn file_name(&self) -> &'static str {
        self.relative.rsplit('/').next().unwrap_or(self.relative)
    }

    /// The installed file (see the module doc), or `None` when no candidate is an existing file.
    pub fn find(&self) -> Option<PathBuf> {
        let named = std::env::var_os(self.env_var).map(PathBuf::from).filter(|p| p.is_file());
        named.or_else(|| find_below_assets(self.relative))
    }

    /// Where the setup script installs it, relative to a clone: `.assets/<relative>` (for
    /// messages and defaults shown to users).
    pub fn default_path(&self) -> PathBuf {
        Path::new(".assets").join(self.relative)
    }

    /// How to provide it, for an error message: the setup script, the file variable or the
    /// assets folder variable.
    pub fn hint(&self) -> String {
        format!(
            "run scripts/setup-assets.sh in a clone of madiff (installs {}), set ${} to the file, or ${ASSETS_DIR_VAR} to the assets folder",
            self.default_path().display(),
            self.env_var
        )
    }
}

/// `<relative>` below `$MADIFF_ASSETS`, else below `.assets/` in the current directory or a
/// folder above it; `None` when neither is an existing file.
pub fn find_below_assets(relative: &str) -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os(ASSETS_DIR_VAR) {
        let cand = PathBuf::from(dir).join(relative);
        if cand.is_file() {
            return Some(cand);
        }
    }
    let mut dir = std::env::current_dir().ok();
    while let Some(d) = dir {
        let cand = d.join(".assets").join(relative);
        if cand.is_file() {
            return Some(cand);
        }
        dir = d.parent().map(Path::to_path_buf);
    }
    None
}

/// The ffmpeg executable: [`FFMPEG`] as installed (see the module doc), then `ffmpeg` on PATH.
pub fn ffmpeg() -> Option<PathBuf> {
    if let Some(p) = FFMPEG.find() {
        return Some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join("ffmpeg")).find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("madiff-assets-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn the_file_variable_wins_when_it_names_a_file() {
        let dir = temp("a");
        let file = dir.join("tool");
        std::fs::write(&file, b"x").unwrap();
        std::env::set_var("MADIFF_TEST_ASSET_A", &file);
        let asset = Asset { relative: "no/such/file", env_var: "MADIFF_TEST_ASSET_A" };
        assert_eq!(asset.find(), Some(file.clone()));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_asset_is_none_and_its_hint_names_both_variables() {
        std::env::set_var("MADIFF_TEST_ASSET_B", "/definitely/not/here");
        let asset = Asset { relative: "no/such/asset-file", env_var: "MADIFF_TEST_ASSET_B" };
        assert_eq!(asset.find(), None);
        assert_eq!(asset.file_name(), "asset-file");
        let hint = asset.hint();
        assert!(hint.contains("$MADIFF_TEST_ASSET_B") && hint.contains("$MADIFF_ASSETS"), "{hint}");
        assert!(hint.contains(".assets/no/such/asset-file"), "{hint}");
    }

    #[test]
    fn the_assets_folder_variable_is_searched_below() {
        // The only test that sets $MADIFF_ASSETS: the others do not depend on it.
        let dir = temp("c");
        std::fs::create_dir_all(dir.join("kind")).unwrap();
        std::fs::write(dir.join("kind/unique-asset-c"), b"x").unwrap();
        std::env::set_var(ASSETS_DIR_VAR, &dir);
        let found = find_below_assets("kind/unique-asset-c");
        std::env::remove_var(ASSETS_DIR_VAR);
        assert_eq!(found, Some(dir.join("kind/unique-asset-c")));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
