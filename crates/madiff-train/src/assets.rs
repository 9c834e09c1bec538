//! Optional real assets installed by `scripts/setup-assets.sh` under `<repo>/.assets/`.

use std::path::PathBuf;

/// The folder of scikit-image photos used as extra textures, when installed: `$MADIFF_ASSETS/
/// skimage`, else `.assets/skimage` in the current folder or one above it.
pub fn photo_dir() -> Option<PathBuf> {
    if let Some(root) = std::env::var_os("MADIFF_ASSETS") {
        let p = PathBuf::from(root).join("skimage");
        return p.is_dir().then_some(p);
    }
    let mut dir = std::env::current_dir().ok();
    while let Some(d) = dir {
        let p = d.join(".assets").join("skimage");
        if p.is_dir() {
            return Some(p);
        }
        dir = d.parent().map(PathBuf::from);
    }
    None
}
