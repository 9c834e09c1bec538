//! `madiff homography clip` with the plausibility gates: a rejected pair and a failed pair are
//! written as their stand-ins, counted in the summary, said on stderr, and the exit status is 0
//! (as `madiff prepare` does); gate options are checked.

mod common;

use common::*;
use madiff_data::npy;
use madiff_geometry::synthetic::BlobScene;
use madiff_geometry::GreyImage;
use std::path::Path;

/// Frames 0–3: windows of one textured scene at x = 0, 4 and 104 (a 100 px jump: more than a
/// quarter of the 320 px width), then a blank frame.
fn frames(dir: &Path) {
    let scene =
        BlobScene { blobs: 400, r_min: 1.5, r_span: 5.0, amplitude: 80.0, base: 110.0, ramp: 0.0, seed: 9 };
    let big = scene.render(480, 240);
    let window = |x0: usize| {
        let data: Vec<f32> = (0..240)
            .flat_map(|y| (0..320).map(move |x| (x, y)))
            .map(|(x, y)| big.data()[y * 480 + x0 + x])
            .collect();
        GreyImage::new(320, 240, data).unwrap()
    };
    std::fs::create_dir_all(dir).unwrap();
    for (k, img) in [window(0), window(4), window(104), GreyImage::filled(320, 240, 128.0)].iter().enumerate()
    {
        img.save_png(&dir.join(format!("{k:03}.png"))).unwrap();
    }
}

fn clip(dir: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    madiff().args(["homography", "clip"]).arg(dir).arg("--out").arg(out).args(extra).output().unwrap()
}

fn translation(m: &[f64], k: usize) -> f64 {
    m[k * 9 + 2]
}

#[test]
fn rejected_and_failed_pairs_are_written_counted_and_exit_0() {
    let d = scratch("egomotion-gates");
    let input = d.join("frames");
    frames(&input);
    let out = d.join("m.npy");

    let o = clip(&input, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["failed_pairs"], serde_json::json!([3]), "{s}");
    assert_eq!(s["rejected_pairs"], serde_json::json!([2]), "{s}");
    assert_eq!((s["fill"].as_str(), s["interpolated_pairs"].as_u64()), (Some("identity"), Some(0)));
    assert!(
        err.contains("1 of 3 pairs failed, 1 rejected by the gates") && err.contains("exit status 0"),
        "{err}"
    );
    let m = npy::read(&out).unwrap().to_f64();
    assert_eq!(m.len(), 4 * 9);
    // Frame 1 sits 4 px right of frame 0; the rejected and the failed pair add nothing.
    assert!((translation(&m, 1) - 4.0).abs() < 0.5, "{m:?}");
    assert_eq!(m[9..18], m[18..27]);
    assert_eq!(m[18..27], m[27..36]);

    // The report says which gate rejected the pair.
    let report = d.join("r.json");
    let o = clip(&input, &out, &["--report", report.to_str().unwrap()]);
    assert!(o.status.success());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["pairs"][1]["failure"], serde_json::json!({"rejected": "corner_shift"}), "{r}");
    assert_eq!(r["counts"], serde_json::json!({"pairs": 3, "failed": 1, "rejected": 1, "interpolated": 0}));

    // Without the gates the 100 px jump is accepted (and right).
    let o = clip(&input, &out, &["--no-gates"]);
    assert!(o.status.success());
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["rejected_pairs"], serde_json::json!([]));
    assert!((translation(&npy::read(&out).unwrap().to_f64(), 2) - 104.0).abs() < 1.0);

    // A looser corner bound accepts it too; interpolation continues the 4 px motion instead.
    let o = clip(&input, &out, &["--max-corner-shift", "0.4"]);
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["rejected_pairs"], serde_json::json!([]));
    let o = clip(&input, &out, &["--fill", "interpolate"]);
    assert!(o.status.success());
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["interpolated_pairs"], 2, "{s}");
    let m = npy::read(&out).unwrap().to_f64();
    assert!((translation(&m, 3) - 12.0).abs() < 1.5, "{m:?}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn gate_options_are_checked() {
    let d = scratch("egomotion-gate-options");
    let input = d.join("frames");
    frames(&input);
    let out = d.join("m.npy");
    for (args, needle) in [
        (&["--min-inlier-ratio", "2"][..], "min_inlier_ratio"),
        (&["--det-range", "2,3"][..], "det_range"),
        (&["--det-range", "x"][..], "--det-range"),
        (&["--max-corner-shift", "0"][..], "max_corner_shift"),
        (&["--no-gates", "--min-inliers", "3"][..], "--no-gates"),
    ] {
        let o = clip(&input, &out, args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote an output");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn prepare_counts_rejected_pairs_writes_every_stack_and_exits_0() {
    let d = scratch("egomotion-prepare");
    let root = d.join("data");
    run(madiff()
        .args([
            "synth",
            "--low-texture",
            "--clips",
            "4",
            "--seed",
            "3",
            "--frames",
            "12",
            "--split-mix",
            "1,0,0,0",
        ])
        .arg("--out")
        .arg(&root));
    // The true homographies are written by synth: remove them so that prepare estimates its own.
    std::fs::remove_dir_all(root.join("motion_feats")).unwrap();
    let o = madiff()
        .args(["prepare", "--format", "synth", "--split", "train", "--homographies", "--quiet", "--root"])
        .arg(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rejected = s["pairs"]["rejected"].as_u64().unwrap();
    assert!(rejected > 0, "no pair of the low-texture world was rejected: {s}");
    assert_eq!(s["pairs"]["pairs"], 4 * 11, "{s}");
    assert_eq!(s["failed"], serde_json::json!([]));
    assert!(err.contains("rejected by the gates") && err.contains("not failures"), "{err}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("prepare-report.json")).unwrap()).unwrap();
    assert_eq!(report["pairs"]["rejected"].as_u64(), Some(rejected));
    assert!(!report["pairs"]["clips"].as_array().unwrap().is_empty());
    let stacks = std::fs::read_dir(root.join("motion_feats")).unwrap().count();
    assert_eq!(stacks, 4);
    let _ = std::fs::remove_dir_all(&d);
}
