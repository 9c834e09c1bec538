//! torchvision's ImageNet MobileNetV2 (`mobilenet_v2-b0353104.pth`) in candle.
//!
//! The network: a 3×3 stride-2 stem (32 channels), 17 inverted residual blocks (expansion t,
//! output channels c, repeats n, first stride s: (1,16,1,1), (6,24,2,2), (6,32,3,2), (6,64,4,2),
//! (6,96,3,1), (6,160,3,2), (6,320,1,1)), a 1×1 head to 1280 channels, ReLU6 after every
//! convolution but the blocks' projections; the classifier is global average pooling and a
//! 1280 → 1000 linear layer. Batch norms (ε = 1e-5) are folded into the convolutions at load, so
//! the network is the evaluation-mode one. 1×1 convolutions are matrix products; depthwise
//! convolutions are one direct loop on the CPU and nine shifted multiply-adds of candle ops
//! elsewhere ([`super::depthwise`], with a backward on both), so the module runs on any device
//! candle does.
//!
//! Feature taps: the stride-16 map (after block 13, 96 channels) and the stride-32 map (after the
//! head, 1280 channels); a 224×384 input gives 14×24 and 7×12, the latter GLIP's grid.
//!
//! For fine-tuning, the network splits before the last n stages of a tap:
//! [`MobileNetV2::prefix_features`] is the frozen start's map, and [`MobileNetV2::suffix`] the
//! rest as a [`Suffix`] whose weights can be made trainable.

use crate::error::{Result, VisionError};
use candle_core::{DType, Device, Tensor};
use image::RgbImage;
use madiff_data::npy::{ArrayData, NdArray};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Which feature map [`MobileNetV2::features`] returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tap {
    /// After block 13: 96 channels at stride 16.
    Stride16,
    /// After the 1×1 head: 1280 channels at stride 32.
    Stride32,
}

/// A convolution with its batch norm folded in (weight, bias) and whether ReLU6 follows.
#[derive(Clone)]
struct Conv {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    kind: Kind,
    relu6: bool,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// Dense 3×3, padding 1 (the stem).
    Dense3,
    /// Depthwise 3×3, padding 1.
    Depthwise3,
    /// 1×1.
    Pointwise,
}

#[derive(Clone)]
struct Block {
    expand: Option<Conv>,
    depthwise: Conv,
    project: Conv,
    residual: bool,
}

/// The network with its weights on one device.
pub struct MobileNetV2 {
    stem: Conv,
    blocks: Vec<Block>,
    head: Conv,
    classifier: (Tensor, Tensor),
    path: PathBuf,
}

/// Block settings (t, c, n, s) of MobileNetV2.
const SETTINGS: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

/// ImageNet's per-channel mean and standard deviation (RGB, values in `[0, 1]`).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// `img` resized to `width`×`height` (bilinear) as a (3, height, width) tensor normalised with
/// ImageNet's mean and standard deviation.
pub fn imagenet_input(img: &RgbImage, width: u32, height: u32, device: &Device) -> Result<Tensor> {
    let v = crate::input::chw_input(img, [width, height], crate::input::InputScale::ImageNet);
    Tensor::from_vec(v, (3, height as usize, width as usize), device).map_err(candle_err)
}

/// Normalises one (3, H, W) RGB image with values in `[0, 1]` by ImageNet's mean and standard
/// deviation, in place.
pub fn imagenet_normalise(chw: &mut [f32]) {
    let plane = (chw.len() / 3).max(1);
    for (channel, (m, s)) in chw.chunks_mut(plane).zip(IMAGENET_MEAN.iter().zip(&IMAGENET_STD)) {
        channel.iter_mut().for_each(|x| *x = (*x - m) / s);
    }
}

/// Refuses a batch that is not (B, 3, H, W) with H and W positive multiples of 32.
fn check_input(x: &Tensor) -> Result<()> {
    let (_, c, h, w) = x.dims4().map_err(candle_err)?;
    if c != 3 || h % 32 != 0 || w % 32 != 0 || h == 0 || w == 0 {
        return Err(VisionError::Frame {
            what: "mobilenet_v2 input".into(),
            message: format!("{:?}: expected (B, 3, H, W) with H and W multiples of 32", x.dims()),
        });
    }
    Ok(())
}

