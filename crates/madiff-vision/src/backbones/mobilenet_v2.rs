//! torchvision's ImageNet MobileNetV2 (`mobilenet_v2-b0353104.pth`) in candle.
//!
//! The network: a 3×3 stride-2 stem (32 channels), 17 inverted residual blocks (expansion t,
//! output channels c, repeats n, first stride s: (1,16,1,1), (6,24,2,2), (6,32,3,2), (6,64,4,2),
//! (6,96,3,1), (6,160,3,2), (6,320,1,1)), a 1×1 head to 1280 channels, ReLU6 after every
//! convolution but the blocks' projections; the classifier is global average pooling and a
//! 1280 → 1000 linear layer. Batch norms (ε = 1e-5) are folded into the convolutions at load, so
//! the network is the frozen, evaluation-mode one. 1×1 convolutions are matrix products;
//! depthwise convolutions are one direct loop on the CPU and nine shifted multiply-adds of
//! candle ops elsewhere, so the module runs on any device candle does.
//!
//! Feature taps: the stride-16 map (after block 13, 96 channels) and the stride-32 map (after the
//! head, 1280 channels); a 224×384 input gives 14×24 and 7×12, the latter GLIP's grid.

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
    let r = image::imageops::resize(img, width, height, image::imageops::FilterType::Triangle);
    let plane = (width * height) as usize;
    let mut v = vec![0f32; 3 * plane];
    for (i, p) in r.pixels().enumerate() {
        for c in 0..3 {
            v[c * plane + i] = p[c] as f32 / 255.0;
        }
    }
    imagenet_normalise(&mut v);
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

fn candle_err(e: candle_core::Error) -> VisionError {
    VisionError::Frame { what: "mobilenet_v2".into(), message: e.to_string() }
}

impl MobileNetV2 {
    /// Loads torchvision's weights (its legacy-format `torch.save` file) onto `device`.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        if !path.is_file() {
            return Err(VisionError::ModelMissing {
                path: path.to_path_buf(),
                hint: " (installs .assets/mobilenet/mobilenet_v2-b0353104.pth)".into(),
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
        let stem = w.conv("features.0.0", "features.0.1", 2, Kind::Dense3, true)?;
        let mut blocks = Vec::new();
        let mut index = 1;
        let mut channels = 32;
        for (t, c, n, s) in SETTINGS {
            for rep in 0..n {
                let stride = if rep == 0 { s } else { 1 };
                let p = format!("features.{index}.conv");
                let block = if t == 1 {
                    Block {
                        expand: None,
                        depthwise: w.conv(
                            &format!("{p}.0.0"),
                            &format!("{p}.0.1"),
                            stride,
                            Kind::Depthwise3,
                            true,
                        )?,
                        project: w.conv(&format!("{p}.1"), &format!("{p}.2"), 1, Kind::Pointwise, false)?,
                        residual: false,
                    }
                } else {
                    Block {
                        expand: Some(w.conv(
                            &format!("{p}.0.0"),
                            &format!("{p}.0.1"),
                            1,
                            Kind::Pointwise,
                            true,
                        )?),
                        depthwise: w.conv(
                            &format!("{p}.1.0"),
                            &format!("{p}.1.1"),
                            stride,
                            Kind::Depthwise3,
                            true,
                        )?,
                        project: w.conv(&format!("{p}.2"), &format!("{p}.3"), 1, Kind::Pointwise, false)?,
                        residual: stride == 1 && channels == c,
                    }
                };
                blocks.push(block);
                channels = c;
                index += 1;
            }
        }
        let head = w.conv("features.18.0", "features.18.1", 1, Kind::Pointwise, true)?;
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

    /// The feature map at `tap` of a (B, 3, H, W) ImageNet-normalised batch (H and W multiples
    /// of 32).
    pub fn features(&self, x: &Tensor, tap: Tap) -> Result<Tensor> {
        let (_, c, h, w) = x.dims4().map_err(candle_err)?;
        if c != 3 || h % 32 != 0 || w % 32 != 0 || h == 0 || w == 0 {
            return Err(VisionError::Frame {
                what: "mobilenet_v2 input".into(),
                message: format!("{:?}: expected (B, 3, H, W) with H and W multiples of 32", x.dims()),
            });
        }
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
            Kind::Depthwise3 if x.device().is_cpu() => {
                depthwise3_cpu(x, &self.weight, &self.bias, self.stride)
            }
            Kind::Depthwise3 => depthwise3(x, &self.weight, &self.bias, self.stride),
        }
        .map_err(candle_err)?;
        if self.relu6 {
            y.clamp(0f32, 6f32).map_err(candle_err)
        } else {
            Ok(y)
        }
    }
}

/// 3×3 depthwise convolution, padding 1, stride 1 or 2: nine shifted views of the padded input,
/// each scaled by its per-channel tap.
fn depthwise3(x: &Tensor, w: &Tensor, bias: &Tensor, stride: usize) -> candle_core::Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (ho, wo) = (h.div_ceil(stride), wd.div_ceil(stride));
    // Pad by one, and to a multiple of the stride so that stride-2 taps can be picked by reshaping.
    let padded = x.pad_with_zeros(2, 1, 1 + ho * stride - h)?.pad_with_zeros(3, 1, 1 + wo * stride - wd)?;
    let taps = w.reshape((c, 9))?;
    let mut acc = bias.reshape((1, c, 1, 1))?.broadcast_as((b, c, ho, wo))?.contiguous()?;
    for ky in 0..3 {
        for kx in 0..3 {
            let view = padded.narrow(2, ky, ho * stride)?.narrow(3, kx, wo * stride)?;
            let view = if stride == 1 {
                view
            } else {
                view.reshape((b, c, ho, stride, wo, stride))?
                    .narrow(3, 0, 1)?
                    .narrow(5, 0, 1)?
                    .reshape((b, c, ho, wo))?
            };
            let tap = taps.narrow(1, ky * 3 + kx, 1)?.reshape((1, c, 1, 1))?;
            acc = (acc + view.broadcast_mul(&tap)?)?;
        }
    }
    Ok(acc)
}

