//! The palm detector's hand-aware map on real frames: the tap exists in MediaPipe's model, has
//! GLIP's 256×7×12 shape after resampling, is finite and responds to a hand. Needs
//! `scripts/setup-assets.sh`.

use madiff_vision::backbones::palm_map::{PalmMap, CHANNELS};
use madiff_vision::runtime::Provider;
use std::path::PathBuf;

fn asset(rel: &str) -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../.assets")).join(rel);
    assert!(p.exists(), "{} missing: run scripts/setup-assets.sh", p.display());
    p
}

/// A photo resized to 384×224 as (3, 224, 384) in [0, 1].
fn frame(img: &image::RgbImage) -> Vec<f32> {
    let r = image::imageops::resize(img, 384, 224, image::imageops::FilterType::Triangle);
    let mut out = vec![0f32; 3 * 224 * 384];
    for (x, y, p) in r.enumerate_pixels() {
        for c in 0..3 {
            out[c * 224 * 384 + y as usize * 384 + x as usize] = p[c] as f32 / 255.0;
        }
    }
    out
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_palm_map_is_a_finite_256x7x12_map_that_sees_the_hand() {
    let model = asset("hands/palm_detection_full.onnx");
    let mut net = PalmMap::load(&model, Provider::Cpu, 1).unwrap();
    let hand = image::open(asset("opencv-doc/handSrc.jpg")).unwrap().to_rgb8();
    let m = net.map(&frame(&hand), 384, 224).unwrap();
    assert_eq!(m.len(), CHANNELS * 7 * 12);
    assert!(m.iter().all(|v| v.is_finite()));
    let grey = net.map(&vec![0.5; 3 * 224 * 384], 384, 224).unwrap();
    let diff: f32 = m.iter().zip(&grey).map(|(a, b)| (a - b).abs()).sum::<f32>() / m.len() as f32;
    let scale: f32 = m.iter().map(|a| a.abs()).sum::<f32>() / m.len() as f32;
    assert!(scale > 0.0 && diff > 0.1 * scale, "the map does not respond to a hand: {diff} vs {scale}");
    assert!(net.map(&[0.0; 10], 384, 224).is_err());
}
