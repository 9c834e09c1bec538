//! torchvision's ImageNet MobileNetV2 in candle is really the ImageNet model: top-1 classes of
//! real photos (scikit-image's `chelsea` is a cat, `coffee` an espresso), and the feature maps'
//! shapes at GLIP's grid. Needs `scripts/setup-assets.sh`.

use candle_core::{Device, Tensor};
use madiff_vision::backbones::{imagenet_input, MobileNetV2, Tap};
use std::path::PathBuf;

fn asset(rel: &str) -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../.assets")).join(rel);
    assert!(p.exists(), "{} missing: run scripts/setup-assets.sh", p.display());
    p
}

/// ImageNet's evaluation crop: shorter side to 256, the centre 224×224.
fn centre_crop(path: &PathBuf) -> image::RgbImage {
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let s = 256.0 / w.min(h) as f32;
    let (nw, nh) = ((w as f32 * s).round() as u32, (h as f32 * s).round() as u32);
    let r = image::imageops::resize(&img, nw, nh, image::imageops::FilterType::Triangle);
    image::imageops::crop_imm(&r, (nw - 224) / 2, (nh - 224) / 2, 224, 224).to_image()
}

fn top1(net: &MobileNetV2, path: &PathBuf) -> (usize, f32) {
    let x = imagenet_input(&centre_crop(path), 224, 224, &Device::Cpu).unwrap().unsqueeze(0).unwrap();
    let logits = net.classify(&x).unwrap();
    let p =
        candle_core::Tensor::exp(&logits.broadcast_sub(&logits.max_keepdim(1).unwrap()).unwrap()).unwrap();
    let p =
        p.broadcast_div(&p.sum_keepdim(1).unwrap()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (i, v) = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
    (i, *v)
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn real_photos_get_their_imagenet_classes() {
    let net = MobileNetV2::load(&asset("mobilenet/mobilenet_v2-b0353104.pth"), &Device::Cpu).unwrap();
    let (cat, p_cat) = top1(&net, &asset("skimage/chelsea.png"));
    // 281 tabby, 282 tiger cat, 285 Egyptian cat.
    assert!([281, 282, 285].contains(&cat), "chelsea: class {cat} ({p_cat})");
    let (coffee, p_coffee) = top1(&net, &asset("skimage/coffee.png"));
    assert_eq!(coffee, 967, "coffee: class {coffee} ({p_coffee}), espresso is 967");
    assert!(p_coffee > 0.5, "espresso with probability {p_coffee}");
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_224_by_384_frame_gives_glip_s_grid() {
    let net = MobileNetV2::load(&asset("mobilenet/mobilenet_v2-b0353104.pth"), &Device::Cpu).unwrap();
    let x = Tensor::zeros((2, 3, 224, 384), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert_eq!(net.features(&x, Tap::Stride32).unwrap().dims(), [2, 1280, 7, 12]);
    assert_eq!(net.features(&x, Tap::Stride16).unwrap().dims(), [2, 96, 14, 24]);
    let bad = Tensor::zeros((1, 3, 100, 384), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(net.features(&bad, Tap::Stride32).unwrap_err().to_string().contains("multiples of 32"));
}
