//! The palm detector's hand-aware feature map: MediaPipe's palm detection network (ONNX, run by
//! ONNX Runtime) read at an intermediate PReLU layer, a 256×12×12 stride-16 map of the 192²
//! letterboxed frame, resampled over the frame's own rows to GLIP's 256×7×12 grid. These are a
//! hand detector's features (trained to find palms), not a vision-language model's.

use crate::runtime::{take_output, Input, OnnxModel, Provider};
use crate::{Result, VisionError};
use std::path::Path;

/// Names of the nodes whose last one gives the map.
pub const TAP_PREFIX: &str = "model_1/model/p_re_lu_22/";
/// The detector's input side.
const SIDE: usize = 192;
/// Cells of the map per side and its stride.
const CELLS: usize = 12;
const STRIDE: usize = SIDE / CELLS;
/// Channels of the map.
pub const CHANNELS: usize = 256;

/// The palm detector with its feature map exposed.
pub struct PalmMap {
    model: OnnxModel,
    tap: String,
}

impl PalmMap {
    /// Loads the palm detector at `path` (MediaPipe's `palm_detection_full.onnx`).
    pub fn load(path: &Path, provider: Provider, threads: usize) -> Result<Self> {
        let (model, mut names) = OnnxModel::load_with_taps(path, provider, threads, &[TAP_PREFIX])?;
        Ok(Self { model, tap: names.remove(0) })
    }

    /// The (256, 7, 12) map, channel-major, of a (3, h, w) RGB frame with values in [0, 1] (w ≥ h).
    pub fn map(&mut self, chw: &[f32], w: usize, h: usize) -> Result<Vec<f32>> {
        let path = self.model.path().to_path_buf();
        let bad =
            |m: String| VisionError::Interface { path: path.clone(), field: "input".into(), message: m };
        if chw.len() != 3 * w * h || w == 0 || h == 0 || h > w {
            return Err(bad(format!(
                "a (3, {h}, {w}) frame of {} values (width at least its height)",
                chw.len()
            )));
        }
        let (input, rows) = letterbox(chw, w, h);
        let mut out =
            self.model.run(&[Input { name: "input_1", shape: vec![1, SIDE, SIDE, 3], data: &input }])?;
        let map = take_output(&mut out, &self.tap, &path)?;
        let cells = CELLS * CELLS * CHANNELS;
        if map.data.len() != cells {
            return Err(VisionError::Interface {
                path,
                field: self.tap.clone(),
                message: format!("expected {cells} values (12×12×256), got shape {:?}", map.shape),
            });
        }
        // TensorFlow's layout (1, 12, 12, 256) unless the channels come first.
        let hwc = map.shape.last() == Some(&CHANNELS);
        Ok(resample_rows(&map.data, hwc, rows))
    }
}

/// The detector's input (192, 192, 3) for a (3, h, w) frame in [0, 1]: scaled to 192 wide by area
/// averaging, centred vertically, zero above and below (as the detector's letterbox); returns it
/// with the rows `[top, bottom)` the frame covers.
pub fn letterbox(chw: &[f32], w: usize, h: usize) -> (Vec<f32>, (f32, f32)) {
    let s = SIDE as f32 / w as f32;
    let rows = ((h as f32 * s).round() as usize).clamp(1, SIDE);
    let top = (SIDE - rows) / 2;
    let mut out = vec![0f32; SIDE * SIDE * 3];
    for y in 0..rows {
        let (y0, y1) = span(y, rows, h);
        for x in 0..SIDE {
            let (x0, x1) = span(x, SIDE, w);
            for c in 0..3 {
                let plane = &chw[c * w * h..(c + 1) * w * h];
                let mut sum = 0f32;
                for yy in y0..y1 {
                    sum += plane[yy * w + x0..yy * w + x1].iter().sum::<f32>();
                }
                out[((top + y) * SIDE + x) * 3 + c] = sum / ((y1 - y0) * (x1 - x0)) as f32;
            }
        }
    }
    (out, (top as f32, (top + rows) as f32))
}

/// The source pixels `[a, b)` that output pixel `i` of `n` averages out of `m` (at least one).
fn span(i: usize, n: usize, m: usize) -> (usize, usize) {
    let a = i * m / n;
    let b = ((i + 1) * m / n).max(a + 1).min(m);
    (a.min(m - 1), b)
}

/// The 12×12 map's values over input rows `[top, bottom)` resampled (bilinear, at cell centres)
/// to 7×12, channel-major.
pub fn resample_rows(map: &[f32], hwc: bool, (top, bottom): (f32, f32)) -> Vec<f32> {
    let at = |c: usize, y: usize, x: usize| {
        if hwc {
            map[(y * CELLS + x) * CHANNELS + c]
        } else {
            map[(c * CELLS + y) * CELLS + x]
        }
    };
    let mut out = vec![0f32; CHANNELS * 7 * 12];
    let step = (bottom - top) / 7.0;
    for i in 0..7 {
        // Input row of the target row's centre, in cell units (cell k's centre is k + 0.5).
        let cy = ((top + (i as f32 + 0.5) * step) / STRIDE as f32 - 0.5).clamp(0.0, (CELLS - 1) as f32);
        let (y0, t) = (cy.floor() as usize, cy - cy.floor());
        let y1 = (y0 + 1).min(CELLS - 1);
        for c in 0..CHANNELS {
            for x in 0..12 {
                out[(c * 7 + i) * 12 + x] = (1.0 - t) * at(c, y0, x) + t * at(c, y1, x);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wide_frame_fills_the_middle_rows_of_the_letterbox() {
        // 384×224 → 192×112 at rows 40..152, each value the mean of a 2×2 block.
        let (w, h) = (384, 224);
        let chw: Vec<f32> = (0..3 * w * h).map(|i| ((i % w) / 2) as f32 / 191.0).collect();
        let (lb, rows) = letterbox(&chw, w, h);
        assert_eq!(rows, (40.0, 152.0));
        assert_eq!(lb[(10 * SIDE + 5) * 3], 0.0);
        assert!((lb[(100 * SIDE + 95) * 3 + 1] - 95.0 / 191.0).abs() < 1e-6);
        assert_eq!(lb[(160 * SIDE + 95) * 3 + 2], 0.0);
    }

    #[test]
    fn rows_are_resampled_between_cell_centres_in_both_layouts() {
        // Value = the cell's row index: target row i lands at cell 2.5 + i for rows 40..152.
        let hwc: Vec<f32> = (0..CELLS * CELLS * CHANNELS).map(|k| (k / (CELLS * CHANNELS)) as f32).collect();
        let out = resample_rows(&hwc, true, (40.0, 152.0));
        for i in 0..7 {
            assert!((out[(5 * 7 + i) * 12 + 3] - (2.5 + i as f32)).abs() < 1e-5, "row {i}");
        }
        let chw: Vec<f32> = (0..CELLS * CELLS * CHANNELS).map(|k| ((k / CELLS) % CELLS) as f32).collect();
        assert_eq!(resample_rows(&chw, false, (40.0, 152.0)), out);
        // A square frame covers all 12 rows.
        let sq = resample_rows(&hwc, true, (0.0, 192.0));
        assert!(sq[0] > 0.0 && sq[6 * 12] < 11.0);
    }
}
