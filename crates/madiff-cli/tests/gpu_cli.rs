//! `--device` on `madiff golden`, `madiff bench` and the stages it reaches (docs/gpu.md). The CUDA
//! paths themselves need a GPU and run in scripts/gpu-check.sh; here the device choice, where it
//! goes and its errors are checked.

use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn golden_file() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/madiff_small.safetensors"))
}

fn bench(device: &str) -> std::process::Output {
    madiff()
        .args(["bench", "denoiser", "--preset", "small", "--batch", "2", "--len", "8", "--iters", "1"])
        .args(["--device", device])
        .output()
        .unwrap()
}

#[test]
fn explicit_cpu_device_runs_and_is_reported() {
    let out = bench("cpu");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["device"], "cpu");
    let out = madiff().arg("golden").arg(golden_file()).args(["--device", "cpu"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], true);
}

#[test]
fn an_unknown_device_is_a_clear_error() {
    for out in [
        bench("tpu"),
        madiff().arg("golden").arg(golden_file()).args(["--device", "tpu"]).output().unwrap(),
        madiff().args(["bench", "scan", "--device", "cuda:x"]).output().unwrap(),
    ] {
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("unknown device `tpu`") || err.contains("`x` is not a CUDA device ordinal"),
            "{err}"
        );
        assert!(out.stdout.is_empty());
    }
}

#[cfg(not(feature = "cuda"))]
#[test]
fn a_cpu_build_refuses_cuda_pointing_to_the_gpu_build() {
    for out in [
        bench("cuda"),
        madiff().arg("golden").arg(golden_file()).args(["--device", "cuda:0"]).output().unwrap(),
    ] {
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("built without CUDA support") && err.contains("build-cuda.sh"), "{err}");
    }
}

/// `prepare --features mobilenet_v2` runs its maps on `--device` (they ran on the CPU whatever it
/// said): a build without CUDA refuses `cuda` for them, before it looks for the weights.
#[cfg(not(feature = "cuda"))]
#[test]
fn prepare_takes_the_device_to_its_mobilenet_maps() {
    let root = std::env::temp_dir().join(format!("madiff-gpu-cli-{}-prepare", std::process::id()));
    let out = madiff()
        .args(["prepare", "--format", "synth", "--split", "train", "--features", "mobilenet_v2"])
        .args(["--weights", "/no/such/mobilenet.pth", "--device", "cuda", "--root"])
        .arg(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("built without CUDA support") && !err.contains("not found"), "{err}");
}

/// A GPU `--device` names, before the command runs, the stages that stay on the CPU.
#[test]
fn a_gpu_device_names_the_stages_that_stay_on_the_cpu() {
    let out = madiff()
        .args(["train", "--config", "/no/such/experiment.toml", "--data", "/no/data", "--out", "/no/run"])
        .args(["--device", "cuda"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("madiff train: --device cuda: on the CPU whatever --device says: the handfeat and onnx feature sources' maps"),
        "{err}"
    );
    let out = madiff()
        .args(["train", "--config", "/no/such/experiment.toml", "--data", "/no/data", "--out", "/no/run"])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stderr).contains("on the CPU whatever"), "a note on the CPU");
}
