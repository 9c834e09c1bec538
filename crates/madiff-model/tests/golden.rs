//! Parity with the official PyTorch modules: every tensor of the repository's golden file.

use madiff_model::{golden, Kernels};
use std::path::PathBuf;

/// `golden/madiff_small.safetensors` at the repository root.
fn golden_file() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/madiff_small.safetensors"))
}

fn assert_parity(kernels: Kernels) {
    let report = golden::run(&golden_file(), kernels).expect("golden file runs");
    let bad: Vec<_> = report.tensors.iter().filter(|(_, c)| !c.ok).collect();
    assert!(bad.is_empty(), "tensors outside tolerance: {bad:?}");
    // Every group of reference tensors was recomputed.
    for prefix in [
        "schedule.",
        "denoise.output",
        "denoise.grad.model_denoise.",
        "denoise.grad.x_t",
        "encode.",
        "sample.x.",
        "sample.pred_traj",
    ] {
        assert!(report.tensors.keys().any(|k| k.starts_with(prefix)), "nothing checked under {prefix}");
    }
    let grads = report.tensors.keys().filter(|k| k.starts_with("denoise.grad.model_denoise.")).count();
    assert_eq!(grads, 27, "one gradient per denoiser parameter");
}

#[test]
fn fused_kernels_match_the_golden_file() {
    assert_parity(Kernels::Fused);
}

#[test]
fn reference_kernels_match_the_golden_file() {
    assert_parity(Kernels::Reference);
}

#[test]
fn comparison_rejects_out_of_tolerance_values() {
    let want = [1.0, -2.0, 0.5];
    assert!(golden::compare(&[1.0, -2.0, 0.5], &want, false).ok);
    assert!(!golden::compare(&[1.0, -2.0, 0.5003], &want, false).ok);
    assert!(golden::compare(&[1.0005, -2.0, 0.5], &want, true).ok);
    assert!(!golden::compare(&[1.1, -2.0, 0.5], &want, true).ok);
}

#[test]
fn corrupt_golden_file_is_an_error_naming_it() {
    let dir = std::env::temp_dir().join(format!("madiff-golden-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("broken.safetensors");
    let bytes = std::fs::read(golden_file()).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let err = golden::run(&bad, Kernels::Fused).unwrap_err().to_string();
    assert!(err.contains("broken.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
