//! The embedded font: DejaVu Sans 2.37 (Debian `fonts-dejavu-core` 2.37-6, Bitstream Vera
//! licence in `assets/DejaVuSans-LICENSE.txt`), registered with plotters' ab_glyph text
//! renderer so figures never depend on system fonts.

use plotters::style::FontStyle;
use std::sync::Once;

/// The TTF bytes.
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The family name figures use for text.
pub const FAMILY: &str = "sans-serif";

/// Registers the embedded font under [`FAMILY`] (idempotent, thread-safe).
pub fn ensure_registered() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TTF shipped with the crate; a failure here would be a packaging
        // error that the tests catch (text would then be silently missing).
        let ok = plotters::style::register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok();
        debug_assert!(ok, "embedded DejaVu Sans failed to parse");
    });
}

#[cfg(test)]
mod tests {
    #[test]
    fn embedded_font_parses() {
        assert!(plotters::style::register_font(
            "test-family",
            plotters::style::FontStyle::Normal,
            super::DEJAVU_SANS
        )
        .is_ok());
    }
}
