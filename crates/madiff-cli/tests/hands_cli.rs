//! `madiff hands` as a user drives it. Tests marked `#[ignore]` need the real models, ONNX
//! Runtime and footage from `scripts/setup-assets.sh` (run by `.ci/run`).

use std::path::{Path, PathBuf};
use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn asset(rel: &str) -> PathBuf {
    let p = repo().join(".assets").join(rel);
    assert!(p.exists(), "{} missing: run scripts/setup-assets.sh", p.display());
    p
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-hands-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `madiff hands INPUT --out OUT` with `flags` before the input and `extra` after.
fn hands(flags: &[&str], input: &Path, out: &Path, extra: &[(&str, &Path)]) -> std::process::Output {
    let mut c = madiff();
    c.arg("hands").args(flags).arg(input).arg("--out").arg(out);
    for (flag, value) in extra {
        c.arg(flag).arg(value);
    }
    c.output().unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn missing_models_name_the_setup_script_and_write_nothing() {
    let d = scratch("nomodels");
    let frame = d.join("f.png");
    image::RgbImage::new(32, 24).save(&frame).unwrap();
    let out = hands(&[], &frame, &d.join("hands.json"), &[("--models", &d.join("no-such-dir"))]);
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(e.contains("palm_detection_full.onnx") && e.contains("setup-assets.sh"), "{e}");
    assert!(!d.join("hands.json").exists());
}

#[test]
fn a_missing_input_and_bad_options_are_named() {
    let d = scratch("badargs");
    let out = madiff().args(["hands", "/no/such/video.mp4", "--out"]).arg(d.join("h.json")).output().unwrap();
    assert!(!out.status.success());
    assert!(stderr(&out).contains("/no/such/video.mp4"), "{}", stderr(&out));
    for (flag, value, name) in
        [("--max-hands", "0", "--max-hands"), ("--min-presence", "1.5", "--min-presence")]
    {
        let out = madiff().args(["hands", "x.mp4", "--out", "h.json", flag, value]).output().unwrap();
        assert!(!out.status.success());
        assert!(stderr(&out).contains(name), "{}", stderr(&out));
    }
    let out = madiff().args(["hands", "x.mp4", "--out", "h.json", "--device", "tpu"]).output().unwrap();
    assert!(stderr(&out).contains("unknown device"), "{}", stderr(&out));
}

/// Median distance of our 21 landmarks on `handSrc.jpg` to MediaPipe's own (mediapipe 0.10.21,
/// its bundled TFLite models; `tests/data/handSrc.mediapipe.json`), as a fraction of the diagonal.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_hand_photo_matches_mediapipe_within_2_percent_of_the_diagonal() {
    let d = scratch("photo");
    let out = hands(
        &["--static-images", "--quiet"],
        &asset("opencv-doc/handSrc.jpg"),
        &d.join("hands.json"),
        &[("--png", &d.join("png"))],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let ours = json(&d.join("hands.json"));
    let theirs = json(&repo().join("crates/madiff-cli/tests/data/handSrc.mediapipe.json"));
    let hands = ours["frames"][0]["hands"].as_array().unwrap();
    assert_eq!(hands.len(), 1, "one hand in the photo");
    let h = &hands[0];
    assert!(h["score"].as_f64().unwrap() > 0.9);
    // MediaPipe's "Right" assumes a mirrored image: the unmirrored hand is a left one.
    assert_eq!(theirs["handedness_mirrored"], "Right");
    assert_eq!(h["handedness"], "left");
    let mut dist: Vec<f64> = (0..21)
        .map(|i| {
            let a = &h["landmarks"][i];
            let b = &theirs["landmarks_px"][i];
            let dx = a[0].as_f64().unwrap() - b[0].as_f64().unwrap();
            let dy = a[1].as_f64().unwrap() - b[1].as_f64().unwrap();
            dx.hypot(dy)
        })
        .collect();
    dist.sort_by(f64::total_cmp);
    let diag = 640f64.hypot(480.0);
    assert!(dist[10] / diag < 0.02, "median landmark distance {} px", dist[10]);
    assert!(d.join("png/frame_000000.png").exists() && !d.join("png.partial").exists());
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn the_hand_entering_tree_avi_is_followed_and_written_as_waypoints() {
    let d = scratch("tree");
    let out = hands(
        &["--quiet"],
        &asset("opencv-doc/tree.avi"),
        &d.join("hands.json"),
        &[("--csv", &d.join("waypoints.csv"))],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let f = json(&d.join("hands.json"));
    let frames = f["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 449);
    assert_eq!(f["frame_size"], serde_json::json!([320, 240]));
    let with: Vec<usize> = frames
        .iter()
        .filter(|x| !x["hands"].as_array().unwrap().is_empty())
        .map(|x| x["frame"].as_u64().unwrap() as usize)
        .collect();
    // The hand enters in the last ≈ 90 frames; before that nothing may be invented.
    assert!(with.iter().all(|&i| i >= 350), "hands before the hand enters: {with:?}");
    assert!(with.len() >= 30, "only {} frames with a hand", with.len());
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let longest = summary["tracks"][0]["frames"].as_u64().unwrap() as usize;
    let csv = std::fs::read_to_string(d.join("waypoints.csv")).unwrap();
    assert!(csv.starts_with("frame,x,y\n"));
    assert_eq!(csv.lines().count(), longest + 1);
    for line in csv.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|t| t.parse().unwrap()).collect();
        assert!(v[0] >= 350.0 && (0.0..=320.0).contains(&v[1]) && (0.0..=240.0).contains(&v[2]), "{line}");
    }
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_corrupt_frame_is_named_and_nothing_is_written() {
    let d = scratch("corrupt");
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::copy(asset("opencv-doc/handSrc.jpg"), frames.join("000.jpg")).unwrap();
    std::fs::write(frames.join("001.jpg"), b"not a jpeg").unwrap();
    let out = hands(&["--quiet"], &frames, &d.join("hands.json"), &[("--png", &d.join("png"))]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("001.jpg"), "{}", stderr(&out));
    assert!(!d.join("hands.json").exists() && !d.join("png").exists());
}

/// MediaPipe's own Python solution on the same frames (scripts/hands_yardstick.py): frame
/// agreement on tree.avi and the photo, and landmark distance of the matched hands.
#[test]
#[ignore = "needs scripts/setup-assets.sh (and its MediaPipe venv)"]
fn agreement_with_mediapipe_python_on_real_footage() {
    let d = scratch("yardstick");
    let py = asset("venv-mediapipe/bin/python");
    let out = Command::new(py)
        .arg(repo().join("scripts/hands_yardstick.py"))
        .args(["--no-speed", "--synth-clips", "2", "--madiff", env!("CARGO_BIN_EXE_madiff"), "--out"])
        .arg(d.join("report.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let r = json(&d.join("report.json"));
    let tree = &r["accuracy"]["tree.avi"];
    assert!(tree["frame_agreement"].as_f64().unwrap() >= 0.95, "{tree}");
    // Measured 1.9 % with the pinned models; the bound leaves room for other CPUs' rounding.
    assert!(tree["landmark_distance_median_of_diagonal"].as_f64().unwrap() <= 0.025, "{tree}");
    let photo = &r["accuracy"]["handSrc.jpg"];
    assert_eq!(photo["frame_agreement"].as_f64().unwrap(), 1.0, "{photo}");
    assert!(photo["landmark_distance_median_of_diagonal"].as_f64().unwrap() <= 0.02, "{photo}");
    for size in ["456x256", "960x540"] {
        assert!(r["synthetic"][size]["madiff"]["frames"].as_u64().unwrap() > 0);
    }
}

#[test]
#[ignore = "needs scripts/setup-assets.sh (its CPU build of ONNX Runtime)"]
fn cuda_on_the_cpu_only_runtime_says_so() {
    let d = scratch("cuda");
    let out = hands(&["--device", "cuda"], &asset("opencv-doc/handSrc.jpg"), &d.join("h.json"), &[]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("CPU-only") && stderr(&out).contains("onnxruntime-gpu"),
        "{}",
        stderr(&out)
    );
    assert!(!d.join("h.json").exists());
}
