//! Clips whose motion files cannot be used (a pair estimate chained into a singular matrix):
//! `madiff train` and `madiff eval` name every such clip in one error before any work, and with
//! `--skip-bad-clips` go on with the others and say how many they left out.

mod common;

use common::*;
use madiff_data::npy::{self, NdArray};
use std::path::{Path, PathBuf};

/// The motion file of clip `id` (`<scene>/<record>/<clip>`) in the EgoPAT3D-DT layout.
fn motion_file(data: &Path, id: &str) -> PathBuf {
    data.join("motion_feats").join(format!("video_clips_hand__{}.npy", id.replace('/', "__")))
}

/// Replaces matrix `k` of a clip's motion file with `m`.
fn spoil(data: &Path, id: &str, k: usize, m: [[f64; 3]; 3]) {
    let path = motion_file(data, id);
    let arr = npy::read(&path).unwrap();
    let mut values = arr.to_f64();
    values[k * 9..k * 9 + 9].copy_from_slice(&m.concat());
    npy::write(&path, &NdArray::from_f64(arr.shape.clone(), values).unwrap()).unwrap();
}

fn train_ids(data: &Path) -> Vec<String> {
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("synth_manifest.json")).unwrap()).unwrap();
    manifest["clips"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["split"] == "train")
        .map(|c| c["id"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn train_and_eval_name_every_bad_clip_and_skip_them_on_request() {
    let dir = scratch("bad-clips");
    let data = world(&dir);
    let ids = train_ids(&data);
    assert!(ids.len() >= 6, "{ids:?}");
    // Two clips with singular matrices (a rank-1 block; all zeros but the corner).
    spoil(&data, &ids[1], 5, [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]);
    spoil(&data, &ids[3], 2, [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, CONFIG).unwrap();

    let run_dir = dir.join("run");
    let out = train(&cfg, &data, &run_dir).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "train went on: {err}");
    assert!(err.contains(&format!("{}: homographies[5]: not invertible", ids[1])), "{err}");
    assert!(err.contains(&format!("{}: homographies[2]: not invertible", ids[3])), "{err}");
    assert!(err.contains(&format!("2 of {} clips cannot be used", ids.len())), "{err}");
    assert!(err.contains("--skip-bad-clips"), "{err}");
    assert!(!run_dir.join("config.toml").exists(), "the run folder was written before the check");

    let out = train(&cfg, &data, &run_dir).arg("--skip-bad-clips").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("--skip-bad-clips left out 2 clips"), "{err}");
    assert!(err.contains(&format!("left out {}: homographies[5]: not invertible", ids[1])), "{err}");
    assert!(run_dir.join("last.safetensors").exists());

    let eval = |skip: bool| {
        let mut c = madiff();
        c.args(["eval", "--split", "train", "--samples", "2", "--json", "--checkpoint"])
            .arg(&run_dir)
            .arg("--data")
            .arg(&data);
        if skip {
            c.arg("--skip-bad-clips");
        }
        c.output().unwrap()
    };
    let out = eval(false);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "eval went on: {err}");
    assert!(err.contains(&ids[1]) && err.contains(&ids[3]), "{err}");
    let out = eval(true);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let e: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let left: Vec<&str> =
        e["left_out"].as_array().unwrap().iter().map(|b| b["id"].as_str().unwrap()).collect();
    assert_eq!(left, vec![ids[1].as_str(), ids[3].as_str()]);
    assert!(e["methods"]["cvh"]["overall"]["ADE"].as_f64().unwrap().is_finite());
    let _ = std::fs::remove_dir_all(&dir);
}
