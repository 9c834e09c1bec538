//! PNG figures: loss curves, trajectories over frames, hotspot maps.
//!
//! What it is for: the figures of `madiff train`, `predict`, `demo` and the report — a loss plot
//! ([`loss_curves`]), a prediction over its canvas frame ([`trajectory_overlay`]: past red,
//! samples faint white, mean bold white, true future blue, hotspot heatmap blended), a heatmap
//! on its own ([`hotspot_map`]) and a contact sheet of a clip's frames with its hand track
//! ([`track_over_frames`]), and scores over seeds as mean ± std bars ([`error_bars`]). Text
//! uses an embedded DejaVu Sans (no system fonts); every PNG is
//! written atomically (temporary file in the same folder, then rename).
//!
//! What it is not: no metric computation (`madiff-eval`), no video decoding (`madiff-geometry`).

#![warn(missing_docs)]

mod canvas;
pub mod colormap;
pub mod error;
pub mod errorbars;
mod font;
pub mod hands;
pub mod hotspot;
pub mod loss;
pub mod overlay;
pub mod png;
pub mod sheet;
pub mod video;

pub use error::{Result, VizError};
pub use errorbars::{error_bars, ErrorBar, ErrorPanel};
pub use hands::{draw_hands, HandDrawing};
pub use hotspot::{hotspot_map, hotspot_size};
pub use loss::{loss_curves, loss_curves_with, LossPlot};
pub use overlay::{overlay_size, render_overlay, trajectory_overlay, OverlayLayers};
pub use png::{write_png_atomic, write_png_scratch};
pub use sheet::{sheet_size, track_over_frames};
pub use video::VideoWriter;
