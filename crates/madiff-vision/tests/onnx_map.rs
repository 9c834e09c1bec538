//! Any ONNX model as a feature extractor, on ONNX Runtime: the image + text fixture written by
//! `scripts/make_onnx_fixture.py` (its intermediate map depends on the prompt exactly as its
//! weights say), and MediaPipe's palm model read at an intermediate node through the same
//! generic spec. Needs `scripts/setup-assets.sh` (ONNX Runtime, the palm model).

use madiff_vision::backbones::onnx_map::{Layout, OnnxMap, OnnxMapSpec, TextSpec};
use madiff_vision::runtime::Provider;
use std::path::PathBuf;

fn fixture(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name).display().to_string()
}

fn spec(prompt: &str) -> OnnxMapSpec {
    OnnxMapSpec {
        model: fixture("prompted.onnx"),
        input: "pixel_values".into(),
        layout: Layout::Nchw,
        mean: [0.5; 3],
        std: [0.25; 3],
        tap: None,
        tap_node: Some("fuse/".into()),
        tap_layout: Layout::Nchw,
        channels: 8,
        text: Some(TextSpec {
            tokenizer: fixture("prompted_tokenizer.json"),
            prompt: prompt.into(),
            input_ids: "input_ids".into(),
            attention_mask: "attention_mask".into(),
        }),
    }
}

/// The fixture's token embedding (as the script writes it).
fn embed(token: usize, c: usize) -> f32 {
    (0.37 * (token * 8 + c) as f32 + 1.1).cos()
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_prompt_reaches_the_tapped_map_as_the_weights_say() {
    let (w, h) = (96, 56);
    let frame: Vec<f32> = (0..3 * w * h).map(|i| ((i * 7919) % 101) as f32 / 100.0).collect();
    let mut hand = OnnxMap::load(&spec("hand"), Provider::Cpu, 1).unwrap();
    let mut cutting = OnnxMap::load(&spec("hand, which is cutting"), Provider::Cpu, 1).unwrap();
    let a = hand.map(&frame, w, h).unwrap();
    let b = cutting.map(&frame, w, h).unwrap();
    assert_eq!(a.len(), 8 * 84);
    // fused = feat + mean token embedding: the two maps differ by the embeddings' difference,
    // the same in every cell.
    for c in 0..8 {
        let want = embed(2, c) - (2..=6).map(|t| embed(t, c)).sum::<f32>() / 5.0;
        for cell in 0..84 {
            let got = a[c * 84 + cell] - b[c * 84 + cell];
            assert!((got - want).abs() < 1e-5, "channel {c} cell {cell}: {got} vs {want}");
        }
    }
    // The pixels matter too.
    let other: Vec<f32> = frame.iter().map(|v| 1.0 - v).collect();
    assert!(hand.map(&other, w, h).unwrap().iter().zip(&a).any(|(x, y)| (x - y).abs() > 1e-3));
    // The graph output (1, 8, 1, 1) fills the grid.
    let out = OnnxMapSpec { tap: Some("score".into()), tap_node: None, ..spec("hand") };
    let s = OnnxMap::load(&out, Provider::Cpu, 1).unwrap().map(&frame, w, h).unwrap();
    assert!(s[..84].iter().all(|v| (v - s[0]).abs() < 1e-6));
    // Wrong channels and a missing tokenizer are named.
    let e = OnnxMap::load(&OnnxMapSpec { channels: 5, ..spec("hand") }, Provider::Cpu, 1)
        .unwrap()
        .map(&frame, w, h)
        .unwrap_err()
        .to_string();
    assert!(e.contains("5 channels") && e.contains("prompted.onnx"), "{e}");
    let mut bad = spec("hand");
    bad.text.as_mut().unwrap().tokenizer = "/no/tokenizer.json".into();
    assert!(OnnxMap::load(&bad, Provider::Cpu, 1).err().unwrap().to_string().contains("/no/tokenizer.json"));
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_palm_model_runs_through_the_generic_spec() {
    let model =
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../.assets/hands/palm_detection_full.onnx"));
    assert!(model.exists(), "run scripts/setup-assets.sh");
    let spec = OnnxMapSpec {
        model: model.display().to_string(),
        input: "input_1".into(),
        layout: Layout::Nhwc,
        mean: [0.0; 3],
        std: [1.0; 3],
        tap: None,
        tap_node: Some("model_1/model/p_re_lu_22/".into()),
        // The converted model keeps its maps channels-first.
        tap_layout: Layout::Nchw,
        channels: 256,
        text: None,
    };
    let mut net = OnnxMap::load(&spec, Provider::Cpu, 1).unwrap();
    let frame = vec![0.4f32; 3 * 192 * 192];
    let m = net.map(&frame, 192, 192).unwrap();
    assert_eq!(m.len(), 256 * 84);
    assert!(m.iter().all(|v| v.is_finite()) && m.iter().any(|v| *v != 0.0));
}