fn candle_err(e: candle_core::Error) -> VisionError {
    VisionError::Frame { what: "mobilenet_v2".into(), message: e.to_string() }
}

impl MobileNetV2 {
    /// Loads torchvision's weights (its legacy-format `torch.save` file) onto `device`.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        if !path.is_file() {
            return Err(VisionError::ModelMissing {
                path: path.to_path_buf(),
                hint: madiff_files::assets::MOBILENET_V2.hint(),
            });
        }
        let ck = madiff_data::torch_legacy::read_legacy(path).map_err(|e| VisionError::Interface {
            path: path.into(),
            field: "file".into(),
            message: e.to_string(),
        })?;
        let sd: HashMap<String, NdArray> = ck
            .state_dict()
            .map_err(|e| VisionError::Interface {
                path: path.into(),
                field: "state dict".into(),
                message: e.to_string(),
            })?
            .into_iter()
            .collect();
        let w = Weights { sd: &sd, path, device };
        let (stem, blocks, head) = build(|spec| w.conv(&spec))?;
        let classifier =
            (w.tensor("classifier.1.weight", &[1000, 1280])?, w.tensor("classifier.1.bias", &[1000])?);
        Ok(Self { stem, blocks, head, classifier, path: path.to_path_buf() })
    }

    /// The weight file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Channels of a tap's map.
    pub fn channels(tap: Tap) -> usize {
        match tap {
            Tap::Stride16 => 96,
            Tap::Stride32 => 1280,
        }
    }

    /// Stages of inverted residual blocks (rows of the block settings) that come before the map
    /// at `tap`: all 7 for the stride-32 map, the first 5 (through block 13) for the stride-16
    /// map.
    pub fn stages(tap: Tap) -> usize {
        match tap {
            Tap::Stride32 => SETTINGS.len(),
            Tap::Stride16 => 5,
        }
    }

    /// Blocks `[first, end)` of the last `n` stages before `tap`, the first one's input channels
    /// and stride.
    fn split(tap: Tap, n: usize) -> Result<(usize, usize, usize, usize)> {
        let k = Self::stages(tap);
        if n == 0 || n > k {
            return Err(VisionError::Frame {
                what: "mobilenet_v2 split".into(),
                message: format!(
                    "{n} stages: the {} map comes after {k} stages (1 to {k} can be split off)",
                    match tap {
                        Tap::Stride32 => "stride-32",
                        Tap::Stride16 => "stride-16",
                    }
                ),
            });
        }
        let kept = &SETTINGS[..k - n];
        let first = kept.iter().map(|s| s.2).sum();
        let end = SETTINGS[..k].iter().map(|s| s.2).sum();
        let channels = kept.last().map_or(32, |s| s.1);
        let stride = kept.iter().fold(2, |acc, s| acc * s.3);
        Ok((first, end, channels, stride))
    }

    /// The map of a (B, 3, H, W) ImageNet-normalised batch just before the last `n` stages of
    /// `tap` (the input of [`MobileNetV2::suffix`]): (B, C, H/s, W/s) with the suffix's
    /// [`Suffix::input_channels`] and [`Suffix::input_stride`].
    pub fn prefix_features(&self, x: &Tensor, tap: Tap, n: usize) -> Result<Tensor> {
        check_input(x)?;
        let (first, ..) = Self::split(tap, n)?;
        let mut y = self.stem.forward(x)?;
        for b in &self.blocks[..first] {
            y = b.forward(&y)?;
        }
        Ok(y)
    }

    /// The network from the last `n` stages before `tap` on (1 ≤ n ≤ [`MobileNetV2::stages`]),
    /// as a module of its own: [`Suffix::forward`] of [`MobileNetV2::prefix_features`] is
    /// [`MobileNetV2::grid_features`].
    pub fn suffix(&self, tap: Tap, n: usize) -> Result<Suffix> {
        let (first, end, in_channels, in_stride) = Self::split(tap, n)?;
        Ok(Suffix {
            first,
            blocks: self.blocks[first..end].to_vec(),
            head: (tap == Tap::Stride32).then(|| self.head.clone()),
            pool: tap == Tap::Stride16,
            in_channels,
            in_stride,
        })
    }

    /// The feature map at `tap` of a (B, 3, H, W) ImageNet-normalised batch (H and W multiples
    /// of 32).
    pub fn features(&self, x: &Tensor, tap: Tap) -> Result<Tensor> {
        check_input(x)?;
        let mut y = self.stem.forward(x)?;
        for (i, b) in self.blocks.iter().enumerate() {
            y = b.forward(&y)?;
            if tap == Tap::Stride16 && i + 1 == 13 {
                return Ok(y);
            }
        }
        self.head.forward(&y)
    }

    /// The map at `tap` on GLIP's 7×12 grid for a (B, 3, 224, 384) batch: the stride-32 map as it
    /// is, the stride-16 map (14×24) average-pooled 2×2.
    pub fn grid_features(&self, x: &Tensor, tap: Tap) -> Result<Tensor> {
        let map = self.features(x, tap)?;
        match tap {
            Tap::Stride32 => Ok(map),
            Tap::Stride16 => map.avg_pool2d(2).map_err(candle_err),
        }
    }

    /// ImageNet class scores (logits) of a (B, 3, H, W) batch.
    pub fn classify(&self, x: &Tensor) -> Result<Tensor> {
        let f = self.features(x, Tap::Stride32)?;
        let pooled = f.mean((2, 3)).map_err(candle_err)?;
        let (w, b) = &self.classifier;
        pooled.matmul(&w.t().map_err(candle_err)?).and_then(|y| y.broadcast_add(b)).map_err(candle_err)
    }
}

