//! `clips.jsonl`: one JSON object per clip and hand with `id`, `hand`,
//! `n_valid`, `n_obs`, `past`, `future` (normalised [0, 1] of the protocol's target frame, not
//! centred), `valid` (per future point), `canvas`, `affordance` and `verb` (when known).

use crate::clip::{Canvas, Clip, Hand};
use crate::error::DataError;
use madiff_files::atomic::write_atomic;
use serde::Serialize;
use std::path::Path;

/// One exported line.
#[derive(Debug, Serialize)]
pub struct ExportRecord<'a> {
    /// The protocol's identifier.
    pub id: &'a str,
    /// `left` / `right`, or absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hand: Option<Hand>,
    /// Past + future points.
    pub n_valid: usize,
    /// Past points.
    pub n_obs: usize,
    /// Observed points.
    pub past: &'a [[f32; 2]],
    /// Points to predict.
    pub future: &'a [[f32; 2]],
    /// Ground-truth validity of each future point.
    pub valid: &'a [bool],
    /// `first`, `last` or `local`.
    pub canvas: Canvas,
    /// Contact points (possibly empty).
    pub affordance: &'a [[f32; 2]],
    /// Verb, when known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verb: Option<&'a str>,
}

impl<'a> From<&'a Clip> for ExportRecord<'a> {
    fn from(c: &'a Clip) -> Self {
        ExportRecord {
            id: &c.id,
            hand: c.hand,
            n_valid: c.n_valid(),
            n_obs: c.n_obs,
            past: c.past(),
            future: c.future(),
            valid: c.future_valid(),
            canvas: c.canvas,
            affordance: &c.affordance,
            verb: c.verb.as_deref(),
        }
    }
}

/// The JSON lines of `clips`, each ending in `\n`.
pub fn to_jsonl(clips: &[Clip]) -> String {
    let mut out = String::new();
    for c in clips {
        // Serialising plain numbers and strings cannot fail; NaN would become `null`.
        out.push_str(&serde_json::to_string(&ExportRecord::from(c)).unwrap_or_default());
        out.push('\n');
    }
    out
}

/// Write `clips` as JSON lines to `path`, atomically.
pub fn write_jsonl(path: &Path, clips: &[Clip]) -> Result<(), DataError> {
    Ok(write_atomic(path, to_jsonl(clips).as_bytes())?)
}
