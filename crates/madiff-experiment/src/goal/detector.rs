//! The goal detector's network: stem (2×2, stride 2: 12 → width) → `depth` × [3×3 convolution
//! → ReLU] → 1×1 → one score per cell of the (h/2, w/2) map. Tensors are channels-last.

use crate::config::GoalConfig;
use crate::error::{Result, TrainError};
use crate::prepare::Prepared;
use candle_core::{Device, Tensor};
use madiff_model::linear::Linear;
use madiff_model::ops::{im2col3, relu};
use madiff_model::ParamStore;
use std::collections::HashMap;
use std::path::Path;

/// The (3, h/k, w/k) image of k×k block means of a (3, h, w) image of `[w, h]`, into `out`.
fn block_means(img: &[f32], [w, h]: [usize; 2], k: usize, out: &mut Vec<f32>) {
    let (sw, sh) = (w / k, h / k);
    out.clear();
    out.resize(3 * sh * sw, 0.0);
    let scale = 1.0 / (k * k) as f32;
    for c in 0..3 {
        for y in 0..sh * k {
            let row = &img[(c * h + y) * w..][..sw * k];
            let o = &mut out[(c * sh + y / k) * sw..][..sw];
            for (x, v) in row.iter().enumerate() {
                o[x / k] += v * scale;
            }
        }
    }
}

/// The detector and its own parameter store.
pub struct GoalDetector {
    store: ParamStore,
    stem: Linear,
    convs: Vec<Linear>,
    head: Linear,
    /// The prepared clips' frame (`features.input_size`).
    frame: [usize; 2],
    /// The detector's own frame (`features.goal.input_size`, else `frame`).
    input: [usize; 2],
    cfg: GoalConfig,
}

impl GoalDetector {
    /// A detector for prepared frames of `frame` = `[w, h]`, seen at `cfg.input_size` (each
    /// pixel the mean of its block of the frame; unset: the frame as it is; even sides, a whole
    /// factor of the frame's), its parameters drawn from `init_seed`, on `device`.
    pub fn new(device: &Device, init_seed: u64, frame: [usize; 2], cfg: &GoalConfig) -> Result<Self> {
        let input = cfg.frame(frame);
        if !input[0].is_multiple_of(2) || !input[1].is_multiple_of(2) || input[0] == 0 || input[1] == 0 {
            return Err(TrainError::config(
                "<goal detector>",
                "features.input_size",
                format!("the goal detector needs an even frame size, got {}×{}", input[0], input[1]),
            ));
        }
        if !frame[0].is_multiple_of(input[0])
            || !frame[1].is_multiple_of(input[1])
            || frame[0] / input[0] != frame[1] / input[1]
        {
            return Err(TrainError::config(
                "<goal detector>",
                "features.goal.input_size",
                format!(
                    "{}×{} is not the {}×{} frame divided by a whole factor",
                    input[0], input[1], frame[0], frame[1]
                ),
            ));
        }
        let store = ParamStore::new(device, init_seed, true);
        let root = store.root();
        let w = cfg.width;
        let stem = Linear::new(&root.pp("stem"), 12, w, true)?;
        let convs = (0..cfg.depth)
            .map(|i| Linear::new(&root.pp(format!("convs.{i}")), 9 * w, w, true))
            .collect::<madiff_model::Result<Vec<_>>>()?;
        let head = Linear::new(&root.pp("head"), w, 1, true)?;
        Ok(Self { store, stem, convs, head, frame, input, cfg: cfg.clone() })
    }

    /// The detector's parameters (names relative to the detector: `stem.weight`, …).
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// The settings it was built with.
    pub fn config(&self) -> &GoalConfig {
        &self.cfg
    }

    /// The prepared frames' size `[w, h]` (what [`GoalDetector::new`] was given).
    pub fn input_size(&self) -> [usize; 2] {
        self.frame
    }

    /// The size `[w, h]` the detector sees frames at.
    pub fn detector_size(&self) -> [usize; 2] {
        self.input
    }

    /// Copies `tensors` (by the detector's own names) into its parameters; every parameter
    /// must be there with its shape. Errors name `path`.
    pub fn load(&self, tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
        Ok(self.store.load(tensors, path)?)
    }

    /// The score map's (rows, columns).
    pub fn grid(&self) -> (usize, usize) {
        (self.input[1] / 2, self.input[0] / 2)
    }