impl Block {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut y = match &self.expand {
            Some(e) => e.forward(x)?,
            None => x.clone(),
        };
        y = self.depthwise.forward(&y)?;
        y = self.project.forward(&y)?;
        if self.residual {
            y = (y + x).map_err(candle_err)?;
        }
        Ok(y)
    }
}

impl Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = match self.kind {
            Kind::Dense3 => x
                .conv2d(&self.weight, 1, self.stride, 1, 1)
                .and_then(|y| y.broadcast_add(&self.bias.reshape((1, (), 1, 1))?)),
            Kind::Pointwise => {
                let (b, c, h, w) = x.dims4().map_err(candle_err)?;
                let co = self.weight.dim(0).map_err(candle_err)?;
                x.reshape((b, c, h * w))
                    .and_then(|x| self.weight.reshape((co, c))?.broadcast_matmul(&x))
                    .and_then(|y| y.broadcast_add(&self.bias.reshape((1, co, 1))?))
                    .and_then(|y| y.reshape((b, co, h, w)))
            }
            Kind::Depthwise3 => super::depthwise::depthwise3(x, &self.weight, &self.bias, self.stride),
        }
        .map_err(candle_err)?;
        if self.relu6 {
            y.clamp(0f32, 6f32).map_err(candle_err)
        } else {
            Ok(y)
        }
    }
}

/// What one convolution of the network is: its state-dict names (the convolution's and its
/// batch norm's), channels in and out, stride, kind, and whether ReLU6 follows.
struct ConvSpec {
    conv: String,
    bn: String,
    ci: usize,
    co: usize,
    stride: usize,
    kind: Kind,
    relu6: bool,
}

impl ConvSpec {
    /// The convolution weight's shape in the state dict.
    fn shape(&self) -> Vec<usize> {
        match self.kind {
            Kind::Dense3 => vec![self.co, self.ci, 3, 3],
            Kind::Depthwise3 => vec![self.co, 1, 3, 3],
            Kind::Pointwise => vec![self.co, self.ci, 1, 1],
        }
    }
}

