//! `madiff data export` driven as a user would, on the madiff-data fixtures.

use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../madiff-data/tests/fixtures")
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-data-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn export(
    format: &str,
    root: &str,
    split: &str,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
        .args(["data", "export", "--format", format, "--root"])
        .arg(fixtures().join(root))
        .args(["--split", split, "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn exports_every_format_with_the_issue_fields() {
    let d = out_dir("all");
    let cases = [
        ("egopat3d", "egopat3d", "test_novel", 2),
        ("h2o", "h2o", "test", 4),
        ("ek100", "ek100", "val", 2),
        ("ek55", "ek55", "test", 2),
        ("egtea", "egtea", "test", 2),
        ("synth", "synth", "train", 1),
        ("user", "user/with_frames", "test", 1),
    ];
    for (format, root, split, n) in cases {
        let out = d.join(format!("{format}.jsonl"));
        let o = export(format, root, split, &out, &[]);
        assert!(o.status.success(), "{format}: {}", String::from_utf8_lossy(&o.stderr));
        let l = lines(&out);
        assert_eq!(l.len(), n, "{format}");
        for x in &l {
            for key in ["id", "n_valid", "n_obs", "past", "future", "valid", "canvas", "affordance"] {
                assert!(x.get(key).is_some(), "{format}: no `{key}` in {x}");
            }
            let (nv, no) = (x["n_valid"].as_u64().unwrap() as usize, x["n_obs"].as_u64().unwrap() as usize);
            assert_eq!(x["past"].as_array().unwrap().len(), no);
            assert_eq!(x["future"].as_array().unwrap().len(), nv - no);
            assert_eq!(x["valid"].as_array().unwrap().len(), nv - no);
        }
    }
    // Exact content of one line: the H2O left window.
    let h = lines(&d.join("h2o.jsonl"));
    assert_eq!(h[0]["id"], "sub1_h1_0/left/0");
    assert_eq!(h[0]["hand"], "left");
    assert_eq!(h[0]["canvas"], "local");
    assert_eq!((h[0]["n_valid"].as_u64(), h[0]["n_obs"].as_u64()), (Some(40), Some(24)));
    let p0 = &h[0]["past"][0];
    assert!(
        (p0[0].as_f64().unwrap() - 380.0 / 1280.0).abs() < 1e-6
            && (p0[1].as_f64().unwrap() - 430.0 / 720.0).abs() < 1e-6
    );
    assert!(h[0].get("verb").is_none());
    // EK: canvas last, right then left, verb and validity.
    let e = lines(&d.join("ek100.jsonl"));
    assert_eq!(
        (e[0]["id"].as_str(), e[0]["hand"].as_str(), e[0]["canvas"].as_str()),
        (Some("3"), Some("right"), Some("last"))
    );
    assert_eq!(e[1]["valid"], serde_json::json!([true, true, false, false]));
    assert_eq!(e[0]["verb"], "put");
    let s = lines(&d.join("synth.jsonl"));
    assert_eq!(
        (s[0]["verb"].as_str(), s[0]["affordance"].as_array().map(Vec::len)),
        (Some("reach"), Some(2))
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn compat_fps_option_and_errors_name_the_path() {
    let d = out_dir("err");
    let out = d.join("x.jsonl");
    let o = export("ek100", "ek100", "val", &out, &["--ek-fps-compat"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(lines(&out).len(), 2);
    let o = export("egopat3d", "missing_root", "train", &d.join("y.jsonl"), &[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("missing_root"), "{err}");
    assert!(!d.join("y.jsonl").exists(), "no output on failure");
    let o = export("egopat3d", "egopat3d", "holdout", &out, &[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown split"));
    std::fs::remove_dir_all(&d).unwrap();
}
