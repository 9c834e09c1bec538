//! `madiff homography` as a user drives it: pair JSON, clip .npy, errors and flagged failures.

use madiff_geometry::homography::{invert, mean_corner_error, Homography};
use madiff_geometry::synthetic::{self, BlobScene};
use madiff_geometry::GreyImage;
use std::path::{Path, PathBuf};
use std::process::Command;

fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-homography-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A deterministic textured scene: Gaussian blobs of random size and sign plus a gentle ramp.
fn scene(w: usize, h: usize) -> GreyImage {
    BlobScene {
        blobs: 220,
        r_min: 1.5,
        r_span: 6.0,
        amplitude: 80.0,
        base: 110.0,
        ramp: 0.1,
        seed: 0x1234_5678,
    }
    .render(w, h)
}

/// `B(x) = A(G^-1 x)`.
fn warp(a: &GreyImage, g: &Homography) -> GreyImage {
    synthetic::warp(a, g).unwrap()
}

const G: Homography = [[0.98, -0.06, 7.0], [0.05, 0.99, -4.0], [2e-5, -1e-5, 1.0]];

fn pair_json(a: &Path, b: &Path, extra: &[&str]) -> serde_json::Value {
    let out = madiff().args(["homography", "pair"]).arg(a).arg(b).arg("--json").args(extra).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn mat(v: &serde_json::Value) -> Homography {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = v[r][c].as_f64().unwrap();
        }
    }
    m
}

