//! Any ONNX model with an image input as a feature extractor: the frame normalised and laid out
//! as the model wants it, an optional text prompt ([`crate::prompt`]), and a tap (a graph output
//! or an intermediate node's output, exposed by [`crate::graph_taps`]) average-pooled to GLIP's
//! C×7×12 grid.

use crate::runtime::{take_output, Input, IntInput, OnnxModel, Provider};
use crate::{Result, VisionError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A tensor's memory layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// (1, C, H, W): PyTorch's.
    #[default]
    Nchw,
    /// (1, H, W, C): TensorFlow's.
    Nhwc,
}

/// A text prompt given to the model beside the image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextSpec {
    /// The `tokenizer.json`.
    pub tokenizer: String,
    /// The prompt ("hand", or "hand, which is cutting").
    pub prompt: String,
    /// The token-id input's name.
    #[serde(default = "default_ids")]
    pub input_ids: String,
    /// The attention-mask input's name (empty: the model takes none).
    #[serde(default = "default_mask")]
    pub attention_mask: String,
}

fn default_ids() -> String {
    "input_ids".into()
}

fn default_mask() -> String {
    "attention_mask".into()
}

fn default_input() -> String {
    "pixel_values".into()
}

/// How to run a model as a feature extractor (`[features.onnx]` of an experiment file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxMapSpec {
    /// The model file.
    pub model: String,
    /// The image input's name.
    #[serde(default = "default_input")]
    pub input: String,
    /// The image input's layout.
    #[serde(default)]
    pub layout: Layout,
    /// Per-channel mean subtracted from RGB values in [0, 1].
    #[serde(default)]
    pub mean: [f32; 3],
    /// Per-channel divisor after the mean (ImageNet: 0.229, 0.224, 0.225).
    #[serde(default = "unit_std")]
    pub std: [f32; 3],
    /// The tapped tensor: a graph output's name.
    #[serde(default)]
    pub tap: Option<String>,
    /// Or the output of the last node whose name starts with this (an intermediate tensor).
    #[serde(default)]
    pub tap_node: Option<String>,
    /// The tapped tensor's layout.
    #[serde(default)]
    pub tap_layout: Layout,
    /// Channels C of the tapped tensor.
    pub channels: usize,
    /// A text prompt, for models that take one.
    #[serde(default)]
    pub text: Option<TextSpec>,
}

fn unit_std() -> [f32; 3] {
    [1.0; 3]
}

impl OnnxMapSpec {
    /// Checks the values (not the files): a tap, channels, finite non-zero divisors. Returns the
    /// offending field and why.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        if self.tap.is_some() == self.tap_node.is_some() {
            return Err((
                "tap",
                "give exactly one of tap (a graph output) and tap_node (a node-name prefix)".into(),
            ));
        }
        if self.channels == 0 {
            return Err(("channels", "at least 1".into()));
        }
        if self.std.iter().any(|s| !s.is_finite() || *s == 0.0) || self.mean.iter().any(|m| !m.is_finite()) {
            return Err((
                "std",
                format!("mean {:?} and std {:?} must be finite, std non-zero", self.mean, self.std),
            ));
        }
        Ok(())
    }
}

/// A loaded feature extractor.
pub struct OnnxMap {
    model: OnnxModel,
    spec: OnnxMapSpec,
    tap: String,
    prompt: Option<crate::prompt::Prompt>,
}

impl OnnxMap {
    /// Loads the model `spec` names (relative paths from the current folder) and tokenises its
    /// prompt once.
    pub fn load(spec: &OnnxMapSpec, provider: Provider, threads: usize) -> Result<Self> {
        let path = PathBuf::from(&spec.model);
        if let Err((field, message)) = spec.check() {
            return Err(VisionError::Interface { path, field: field.into(), message });
        }
        let (model, tap) = match (&spec.tap, &spec.tap_node) {
            (Some(out), _) => (OnnxModel::load(&path, provider, threads)?, out.clone()),
            (None, Some(node)) => {
                let (m, mut names) = OnnxModel::load_with_taps(&path, provider, threads, &[node.as_str()])?;
                (m, names.remove(0))
            }
            (None, None) => unreachable!("checked above"),
        };
        let prompt = spec
            .text
            .as_ref()
            .map(|t| crate::prompt::encode(Path::new(&t.tokenizer), &t.prompt))
            .transpose()?;
        Ok(Self { model, spec: spec.clone(), tap, prompt })
    }

    /// Channels of the maps.
    pub fn channels(&self) -> usize {
        self.spec.channels
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        self.model.path()
    }