/// The network's stem, blocks and head, each convolution made by `conv` from its spec.
fn build(mut conv: impl FnMut(ConvSpec) -> Result<Conv>) -> Result<(Conv, Vec<Block>, Conv)> {
    let spec = |conv: &str, bn: &str, (ci, co): (usize, usize), stride, kind, relu6| ConvSpec {
        conv: conv.to_string(),
        bn: bn.to_string(),
        ci,
        co,
        stride,
        kind,
        relu6,
    };
    let stem = conv(spec("features.0.0", "features.0.1", (3, 32), 2, Kind::Dense3, true))?;
    let mut blocks = Vec::new();
    let mut index = 1;
    let mut channels = 32;
    for (t, c, n, s) in SETTINGS {
        for rep in 0..n {
            let stride = if rep == 0 { s } else { 1 };
            let p = format!("features.{index}.conv");
            let hidden = channels * t;
            // Blocks of expansion 1 have no expanding convolution: their layers start one
            // index earlier (`conv.0` is the depthwise one, `conv.1`/`conv.2` the projection).
            let o = usize::from(t != 1);
            let expand = match t {
                1 => None,
                _ => Some(conv(spec(
                    &format!("{p}.0.0"),
                    &format!("{p}.0.1"),
                    (channels, hidden),
                    1,
                    Kind::Pointwise,
                    true,
                ))?),
            };
            let block = Block {
                expand,
                depthwise: conv(spec(
                    &format!("{p}.{o}.0"),
                    &format!("{p}.{o}.1"),
                    (hidden, hidden),
                    stride,
                    Kind::Depthwise3,
                    true,
                ))?,
                project: conv(spec(
                    &format!("{p}.{}", o + 1),
                    &format!("{p}.{}", o + 2),
                    (hidden, c),
                    1,
                    Kind::Pointwise,
                    false,
                ))?,
                residual: stride == 1 && channels == c,
            };
            blocks.push(block);
            channels = c;
            index += 1;
        }
    }
    let head = conv(spec("features.18.0", "features.18.1", (320, 1280), 1, Kind::Pointwise, true))?;
    Ok((stem, blocks, head))
}

/// The trainable end of the network ([`MobileNetV2::suffix`]): its last stages of inverted
/// residual blocks, then the 1×1 head (stride-32 tap) or 2×2 average pooling (stride-16 tap).
/// Its folded weights (batch norms stay folded) can be swapped for trainable ones
/// ([`Suffix::map_params`]); every operation has a backward, on every device.
#[derive(Clone)]
pub struct Suffix {
    first: usize,
    blocks: Vec<Block>,
    head: Option<Conv>,
    pool: bool,
    in_channels: usize,
    in_stride: usize,
}

impl Suffix {
    /// Channels of the map it takes ([`MobileNetV2::prefix_features`]).
    pub fn input_channels(&self) -> usize {
        self.in_channels
    }

    /// Stride of the map it takes relative to the frame (2 to 32).
    pub fn input_stride(&self) -> usize {
        self.in_stride
    }

    /// Its convolutions by name: `blocks.{i}.expand|depthwise|project` (i counts the network's
    /// 17 blocks from 0) and `head`.
    fn convs_mut(&mut self) -> Vec<(String, &mut Conv)> {
        let mut out = Vec::new();
        for (k, b) in self.blocks.iter_mut().enumerate() {
            let i = self.first + k;
            if let Some(e) = b.expand.as_mut() {
                out.push((format!("blocks.{i}.expand"), e));
            }
            out.push((format!("blocks.{i}.depthwise"), &mut b.depthwise));
            out.push((format!("blocks.{i}.project"), &mut b.project));
        }
        if let Some(h) = self.head.as_mut() {
            out.push(("head".to_string(), h));
        }
        out
    }

    /// Every weight and bias by name (`blocks.16.expand.weight`, …, `head.bias`), in a fixed
    /// order.
    pub fn params(&self) -> Vec<(String, Tensor)> {
        let mut copy = self.clone();
        copy.convs_mut()
            .into_iter()
            .flat_map(|(n, c)| {
                [(format!("{n}.weight"), c.weight.clone()), (format!("{n}.bias"), c.bias.clone())]
            })
            .collect()
    }

    /// The same module with every weight and bias replaced by `f(name, current)` (names as
    /// [`Suffix::params`]); a replacement of another shape is an error naming the parameter.
    pub fn map_params<E: From<VisionError>>(
        mut self,
        mut f: impl FnMut(&str, &Tensor) -> std::result::Result<Tensor, E>,
    ) -> std::result::Result<Self, E> {
        for (name, conv) in self.convs_mut() {
            for (what, slot) in [("weight", &mut conv.weight), ("bias", &mut conv.bias)] {
                let full = format!("{name}.{what}");
                let t = f(&full, slot)?;
                if t.dims() != slot.dims() {
                    return Err(VisionError::Frame {
                        what: format!("mobilenet_v2 {full}"),
                        message: format!("shape {:?}, expected {:?}", t.dims(), slot.dims()),
                    }
                    .into());
                }
                *slot = t;
            }
        }
        Ok(self)
    }

