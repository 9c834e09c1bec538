//! `madiff synth → train → eval → predict → report` as a user chains them, on a tiny world.

use std::path::{Path, PathBuf};
use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-train-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `madiff train --config CFG --data DATA --out RUN`.
fn train(cfg: &Path, data: &Path, run_dir: &Path) -> Command {
    let mut c = madiff();
    c.arg("train").arg("--config").arg(cfg).arg("--data").arg(data).arg("--out").arg(run_dir);
    c
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{:?} failed: {}", cmd, String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

const CONFIG: &str = r#"
preset = "small"
seed = 2
[model]
hidden = 16
n_layers = 1
glip_channels = 12
loc_mid = 8
post_h1 = 16
post_h2 = 8
[features]
source = "backbone"
input_size = [24, 14]
blocks = 1
[optim]
lr = 2e-3
batch_size = 8
epochs = 2
[run]
max_len = 12
"#;

fn world(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    run(madiff()
        .args(["synth", "--clips", "24", "--seed", "5", "--size", "96x54", "--frames", "12", "--out"])
        .arg(&data));
    data
}

#[test]
fn train_eval_predict_report_chain() {
    let dir = scratch("chain");
    let data = world(&dir);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let run_dir = dir.join("run");
    let summary = run(&mut train(&cfg, &data, &run_dir));
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["epochs"].as_array().unwrap().len(), 2);
    for f in ["last.safetensors", "state.safetensors", "metrics.jsonl", "loss.png", "config.toml"] {
        assert!(run_dir.join(f).exists(), "{f} missing");
    }
    let eval = run(madiff()
        .args(["eval", "--split", "train", "--samples", "3", "--json", "--checkpoint"])
        .arg(&run_dir)
        .arg("--data")
        .arg(&data));
    let e: serde_json::Value = serde_json::from_str(&eval).unwrap();
    for m in ["madiff", "cvh"] {
        let ade = e["methods"][m]["overall"]["ADE"].as_f64().unwrap();
        assert!(ade.is_finite() && ade > 0.0, "{m}: {ade}");
    }
    assert!(run_dir.join("eval-train.json").exists());
    let table = run(madiff().args(["report", "--split", "train"]).arg(&run_dir));
    assert!(table.contains("| run/madiff |") && table.contains("| run/cvh |"), "{table}");
    let pred_dir = dir.join("pred");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("synth_manifest.json")).unwrap()).unwrap();
    let id = manifest["clips"].as_array().unwrap().iter().find(|c| c["split"] == "train").unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let p = run(madiff()
        .args([
            "predict",
            "--format",
            "synth",
            "--split",
            "train",
            "--samples",
            "4",
            "--id",
            &id,
            "--checkpoint",
        ])
        .arg(&run_dir)
        .arg("--clip")
        .arg(&data)
        .arg("--out")
        .arg(&pred_dir));
    let p: serde_json::Value = serde_json::from_str(&p).unwrap();
    assert_eq!(p[0]["samples"].as_array().unwrap().len(), 4);
    let pngs: Vec<_> = std::fs::read_dir(&pred_dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .collect();
    assert_eq!(pngs.len(), 1);
    // A user's own clip (frames + past waypoints only): the future is predicted after them.
    let user = dir.join("user");
    std::fs::create_dir_all(user.join("frames")).unwrap();
    let frames = data.join("video_clips_hand").join(&id);
    let mut csv = String::from("frame,x,y\n");
    for k in 0..8 {
        std::fs::copy(frames.join(format!("{k:05}.jpg")), user.join("frames").join(format!("{k:05}.jpg")))
            .unwrap();
        csv.push_str(&format!("{k},{},{}\n", 40 + k, 45 - k));
    }
    std::fs::write(user.join("waypoints.csv"), csv).unwrap();
    let p = run(madiff()
        .args(["predict", "--samples", "2", "--checkpoint"])
        .arg(&run_dir)
        .arg("--clip")
        .arg(&user)
        .arg("--out")
        .arg(dir.join("user-pred")));
    let p: serde_json::Value = serde_json::from_str(&p).unwrap();
    // max_len 12: the last floor(0.6·12) = 7 points are the past, then 5 future slots.
    assert_eq!(p[0]["past"].as_array().unwrap().len(), 7);
    assert_eq!(p[0]["samples"][0].as_array().unwrap().len(), 5);
    assert!(p[0]["truth"].is_null());
    assert!(dir.join("user-pred/user.png").exists());
    // Resuming a finished run is a no-op that keeps the metrics.
    run(train(&cfg, &data, &run_dir).arg("--resume"));
    assert_eq!(std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap().lines().count(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_config_and_missing_data_name_the_culprit() {
    let dir = scratch("bad");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[optim]\nlearning_rate = 1\n").unwrap();
    let out = madiff()
        .arg("train")
        .arg("--config")
        .arg(&cfg)
        .arg("--data")
        .arg(&dir)
        .arg("--out")
        .arg(dir.join("r"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("learning_rate"), "{err}");
    std::fs::write(&cfg, CONFIG).unwrap();
    let out = madiff()
        .arg("train")
        .arg("--config")
        .arg(&cfg)
        .args(["--format", "egopat3d", "--data"])
        .arg(dir.join("nowhere"))
        .arg("--out")
        .arg(dir.join("r"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
    let _ = std::fs::remove_dir_all(&dir);
}