    /// The (C, 7, 12) map, channel-major, of a (3, h, w) RGB frame with values in [0, 1].
    pub fn map(&mut self, chw: &[f32], w: usize, h: usize) -> Result<Vec<f32>> {
        let path = self.model.path().to_path_buf();
        if chw.len() != 3 * w * h || w == 0 || h == 0 {
            return Err(VisionError::Interface {
                path,
                field: self.spec.input.clone(),
                message: format!("a (3, {h}, {w}) frame of {} values", chw.len()),
            });
        }
        let (mean, std) = (self.spec.mean, self.spec.std);
        let plane = w * h;
        let mut x = vec![0f32; 3 * plane];
        for c in 0..3 {
            for i in 0..plane {
                let v = (chw[c * plane + i] - mean[c]) / std[c];
                match self.spec.layout {
                    Layout::Nchw => x[c * plane + i] = v,
                    Layout::Nhwc => x[i * 3 + c] = v,
                }
            }
        }
        let shape = match self.spec.layout {
            Layout::Nchw => vec![1, 3, h, w],
            Layout::Nhwc => vec![1, h, w, 3],
        };
        let image = [Input { name: &self.spec.input, shape, data: &x }];
        let mut ints = Vec::new();
        if let (Some(p), Some(t)) = (&self.prompt, &self.spec.text) {
            ints.push(IntInput { name: &t.input_ids, shape: vec![1, p.ids.len()], data: &p.ids });
            if !t.attention_mask.is_empty() {
                ints.push(IntInput { name: &t.attention_mask, shape: vec![1, p.mask.len()], data: &p.mask });
            }
        }
        let mut out = self.model.run_with(&image, &ints)?;
        let map = take_output(&mut out, &self.tap, &path)?;
        let c = self.spec.channels;
        let dims = match (map.shape.as_slice(), self.spec.tap_layout) {
            ([1, ch, mh, mw], Layout::Nchw) if *ch == c => (*mh, *mw),
            ([1, mh, mw, ch], Layout::Nhwc) if *ch == c => (*mh, *mw),
            (s, l) => {
                return Err(VisionError::Interface {
                    path,
                    field: self.tap.clone(),
                    message: format!("shape {s:?}: expected a {l:?} map with {c} channels"),
                })
            }
        };
        Ok(pool_to_grid(&map.data, c, dims, self.spec.tap_layout))
    }
}

/// Average-pools a (C, H, W) map (or (H, W, C)) to (C, 7, 12): bin (i, j) averages rows
/// `⌊i·H/7⌋ .. ⌈(i+1)·H/7⌉` and the columns likewise, so a map smaller than the grid repeats.
pub fn pool_to_grid(map: &[f32], c: usize, (h, w): (usize, usize), layout: Layout) -> Vec<f32> {
    let at = |ch: usize, y: usize, x: usize| match layout {
        Layout::Nchw => map[(ch * h + y) * w + x],
        Layout::Nhwc => map[(y * w + x) * c + ch],
    };
    let bin =
        |i: usize, n: usize, size: usize| (i * size / n, ((i + 1) * size).div_ceil(n).max(i * size / n + 1));
    let mut out = vec![0f32; c * 84];
    for i in 0..7 {
        let (y0, y1) = bin(i, 7, h);
        for j in 0..12 {
            let (x0, x1) = bin(j, 12, w);
            let n = ((y1 - y0) * (x1 - x0)) as f32;
            for ch in 0..c {
                let mut s = 0f32;
                for y in y0..y1 {
                    for x in x0..x1 {
                        s += at(ch, y, x);
                    }
                }
                out[(ch * 7 + i) * 12 + j] = s / n;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_bins_in_both_layouts_and_repeats_small_maps() {
        // A 14×24 map of its row index pools to 7×12 with bin (i, j) = mean of rows 2i, 2i+1.
        let (c, h, w) = (2, 14, 24);
        let chw: Vec<f32> = (0..c * h * w).map(|k| ((k / w) % h) as f32).collect();
        let out = pool_to_grid(&chw, c, (h, w), Layout::Nchw);
        for i in 0..7 {
            assert_eq!(out[(7 + i) * 12 + 5], 2.0 * i as f32 + 0.5);
        }
        let hwc: Vec<f32> = (0..h * w * c).map(|k| (k / (w * c)) as f32).collect();
        assert_eq!(pool_to_grid(&hwc, c, (h, w), Layout::Nhwc), out);
        // A 1×1 map fills the grid.
        assert_eq!(
            pool_to_grid(&[3.0, 4.0], 2, (1, 1), Layout::Nchw),
            [vec![3.0; 84], vec![4.0; 84]].concat()
        );
    }

    #[test]
    fn specs_need_one_tap_channels_and_usable_divisors() {
        let spec: OnnxMapSpec =
            serde_json::from_str(r#"{"model": "m.onnx", "tap": "out", "channels": 8}"#).unwrap();
        assert_eq!((spec.input.as_str(), spec.layout, spec.std), ("pixel_values", Layout::Nchw, [1.0; 3]));
        assert!(spec.check().is_ok());
        let both = OnnxMapSpec { tap_node: Some("a/".into()), ..spec.clone() };
        assert_eq!(both.check().unwrap_err().0, "tap");
        let zero = OnnxMapSpec { std: [1.0, 0.0, 1.0], ..spec.clone() };
        assert_eq!(zero.check().unwrap_err().0, "std");
        assert_eq!(OnnxMapSpec { channels: 0, ..spec }.check().unwrap_err().0, "channels");
        assert!(serde_json::from_str::<OnnxMapSpec>(
            r#"{"model": "m", "tap": "o", "channels": 1, "colour": 1}"#
        )
        .is_err());
    }
}
