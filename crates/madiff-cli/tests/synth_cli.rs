//! `madiff synth` as a user drives it.

use std::path::{Path, PathBuf};
use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-synth-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn synth(out: &Path, extra: &[&str]) -> std::process::Output {
    madiff()
        .args(["synth", "--out"])
        .arg(out)
        .args(["--clips", "3", "--seed", "5", "--size", "96x64", "--frames", "10"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn synth_writes_a_dataset_twice_identically() {
    let (a, b) = (scratch("a"), scratch("b"));
    for d in [&a, &b] {
        let out = synth(d, &[]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("3 clips") && err.contains("clips/s"), "{err}");
    }
    let ma = std::fs::read(a.join("synth_manifest.json")).unwrap();
    assert_eq!(ma, std::fs::read(b.join("synth_manifest.json")).unwrap());
    let m: serde_json::Value = serde_json::from_slice(&ma).unwrap();
    assert_eq!(m["frame_size"], serde_json::json!([96, 64]));
    assert_eq!(m["seed"], 5);
    let clips = m["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 3);
    for c in clips {
        let id = c["id"].as_str().unwrap();
        let (scene_record, name) = id.rsplit_once('/').unwrap();
        let pkl = Path::new("trajectory_repair").join(scene_record).join(format!("{name}.pkl"));
        assert_eq!(std::fs::read(a.join(&pkl)).unwrap(), std::fs::read(b.join(&pkl)).unwrap());
        let frame = Path::new("video_clips_hand").join(id).join("00009.jpg");
        assert_eq!(std::fs::read(a.join(&frame)).unwrap(), std::fs::read(b.join(&frame)).unwrap());
        assert_eq!(c["n_frames"], 10);
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn synth_rejects_bad_options_with_a_message() {
    let d = scratch("bad");
    let out = synth(&d, &["--size", "96by64"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--size"));
    let out = synth(&d, &["--split-mix", "1,1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--split-mix"));
    let out = synth(&d, &["--photos", "/nonexistent/photos"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/photos"));
    assert!(!d.join("synth_manifest.json").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// `--world egocentric` writes the egocentric world and records it in the manifest; `--ego`
/// picks single properties (and implies that world); `--world classic` with `--ego`, or an
/// unknown world or property, is refused naming the option.
#[test]
fn synth_world_and_ego_options_reach_the_manifest() {
    let d = scratch("ego");
    let out = synth(&d, &["--world", "egocentric"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("synth_manifest.json")).unwrap()).unwrap();
    assert_eq!(m["world"], "egocentric");
    assert!(m["ego"]["candidates"]["count"].as_u64().unwrap() >= 2, "{}", m["ego"]);
    let clip = &m["clips"][0];
    assert_eq!(clip["visible"].as_array().unwrap().len(), 10, "one visibility flag per frame");
    assert!(clip["objects"].as_array().unwrap().len() >= 2, "look-alike candidates: {}", clip["objects"]);

    let d = scratch("ego-one");
    let out = synth(&d, &["--ego", "gaze"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("synth_manifest.json")).unwrap()).unwrap();
    assert!(m["ego"]["gaze"].is_object() && m["ego"]["candidates"].is_null(), "{}", m["ego"]);

    let d = scratch("classic");
    let out = synth(&d, &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("synth_manifest.json")).unwrap()).unwrap();
    assert!(m["world"].is_null() || m["world"] == "classic", "{}", m["world"]);

    for (args, needle) in [
        (&["--world", "classic", "--ego", "gaze"][..], "--ego"),
        (&["--world", "forest"][..], "forest"),
        (&["--ego", "telepathy"][..], "telepathy"),
    ] {
        let out = synth(&scratch("bad"), args);
        assert!(!out.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