    /// The tap's map on the grid of [`MobileNetV2::grid_features`] from the prefix's map.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut y = x.clone();
        for b in &self.blocks {
            y = b.forward(&y)?;
        }
        if let Some(h) = &self.head {
            y = h.forward(&y)?;
        }
        if self.pool {
            y = y.avg_pool2d(2).map_err(candle_err)?;
        }
        Ok(y)
    }
}

/// The state dict being turned into folded convolutions.
struct Weights<'a> {
    sd: &'a HashMap<String, NdArray>,
    path: &'a Path,
    device: &'a Device,
}

impl Weights<'_> {
    fn raw(&self, name: &str) -> Result<(&[usize], &[f32])> {
        let a = self.sd.get(name).ok_or_else(|| VisionError::Interface {
            path: self.path.into(),
            field: name.into(),
            message: "missing: not torchvision's MobileNetV2 state dict".into(),
        })?;
        match &a.data {
            ArrayData::F32(v) => Ok((&a.shape, v)),
            _ => Err(VisionError::Interface {
                path: self.path.into(),
                field: name.into(),
                message: "not f32".into(),
            }),
        }
    }

    fn tensor(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let (s, v) = self.raw(name)?;
        if s != shape {
            return Err(VisionError::Interface {
                path: self.path.into(),
                field: name.into(),
                message: format!("shape {s:?}, expected {shape:?}"),
            });
        }
        Tensor::from_slice(v, s, self.device).map_err(candle_err)
    }

    /// Convolution `spec.conv` (weight only, of the spec's shape) with batch norm `spec.bn`
    /// folded in.
    fn conv(&self, spec: &ConvSpec) -> Result<Conv> {
        let ConvSpec { conv, bn, stride, kind, relu6, .. } = spec;
        let (shape, w) = self.raw(&format!("{conv}.weight"))?;
        if shape != spec.shape() {
            return Err(VisionError::Interface {
                path: self.path.into(),
                field: format!("{conv}.weight"),
                message: format!("shape {shape:?}, expected {:?}", spec.shape()),
            });
        }
        let co = shape[0];
        let per = w.len() / co.max(1);
        let get = |n: &str| -> Result<Vec<f32>> {
            let (s, v) = self.raw(&format!("{bn}.{n}"))?;
            if s != [co] {
                return Err(VisionError::Interface {
                    path: self.path.into(),
                    field: format!("{bn}.{n}"),
                    message: format!("shape {s:?}, expected [{co}]"),
                });
            }
            Ok(v.to_vec())
        };
        let (gamma, beta, mean, var) =
            (get("weight")?, get("bias")?, get("running_mean")?, get("running_var")?);
        let mut folded = w.to_vec();
        let mut bias = vec![0f32; co];
        for o in 0..co {
            let scale = gamma[o] / (var[o] + 1e-5).sqrt();
            folded[o * per..(o + 1) * per].iter_mut().for_each(|x| *x *= scale);
            bias[o] = beta[o] - mean[o] * scale;
        }
        Ok(Conv {
            weight: Tensor::from_vec(folded, shape, self.device).map_err(candle_err)?,
            bias: Tensor::from_vec(bias, co, self.device).map_err(candle_err)?,
            stride: *stride,
            kind: *kind,
            relu6: *relu6,
        })
    }
}