    /// (B, h/2, w/2, 12) space-to-depth stack of the clips' frames at the detector's (3, h, w)
    /// size (block means of larger prepared frames), each mirrored left-right where `mirror[i]`.
    pub fn stack(&self, items: &[&Prepared], mirror: &[bool]) -> Result<Tensor> {
        let [w, h] = self.input;
        let [fw, fh] = self.frame;
        let (gh, gw) = self.grid();
        let mut v = Vec::with_capacity(items.len() * gh * gw * 12);
        let mut small = Vec::new();
        for (i, p) in items.iter().enumerate() {
            let img = match &p.image {
                Some(img) if img.len() == 3 * fh * fw => img,
                _ => {
                    return Err(TrainError::input(
                        format!("clip {}", p.index),
                        "image",
                        format!("no {fw}×{fh} frame for the goal detector"),
                    ))
                }
            };
            let img = if self.frame == self.input {
                img.as_slice()
            } else {
                block_means(img, self.frame, fw / w, &mut small);
                small.as_slice()
            };
            let flip = mirror.get(i).copied().unwrap_or(false);
            for r in 0..gh {
                for c in 0..gw {
                    for ch in 0..3 {
                        for dy in 0..2 {
                            for dx in 0..2 {
                                let x = 2 * c + dx;
                                let x = if flip { w - 1 - x } else { x };
                                v.push(img[(ch * h + 2 * r + dy) * w + x]);
                            }
                        }
                    }
                }
            }
        }
        Ok(Tensor::from_vec(v, (items.len(), gh, gw, 12), self.store.device())?)
    }

    /// Scores (B, h/2 · w/2) of a stack from [`Self::stack`].
    pub fn logits(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let mut y = relu(&self.stem.forward(x)?)?;
        for conv in &self.convs {
            y = relu(&conv.forward(&im2col3(&y)?)?)?;
        }
        let (gh, gw) = self.grid();
        self.head.forward(&y)?.reshape((b, gh * gw))
    }

    /// (B, 3) from scores: the centre of the best cell in centred frame coordinates
    /// `[−0.5, 0.5]`, refined by the softmax's expectation over its 5×5 neighbourhood, and the
    /// neighbourhood's share of the probability (a confidence). No gradient.
    pub fn locate(&self, logits: &Tensor) -> candle_core::Result<Tensor> {
        let (gh, gw) = self.grid();
        let p = candle_nn::ops::softmax(logits, 1)?.to_vec2::<f32>()?;
        let mut out = Vec::with_capacity(p.len() * 3);
        for row in &p {
            let best = row.iter().enumerate().fold(0, |b, (i, v)| if *v > row[b] { i } else { b });
            let (r0, c0) = ((best / gw) as i64, (best % gw) as i64);
            let (mut sx, mut sy, mut mass) = (0f32, 0f32, 0f32);
            for r in (r0 - 2).max(0)..=(r0 + 2).min(gh as i64 - 1) {
                for c in (c0 - 2).max(0)..=(c0 + 2).min(gw as i64 - 1) {
                    let v = row[r as usize * gw + c as usize];
                    sx += v * ((c as f32 + 0.5) / gw as f32 - 0.5);
                    sy += v * ((r as f32 + 0.5) / gh as f32 - 0.5);
                    mass += v;
                }
            }
            out.extend([sx / mass, sy / mass, mass]);
        }
        Tensor::from_vec(out, (p.len(), 3), self.store.device())
    }

    /// Mean cross-entropy of the score softmax against a Gaussian of σ `sigma` cells around
    /// each goal; clips without a goal inside the frame do not count. `None` when none does.
    pub fn loss(&self, logits: &Tensor, goals: &[Option<[f32; 2]>], sigma: f64) -> Result<Option<Tensor>> {
        let (gh, gw) = self.grid();
        let mut target = vec![0f32; goals.len() * gh * gw];
        let mut used = 0usize;
        for (i, g) in goals.iter().enumerate() {
            let Some(g) = g.filter(|g| g[0].abs() < 0.5 && g[1].abs() < 0.5) else { continue };
            // Goal in cell units (cell centres at integer + 0.5).
            let (gx, gy) = ((g[0] as f64 + 0.5) * gw as f64, (g[1] as f64 + 0.5) * gh as f64);
            let row = &mut target[i * gh * gw..(i + 1) * gh * gw];
            let mut sum = 0.0;
            for r in 0..gh {
                for c in 0..gw {
                    let (dx, dy) = (c as f64 + 0.5 - gx, r as f64 + 0.5 - gy);
                    let v = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
                    row[r * gw + c] = v as f32;
                    sum += v;
                }
            }
            row.iter_mut().for_each(|v| *v /= sum as f32);
            used += 1;
        }
        if used == 0 {
            return Ok(None);
        }
        let t = Tensor::from_vec(target, (goals.len(), gh * gw), self.store.device())?;
        let logp = candle_nn::ops::log_softmax(logits, 1)?;
        Ok(Some((t * logp)?.sum_all()?.affine(-1.0 / used as f64, 0.0)?))
    }

    /// (B, 3) located goals of `items` (no gradient).
    pub fn locate_items(&self, items: &[&Prepared]) -> Result<Tensor> {
        let x = self.stack(items, &[])?;
        Ok(self.locate(&self.logits(&x)?.detach())?)
    }

    /// The `[x, y, confidence]` of one clip's frame, located on its own (so that the answer
    /// never depends on which clips share a batch).
    pub fn locate_one(&self, p: &Prepared) -> Result<[f32; 3]> {
        let row = self.locate_items(&[p])?.to_vec2::<f32>()?;
        Ok([row[0][0], row[0][1], row[0][2]])
    }
}
