//! The `madiff` binary as a user drives it.

use std::path::PathBuf;
use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn golden_file() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/madiff_small.safetensors"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn golden_on_the_repository_file_prints_ok_true() {
    let out = madiff().arg("golden").arg(golden_file()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], true);
    let t = v["tensors"].as_object().unwrap();
    assert!(t.len() >= 45, "only {} tensors compared", t.len());
    assert!(t.values().all(|c| c["ok"] == true && c["max_abs"].is_number() && c["rel_l2"].is_number()));
}

#[test]
fn golden_with_a_perturbed_reference_exits_1() {
    // Change one reference output value in a copy: the check must fail on that tensor only.
    let bytes = std::fs::read(golden_file()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let start = header["denoise.output"]["data_offsets"][0].as_u64().unwrap() as usize + 8 + n;
    let mut bad = bytes.clone();
    let v = f32::from_le_bytes(bad[start..start + 4].try_into().unwrap()) + 0.5;
    bad[start..start + 4].copy_from_slice(&v.to_le_bytes());
    let path = scratch("perturbed").join("perturbed.safetensors");
    std::fs::write(&path, bad).unwrap();
    let out = madiff().arg("golden").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], false);
    assert_eq!(v["tensors"]["denoise.output"]["ok"], false);
    assert_eq!(v["tensors"]["encode.latent"]["ok"], true);
}

#[test]
fn golden_on_a_truncated_file_is_a_clear_error() {
    let bytes = std::fs::read(golden_file()).unwrap();
    let path = scratch("truncated").join("cut.safetensors");
    std::fs::write(&path, &bytes[..1000]).unwrap();
    let out = madiff().arg("golden").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cut.safetensors"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bench_prints_the_promised_fields() {
    for train in [false, true] {
        let mut cmd = madiff();
        cmd.args(["bench", "denoiser", "--preset", "small", "--batch", "2", "--len", "8", "--iters", "1"]);
        if train {
            cmd.arg("--train");
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for key in ["ms_per_clip", "gflops", "sgemm_gflops", "efficiency"] {
            assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key} in {v}");
        }
    }
}

#[test]
fn bench_rejects_an_unknown_config_key_naming_it() {
    let path = scratch("config").join("model.json");
    std::fs::write(&path, r#"{"hidden": 8, "n_layer": 1}"#).unwrap();
    let out = madiff().args(["bench", "denoiser", "--config"]).arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("model.json"), "{err}");
}

/// End to end: the README's main command trains, samples and beats constant velocity.
#[test]
#[ignore = "heavy: the README's main command, about 10-15 minutes on 2 cores"]
fn demo_runs_end_to_end_and_madiff_beats_constant_velocity() {
    let dir = scratch("demo");
    let t = std::time::Instant::now();
    let out = madiff().args(["demo", "--out"]).arg(&dir).output().unwrap();
    let secs = t.elapsed().as_secs_f64();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    println!("{md}\ndemo took {secs:.0} s");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let m = &v["methods"];
    for name in ["madiff", "cvh", "seq2seq", "v1_no_egomotion", "v3_sum_fusion", "v4_bidirectional"] {
        for metric in ["ADE", "FDE", "SIM", "AUC_J", "NSS"] {
            assert!(m[name][metric].as_f64().is_some_and(f64::is_finite), "{name} {metric}: {}", m[name]);
        }
    }
    for metric in ["ADE", "FDE"] {
        let (ours, cvh) = (m["madiff"][metric].as_f64().unwrap(), m["cvh"][metric].as_f64().unwrap());
        assert!(ours < cvh, "{metric}: madiff {ours} vs cvh {cvh}");
    }
    for f in ["loss_curves.png", "prediction_0.png", "runs/madiff/best.safetensors"] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    assert!(v["clips"]["test_seen"].as_u64().unwrap() + v["clips"]["test_unseen"].as_u64().unwrap() >= 300);
    assert!(secs < 15.0 * 60.0, "the demo took {secs:.0} s, over 15 minutes");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The official-size training step (forward + backward + AdamW) stays far below 8 GiB.
#[test]
#[ignore = "heavy: official-size training step"]
fn official_training_step_fits_in_memory() {
    let out = madiff()
        .args([
            "bench", "denoiser", "--preset", "official", "--batch", "16", "--len", "40", "--train",
            "--iters", "1",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rss = v["peak_rss_mib"].as_f64().unwrap();
    assert!(rss < 8192.0, "peak RSS {rss} MiB");
}