/// Converts f32 tensors of a device to host vectors (the tests compare values).
pub fn to_host(t: &Tensor) -> Result<Vec<f32>> {
    t.to_dtype(DType::F32).and_then(|t| t.flatten_all()?.to_vec1::<f32>()).map_err(candle_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_weight_file_names_the_setup_script() {
        let e = MobileNetV2::load(Path::new("/no/mobilenet.pth"), &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("setup-assets.sh") && e.contains("/no/mobilenet.pth"), "{e}");
    }

    /// The architecture with small pseudo-random weights and no file (tests of the split).
    fn synthetic(device: &Device) -> MobileNetV2 {
        let mut state = 12345u64;
        let (stem, blocks, head) = build(|spec| {
            let shape = spec.shape();
            let n: usize = shape.iter().product();
            let scale = (3.0 / (n / spec.co) as f32).sqrt();
            let mut draw = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
            };
            let weight: Vec<f32> = (0..n).map(|_| draw()).collect();
            let bias: Vec<f32> = (0..spec.co).map(|_| 0.1 * draw()).collect();
            Ok(Conv {
                weight: Tensor::from_vec(weight, shape, device).map_err(candle_err)?,
                bias: Tensor::from_vec(bias, spec.co, device).map_err(candle_err)?,
                stride: spec.stride,
                kind: spec.kind,
                relu6: spec.relu6,
            })
        })
        .unwrap();
        let classifier = (
            Tensor::zeros((1000, 1280), DType::F32, device).unwrap(),
            Tensor::zeros(1000, DType::F32, device).unwrap(),
        );
        MobileNetV2 { stem, blocks, head, classifier, path: PathBuf::new() }
    }

    fn input(device: &Device) -> Tensor {
        let v: Vec<f32> = (0..2 * 3 * 64 * 96).map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 2.0).collect();
        Tensor::from_vec(v, (2, 3, 64, 96), device).unwrap()
    }

    #[test]
    fn the_prefix_then_the_suffix_is_the_whole_network() {
        let dev = Device::Cpu;
        let net = synthetic(&dev);
        let x = input(&dev);
        for tap in [Tap::Stride32, Tap::Stride16] {
            let whole = to_host(&net.grid_features(&x, tap).unwrap()).unwrap();
            for n in 1..=MobileNetV2::stages(tap) {
                let prefix = net.prefix_features(&x, tap, n).unwrap();
                let suffix = net.suffix(tap, n).unwrap();
                let s = suffix.input_stride();
                assert_eq!(prefix.dims(), [2, suffix.input_channels(), 64 / s, 96 / s], "{tap:?} {n}");
                let y = to_host(&suffix.forward(&prefix).unwrap()).unwrap();
                assert_eq!(y.len(), whole.len());
                let worst = y.iter().zip(&whole).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                assert!(worst < 1e-4, "{tap:?} {n}: {worst}");
            }
            for n in [0, MobileNetV2::stages(tap) + 1] {
                let e = net.suffix(tap, n).err().unwrap().to_string();
                assert!(e.contains(&format!("{n} stages")), "{e}");
                assert!(net.prefix_features(&x, tap, n).is_err());
            }
        }
        // One stage off the stride-32 map: block 16 (960 → 320) and the head.
        let names: Vec<String> =
            net.suffix(Tap::Stride32, 1).unwrap().params().into_iter().map(|p| p.0).collect();
        assert_eq!(names.first().map(String::as_str), Some("blocks.16.expand.weight"));
        assert_eq!(names.last().map(String::as_str), Some("head.bias"));
        assert_eq!(names.len(), 8);
    }

    #[test]
    fn a_trainable_suffix_gives_every_weight_a_gradient() {
        let dev = Device::Cpu;
        let net = synthetic(&dev);
        let x = net.prefix_features(&input(&dev), Tap::Stride32, 2).unwrap();
        let mut vars = Vec::new();
        let suffix = net
            .suffix(Tap::Stride32, 2)
            .unwrap()
            .map_params(|name, t| {
                let v = candle_core::Var::from_tensor(t).map_err(candle_err)?;
                vars.push((name.to_string(), v.clone()));
                Ok::<_, VisionError>(v.as_tensor().clone())
            })
            .unwrap();
        assert_eq!(vars.len(), suffix.params().len());
        let g = suffix.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in &vars {
            let gr = g.get(v.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(gr.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
        // A replacement of another shape is refused by name.
        let e = net
            .suffix(Tap::Stride32, 1)
            .unwrap()
            .map_params(|_, t| t.narrow(0, 0, 1).map_err(candle_err))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("blocks.16.expand.weight"), "{e}");
    }
}
