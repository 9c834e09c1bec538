//! The progress bars of long stages: one switch and one style for every caller.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` units drawn with `template` (indicatif's syntax, e.g.
/// `"{bar:30} {pos}/{len} steps {msg}"`), or a hidden one when `enabled` is false.
pub fn bar(len: u64, enabled: bool, template: &str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}