/// [`depthwise3`] as one direct loop over the host's values (a channel plane per task), for CPU
/// tensors: the same sums without nine full-size intermediate tensors.
fn depthwise3_cpu(x: &Tensor, w: &Tensor, bias: &Tensor, stride: usize) -> candle_core::Result<Tensor> {
    use rayon::prelude::*;
    let (b, c, h, wd) = x.dims4()?;
    let (ho, wo) = (h.div_ceil(stride), wd.div_ceil(stride));
    let xs = x.flatten_all()?.to_vec1::<f32>()?;
    let ws = w.flatten_all()?.to_vec1::<f32>()?;
    let bs = bias.to_vec1::<f32>()?;
    let mut out = vec![0f32; b * c * ho * wo];
    out.par_chunks_mut(ho * wo).enumerate().for_each(|(plane, o)| {
        let ch = plane % c;
        let src = &xs[plane * h * wd..(plane + 1) * h * wd];
        let k = &ws[ch * 9..ch * 9 + 9];
        for oy in 0..ho {
            let row = &mut o[oy * wo..(oy + 1) * wo];
            row.iter_mut().for_each(|v| *v = bs[ch]);
            for ky in 0..3 {
                let iy = (oy * stride + ky) as isize - 1;
                if iy < 0 || iy as usize >= h {
                    continue;
                }
                let line = &src[iy as usize * wd..(iy as usize + 1) * wd];
                for kx in 0..3 {
                    let tap = k[ky * 3 + kx];
                    for (ox, v) in row.iter_mut().enumerate() {
                        let ix = (ox * stride + kx) as isize - 1;
                        if ix >= 0 && (ix as usize) < wd {
                            *v += tap * line[ix as usize];
                        }
                    }
                }
            }
        }
    });
    Tensor::from_vec(out, (b, c, ho, wo), x.device())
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

    /// Convolution `conv` (weight only) with batch norm `bn` folded in.
    fn conv(&self, conv: &str, bn: &str, stride: usize, kind: Kind, relu6: bool) -> Result<Conv> {
        let (shape, w) = self.raw(&format!("{conv}.weight"))?;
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
            stride,
            kind,
            relu6,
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
    fn depthwise_matches_a_direct_loop() {
        let dev = Device::Cpu;
        let (b, c, h, w) = (1, 2, 5, 6);
        let x: Vec<f32> = (0..b * c * h * w).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
        let k: Vec<f32> = (0..c * 9).map(|i| ((i * 5) % 7) as f32 * 0.25 - 0.5).collect();
        let xt = Tensor::from_vec(x.clone(), (b, c, h, w), &dev).unwrap();
        let kt = Tensor::from_vec(k.clone(), (c, 1, 3, 3), &dev).unwrap();
        let bias = Tensor::from_vec(vec![0.5f32, -1.0], c, &dev).unwrap();
        for (stride, fast) in [(1, false), (2, false), (1, true), (2, true)] {
            let y = if fast {
                depthwise3_cpu(&xt, &kt, &bias, stride)
            } else {
                depthwise3(&xt, &kt, &bias, stride)
            }
            .unwrap();
            let (ho, wo) = (h.div_ceil(stride), w.div_ceil(stride));
            assert_eq!(y.dims(), [b, c, ho, wo]);
            let y = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for ch in 0..c {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut s = [0.5f32, -1.0][ch];
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) = ((oy * stride + ky) as i64 - 1, (ox * stride + kx) as i64 - 1);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    s +=
                                        k[ch * 9 + ky * 3 + kx] * x[(ch * h + iy as usize) * w + ix as usize];
                                }
                            }
                        }
                        let got = y[(ch * ho + oy) * wo + ox];
                        assert!((got - s).abs() < 1e-4, "stride {stride} c{ch} ({oy},{ox}): {got} vs {s}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_missing_weight_file_names_the_setup_script() {
        let e = MobileNetV2::load(Path::new("/no/mobilenet.pth"), &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("setup-assets.sh") && e.contains("/no/mobilenet.pth"), "{e}");
    }
}