#[test]
fn pair_json_maps_b_into_a() {
    let d = scratch("pair");
    let a = scene(320, 240);
    let b = warp(&a, &G);
    let (pa, pb) = (d.join("a.png"), d.join("b.png"));
    a.save_png(&pa).unwrap();
    b.save_png(&pb).unwrap();
    let v = pair_json(&pa, &pb, &[]);
    assert!(v["matches"].as_u64().unwrap() >= 30, "{v}");
    assert!(v["inliers"].as_u64().unwrap() >= 20, "{v}");
    assert_eq!(v["ok"], true);
    // H maps B's pixels into A: the inverse of the warp that made B.
    let err = mean_corner_error(&mat(&v["H"]), &invert(&G).unwrap(), 320.0, 240.0);
    assert!(err < 0.5, "corner error {err} px: {v}");
    // Swapped arguments give the inverse mapping; downscaling keeps native pixel units.
    let v = pair_json(&pb, &pa, &["--downscale", "1.5", "--timing"]);
    let err = mean_corner_error(&mat(&v["H"]), &G, 320.0, 240.0);
    assert!(err < 2.0, "downscaled corner error {err} px: {v}");
    assert!(v["total_ms"].as_f64().unwrap() > 0.0 && v["online_ms"].as_f64().unwrap() > 0.0);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn blank_images_give_a_flagged_identity() {
    let d = scratch("blank");
    let p = d.join("blank.png");
    GreyImage::filled(64, 48, 128.0).save_png(&p).unwrap();
    let v = pair_json(&p, &p, &[]);
    assert_eq!(v["ok"], false);
    assert_eq!(v["failure"], "too_few_keypoints");
    assert_eq!(mat(&v["H"]), madiff_geometry::IDENTITY);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_inputs_are_clear_errors() {
    let d = scratch("errors");
    let missing = d.join("missing.png");
    let out = madiff().args(["homography", "pair"]).arg(&missing).arg(&missing).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.png"));
    let corrupt = d.join("corrupt.jpg");
    std::fs::write(&corrupt, b"not a jpeg").unwrap();
    let out = madiff().args(["homography", "pair"]).arg(&corrupt).arg(&corrupt).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("corrupt.jpg") && err.contains("decode"), "{err}");
    let out = madiff()
        .args(["homography", "pair"])
        .arg(&corrupt)
        .arg(&corrupt)
        .args(["--downscale", "0.5"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--downscale"));
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let npy = d.join("m.npy");
    let out = madiff().args(["homography", "clip"]).arg(&empty).arg("--out").arg(&npy).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no frames"));
    assert!(!npy.exists(), "no output on failure");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn clip_writes_an_f_by_3_by_3_float64_stack() {
    let d = scratch("clip");
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let a = scene(320, 240);
    // Frame k is the scene shifted right by 3k pixels: H(k -> k-1) is a shift by -3.
    for k in 0..3 {
        let g = [[1.0, 0.0, 3.0 * k as f64], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        warp(&a, &g).save_png(&frames.join(format!("frame_{k:03}.png"))).unwrap();
    }
    for (canvas, anchor) in [("first", 0usize), ("last", 2)] {
        let npy = d.join(format!("motion_{canvas}.npy"));
        let report = d.join(format!("report_{canvas}.json"));
        let out = madiff()
            .args(["homography", "clip"])
            .arg(&frames)
            .args(["--canvas", canvas, "--out"])
            .arg(&npy)
            .arg("--report")
            .arg(&report)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(summary["frames"], 3);
        assert_eq!(summary["failed_pairs"].as_array().unwrap().len(), 0, "{summary}");
        let arr = madiff_data::npy::read(&npy).unwrap();
        assert_eq!(arr.shape, vec![3, 3, 3]);
        assert_eq!(arr.data.dtype_name(), "float64");
        let v = arr.to_f64();
        for k in 0..3 {
            let m: Homography = std::array::from_fn(|r| std::array::from_fn(|c| v[k * 9 + r * 3 + c]));
            // Frame k maps into the canvas frame by a shift of 3 (anchor - k) pixels.
            let shift = 3.0 * (anchor as f64 - k as f64);
            let expect = [[1.0, 0.0, shift], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let err = mean_corner_error(&m, &expect, 320.0, 240.0);
            assert!(err < 0.3, "{canvas} frame {k}: {err} px, {m:?}");
        }
        let rep: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        assert_eq!(rep["pairs"].as_array().unwrap().len(), 2);
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
#[ignore = "needs .assets (scripts/setup-assets.sh)"]
fn clip_of_tree_avi_via_ffmpeg() {
    let video = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.assets/opencv-doc/tree.avi");
    assert!(video.exists(), "{} is missing: run scripts/setup-assets.sh first", video.display());
    let d = scratch("tree");
    let npy = d.join("tree.npy");
    let out = madiff()
        .args(["homography", "clip"])
        .arg(&video)
        .args(["--canvas", "last", "--downscale", "1", "--out"])
        .arg(&npy)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["frames"], 449, "{summary}");
    let arr = madiff_data::npy::read(&npy).unwrap();
    assert_eq!(arr.shape, vec![449, 3, 3]);
    // Canvas = last frame: its matrix is the identity.
    let v = arr.to_f64();
    assert_eq!(&v[448 * 9..], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn mask_boxes_drop_keypoints_and_bad_files_are_clear_errors() {
    let d = scratch("masks");
    let a = scene(320, 240);
    let b = warp(&a, &G);
    let (pa, pb) = (d.join("a.png"), d.join("b.png"));
    a.save_png(&pa).unwrap();
    b.save_png(&pb).unwrap();
    let plain = pair_json(&pa, &pb, &[]);
    // The left half of A masked: fewer keypoints in A, B untouched, still a good estimate.
    let half = d.join("half.json");
    std::fs::write(&half, r#"{"a": [[0, 0, 160, 240]]}"#).unwrap();
    let v = pair_json(&pa, &pb, &["--mask-boxes", half.to_str().unwrap()]);
    let (k0, k1) = (v["keypoints"][0].as_u64().unwrap(), plain["keypoints"][0].as_u64().unwrap());
    assert!(k0 < k1 * 7 / 10, "{v} vs {plain}");
    assert_eq!(v["keypoints"][1], plain["keypoints"][1]);
    assert_eq!(v["ok"], true, "{v}");
    let err = mean_corner_error(&mat(&v["H"]), &invert(&G).unwrap(), 320.0, 240.0);
    assert!(err < 1.0, "masked corner error {err} px: {v}");
    // All of B masked: no keypoints, a flagged identity.
    let all = d.join("all.json");
    std::fs::write(&all, r#"{"b": [[-1, -1, 400, 300]]}"#).unwrap();
    let v = pair_json(&pa, &pb, &["--mask-boxes", all.to_str().unwrap()]);
    assert_eq!(
        (v["keypoints"][1].as_u64(), &v["failure"]),
        (Some(0), &serde_json::json!("too_few_keypoints"))
    );
    // Bad files: the message names the file and what is wrong; nothing is written.
    let npy = d.join("never.npy");
    for (name, text, want) in [
        ("broken.json", "{\"a\": [[0, 0, 1", "not valid JSON"),
        ("field.json", r#"{"a": [[0, 0, 1]]}"#, "\"a\"[0]"),
        ("key.json", r#"{"left": []}"#, "unknown key"),
    ] {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        let out = madiff()
            .args(["homography", "pair"])
            .arg(&pa)
            .arg(&pb)
            .arg("--mask-boxes")
            .arg(&p)
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.code() == Some(2) && e.contains(name) && e.contains(want), "{name}: {e}");
        let out = madiff()
            .args(["homography", "clip"])
            .arg(&d)
            .arg("--out")
            .arg(&npy)
            .arg("--mask-boxes")
            .arg(&p)
            .output()
            .unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains(name));
        assert!(!npy.exists());
    }
    // A clip: frame 2 fully masked (object form), or frame 1 (list form).
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for k in 0..3 {
        let g = [[1.0, 0.0, 2.0 * k as f64], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        warp(&a, &g).save_png(&frames.join(format!("f{k}.png"))).unwrap();
    }
    for (text, failed) in [(r#"{"2": [[0, 0, 320, 240]]}"#, 2), (r#"[[], [[0, 0, 320, 240]], []]"#, 1)] {
        let m = d.join("clip_masks.json");
        std::fs::write(&m, text).unwrap();
        let out = madiff()
            .args(["homography", "clip"])
            .arg(&frames)
            .arg("--out")
            .arg(&npy)
            .arg("--mask-boxes")
            .arg(&m)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let want: Vec<usize> = if failed == 2 { vec![2] } else { vec![1, 2] };
        assert_eq!(summary["failed_pairs"], serde_json::json!(want), "{text}: {summary}");
    }
    std::fs::remove_dir_all(&d).ok();
}
