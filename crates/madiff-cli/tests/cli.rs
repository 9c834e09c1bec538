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
        assert_eq!(v["statistic"], "best", "{v}");
        let (best, median) =
            (v["ms_per_clip"].as_f64().unwrap(), v["median"]["ms_per_clip"].as_f64().unwrap());
        assert!(median >= best, "{v}");
    }
}

#[test]
fn bench_forecast_times_both_paths_and_they_agree() {
    let args = ["bench", "forecast", "--preset", "small", "--samples", "3", "--steps", "4", "--len", "10"];
    let out = madiff().args(args).args(["--iters", "2"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["statistic"], "best", "{v}");
    assert_eq!(v["steps"], serde_json::json!([999, 666, 333, 0]), "{v}");
    assert_eq!(v["shared_prefix"], 6, "{v}");
    for key in ["ms", "plain_ms", "speedup", "gflops", "efficiency"] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key} in {v}");
        assert!(v["median"][key].as_f64().is_some_and(|x| x > 0.0), "median {key} in {v}");
    }
    assert!(v["max_abs_difference"].as_f64().is_some_and(|d| d < 1e-4), "{v}");
    if !madiff_model::ops::bf16_available() {
        // bf16 on AMX tiles (bench_forecast_in_bf16_stays_near_f32): elsewhere an error that says so.
        let out = madiff().args(args).args(["--iters", "1", "--bf16"]).output().unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("AMX"));
    }
    let bad = madiff().args(["bench", "forecast", "--preset", "small", "--steps", "600"]).output().unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--steps 600"));
}

#[test]
#[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
fn bench_forecast_in_bf16_stays_near_f32() {
    if !madiff_model::ops::bf16_available() {
        // Run with --ignored on a CPU without AMX.
        println!("skipped: no AMX bf16 on this CPU, the bf16 forecast did not run");
        return;
    }
    let args = ["bench", "forecast", "--preset", "small", "--samples", "3", "--steps", "4", "--len", "10"];
    let out = madiff().args(args).args(["--iters", "1", "--bf16"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["bf16"]["ms"].as_f64().is_some_and(|x| x > 0.0), "{v}");
    assert!(v["bf16"]["max_abs_difference_to_plain"].as_f64().is_some_and(|d| d > 0.0 && d < 2e-2), "{v}");
}

#[test]
fn bench_prefix_times_the_cache_beside_both_full_paths_and_they_agree() {
    let args = ["bench", "prefix", "--preset", "small", "--samples", "3", "--steps", "4", "--len", "10"];
    let out = madiff().args(args).args(["--iters", "2"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["statistic"], "best", "{v}");
    assert_eq!(v["steps"], serde_json::json!([999, 666, 333, 0]), "{v}");
    // floor(0.6·10) = 6 observed frames: 5 from the warm cache, 1 computed.
    assert_eq!(v["n_obs"], 6, "{v}");
    assert_eq!(v["cache"], serde_json::json!({"reused": 5, "computed": 1}), "{v}");
    assert_eq!(v["cold_cache"], serde_json::json!({"reused": 0, "computed": 6}), "{v}");
    for key in
        ["cached_ms", "shared_ms", "plain_ms", "cold_cache_ms", "speedup_over_shared", "speedup_over_plain"]
    {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key} in {v}");
        assert!(v["median"][key].as_f64().is_some_and(|x| x > 0.0), "median {key} in {v}");
    }
    for key in ["max_abs_difference_to_shared", "max_abs_difference_to_plain"] {
        assert!(v[key].as_f64().is_some_and(|d| d < 1e-4), "{key} in {v}");
    }
    if !madiff_model::ops::bf16_available() {
        // bf16 on AMX tiles (bench_prefix_in_bf16_stays_near_f32): elsewhere an error that says so.
        let out = madiff().args(args).args(["--iters", "1", "--bf16"]).output().unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("AMX"));
    }
    let bad = madiff().args(["bench", "prefix", "--preset", "small", "--len", "1"]).output().unwrap();
    assert!(!bad.status.success());
}

#[test]
#[cfg_attr(not(madiff_build_cpu_amx), ignore = "needs a CPU with AMX bf16")]
fn bench_prefix_in_bf16_stays_near_f32() {
    if !madiff_model::ops::bf16_available() {
        // Run with --ignored on a CPU without AMX.
        println!("skipped: no AMX bf16 on this CPU, the bf16 prefix path did not run");
        return;
    }
    let args = ["bench", "prefix", "--preset", "small", "--samples", "3", "--steps", "4", "--len", "10"];
    let out = madiff().args(args).args(["--iters", "1", "--bf16"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["bf16"]["cached_ms"].as_f64().is_some_and(|x| x > 0.0), "{v}");
    assert!(v["bf16"]["max_abs_difference_to_plain"].as_f64().is_some_and(|d| d > 0.0 && d < 2e-2), "{v}");
}

/// `bench denoiser`'s options of the call inside sampling are refused where that call does not
/// run (a training step, a GPU, a model without the shared path), never dropped.
#[test]
fn bench_denoiser_refuses_sampling_options_it_would_drop() {
    let base = ["bench", "denoiser", "--preset", "small", "--batch", "2", "--len", "8", "--iters", "1"];
    for (extra, needle) in
        [(&["--train", "--bf16"][..], "--bf16"), (&["--train", "--samples", "2"][..], "--samples")]
    {
        let out = madiff().args(base).args(extra).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(
            err.contains(needle) && err.contains("--train") && err.contains("cannot be used with"),
            "{extra:?}: {err}"
        );
    }
    let path = scratch("bidirectional").join("model.json");
    let mut cfg = serde_json::to_value(madiff_model::ModelConfig::small()).unwrap();
    cfg["scan"] = serde_json::json!("bidirectional");
    std::fs::write(&path, cfg.to_string()).unwrap();
    for flag in [&["--samples", "2"][..], &["--bf16"][..]] {
        let out = madiff()
            .args(["bench", "denoiser", "--batch", "2", "--len", "8", "--iters", "1", "--config"])
            .arg(&path)
            .args(flag)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag:?}: {err}");
        assert!(err.contains(flag[0]) && err.contains("causal scans"), "{flag:?}: {err}");
    }
    // Without them a training step and a bidirectional model still run.
    let out = madiff()
        .args(["bench", "denoiser", "--batch", "2", "--len", "8", "--iters", "1", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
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

/// End to end: the README's main command trains every default method on three seeds, samples,
/// beats constant velocity, and agrees with the committed `docs/demo/report.json` within the
/// spread over seeds: every method's mean seen ADE and FDE within twice the larger of the two
/// reports' standard deviations (on a CPU of another kind, or within 5 % of the committed mean).
/// A CPU of another kind than the committed report's (its `timings.json` names it) trains to
/// other weights, like another seed; one of the same kind normally gives the same scores, and
/// the test says whether it did.
#[test]
#[ignore = "heavy: the README's main command, about 15 minutes on 2 cores"]
fn demo_runs_end_to_end_and_agrees_with_the_committed_report_within_its_spread() {
    let dir = scratch("demo");
    let out = madiff().args(["demo", "--out"]).arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    println!("{md}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(v["seeds"].as_array().map(Vec::len), Some(3), "three seeds by default");
    assert_eq!(v["world"], "egocentric");
    let m = &v["methods"];
    for name in ["madiff", "cvh", "seq2seq", "v1_no_egomotion"] {
        for metric in ["ADE", "FDE", "SIM", "AUC_J", "NSS"] {
            assert!(m[name][metric].as_f64().is_some_and(f64::is_finite), "{name} {metric}: {}", m[name]);
        }
        for seed in ["1", "2", "3"] {
            assert!(v["per_seed"][seed][name]["ADE"].as_f64().is_some(), "seed {seed} {name}");
        }
    }
    for metric in ["ADE", "FDE"] {
        let (ours, cvh) = (m["madiff"][metric].as_f64().unwrap(), m["cvh"][metric].as_f64().unwrap());
        assert!(ours < cvh, "{metric}: madiff {ours} vs cvh {cvh}");
    }
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/demo/report.json");
    let committed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    // Both runs' timings.json name the CPU kind they ran on.
    let cpu = |p: PathBuf| -> serde_json::Value {
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(p).unwrap()).unwrap()["cpu"]
            .clone()
    };
    let committed_cpu = cpu(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/demo/timings.json"));
    let same_kind = committed_cpu == cpu(dir.join("timings.json"));
    for (name, spread) in committed["spread"].as_object().unwrap() {
        for metric in ["ADE", "FDE"] {
            let c = &spread["seen"][metric];
            let r = &v["spread"][name]["seen"][metric];
            let (cm, cs) = (c["mean"].as_f64().unwrap(), c["std"].as_f64().unwrap());
            let (rm, rs) = (r["mean"].as_f64().unwrap(), r["std"].as_f64().unwrap());
            println!(
                "{name} {metric}: {rm:.4} ± {rs:.4} against the committed {cm:.4} ± {cs:.4} ({}, {})",
                if same_kind { "same CPU kind" } else { "another CPU kind" },
                if (rm - cm).abs() <= 1e-12 { "identical" } else { "different" }
            );
            // Three seeds estimate a spread coarsely: a run on another CPU kind may also be
            // within 5 % of the committed mean.
            let floor = if same_kind { 0.0 } else { 0.05 * cm.abs() };
            assert!(
                (rm - cm).abs() <= (2.0 * cs.max(rs)).max(floor) + 1e-6,
                "{name} {metric}: {rm} ± {rs} is more than twice the spread from the committed {cm} ± {cs}"
            );
        }
    }
    for f in [
        "loss_curves.png",
        "error_bars.png",
        "prediction_0.png",
        "runs/madiff/best.safetensors",
        "runs/seed-3/madiff/best.safetensors",
        "timings.json",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    assert!(v["clips"]["test_seen"].as_u64().unwrap() + v["clips"]["test_unseen"].as_u64().unwrap() >= 300);
    // `madiff report` on the run gives the same mean ± std as the report.
    let table = String::from_utf8(madiff().arg("report").arg(&dir).output().unwrap().stdout).unwrap();
    let ade = &v["spread"]["madiff"]["seen"]["ADE"];
    let cell = format!("{:.4} ± {:.4}", ade["mean"].as_f64().unwrap(), ade["std"].as_f64().unwrap());
    assert!(table.contains(&format!("| madiff | 3 | {cell} |")), "{table}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The README's main command with its first seed only (`--seeds 1`: the same worlds, egomotion
/// and goal detector, every default method trained once; what CI runs, the three-seed run
/// above being its longest check). Every method's seen ADE and FDE against the committed
/// `docs/demo/report.json`: on a CPU of the committed report's kind, against that report's own
/// first seed, within twice its spread over seeds (the test says whether they are identical);
/// on another kind, which trains to other weights like another seed, against the committed
/// mean within three times that spread or 5 % of the mean.
#[test]
#[ignore = "heavy: the README's main command with one seed, about 10 minutes on 2 cores"]
fn the_demo_s_first_seed_agrees_with_the_committed_report() {
    let dir = scratch("demo-seed-1");
    let out = madiff().args(["demo", "--seeds", "1", "--out"]).arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |p: PathBuf| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
            .unwrap()
    };
    let docs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/demo");
    let (run, committed) = (read(dir.join("report.json")), read(docs.join("report.json")));
    assert_eq!(run["seeds"], serde_json::json!([1]), "one seed");
    let same_kind = read(docs.join("timings.json"))["cpu"] == read(dir.join("timings.json"))["cpu"];
    let names: Vec<&String> = committed["per_seed"]["1"].as_object().unwrap().keys().collect();
    assert!(names.len() >= 4, "{names:?}");
    for name in names {
        for metric in ["ADE", "FDE"] {
            let got =
                run["per_seed"]["1"][name][metric].as_f64().unwrap_or_else(|| panic!("{name} {metric}"));
            let c = &committed["spread"][name]["seen"][metric];
            let (cm, cs) = (c["mean"].as_f64().unwrap(), c["std"].as_f64().unwrap());
            let (want, tol) = match same_kind {
                true => (committed["per_seed"]["1"][name][metric].as_f64().unwrap(), 2.0 * cs),
                false => (cm, (3.0 * cs).max(0.05 * cm.abs())),
            };
            println!(
                "{name} {metric}: {got:.4} against {want:.4} ({}, {})",
                if same_kind {
                    "the committed seed 1, same CPU kind"
                } else {
                    "the committed mean, another CPU kind"
                },
                if (got - want).abs() <= 1e-12 { "identical" } else { "different" }
            );
            assert!(
                (got - want).abs() <= tol + 1e-6,
                "{name} {metric}: {got} is more than {tol} from {want}"
            );
        }
    }
    for f in
        ["report.md", "loss_curves.png", "error_bars.png", "prediction_0.png", "runs/madiff/best.safetensors"]
    {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A variant whose overlay has an unknown key, or that is not NAME=FILE, is refused by name
/// before the demo synthesises or writes anything.
#[test]
fn demo_refuses_a_bad_variant_before_any_work() {
    let dir = scratch("demo-bad-variant");
    let overlay = dir.join("typo.toml");
    std::fs::write(&overlay, "[model]\nvisual_guidanse = true\n").unwrap();
    let out_dir = dir.join("out");
    for (arg, want) in
        [(format!("typo={}", overlay.display()), "visual_guidanse"), ("typo".to_string(), "NAME=FILE")]
    {
        let out = madiff().args(["demo", "--out"]).arg(&out_dir).arg("--variant").arg(&arg).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want), "{arg}: {err}");
        assert!(!out_dir.exists(), "{arg}: the demo wrote {}", out_dir.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The same seed gives the same `report.json`, byte for byte, from two different working
/// folders (a reduced demo: few clips, two epochs, two methods).
#[test]
fn a_reduced_demo_gives_the_same_report_from_two_folders() {
    let root = scratch("demo-twice");
    let mut reports = Vec::new();
    for name in ["first", "second"] {
        let cwd = root.join(name);
        std::fs::create_dir_all(&cwd).unwrap();
        let out = madiff()
            .current_dir(&cwd)
            .args(["demo", "--out", "demo", "--train-clips", "14", "--test-clips", "8", "--epochs", "2"])
            .args(["--methods", "madiff,seq2seq", "--samples", "2", "--frames", "12", "--size", "160x90"])
            .args(["--seeds", "2"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        reports.push(std::fs::read(cwd.join("demo/report.json")).unwrap());
        assert!(cwd.join("demo/timings.json").exists());
    }
    assert_eq!(reports[0], reports[1], "report.json differs between two runs of the same seed");
    let v: serde_json::Value = serde_json::from_slice(&reports[0]).unwrap();
    assert!(v["methods"]["madiff"]["ADE"].as_f64().is_some_and(f64::is_finite), "{v}");
    // Two seeds: each method's mean and sample std over them, and `madiff report` agrees.
    let (a, b) = (
        v["per_seed"]["1"]["madiff"]["ADE"].as_f64().unwrap(),
        v["per_seed"]["2"]["madiff"]["ADE"].as_f64().unwrap(),
    );
    let s = &v["spread"]["madiff"]["seen"]["ADE"];
    assert!((s["mean"].as_f64().unwrap() - (a + b) / 2.0).abs() < 1e-12, "{s}");
    assert!((s["std"].as_f64().unwrap() - (a - b).abs() / 2f64.sqrt()).abs() < 1e-12, "{s}");
    assert_eq!(v["spread"]["cvh"]["seen"]["ADE"]["std"], 0.0);
    assert!(root.join("first/demo/runs/seed-2/madiff/best.safetensors").exists());
    let out = madiff().arg("report").arg(root.join("first/demo")).output().unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cell = format!("{:.4} ± {:.4}", s["mean"].as_f64().unwrap(), s["std"].as_f64().unwrap());
    assert!(table.contains(&format!("| madiff | 2 | {cell} |")), "{table}");
    assert!(table.contains("| seed 2/seq2seq |"), "{table}");
    let _ = std::fs::remove_dir_all(&root);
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

/// An unknown `--methods` name is refused before anything runs, naming the known methods (it
/// once trained nothing and wrote a CVH-only report).
#[test]
fn demo_refuses_an_unknown_method_naming_the_known_ones() {
    let dir = scratch("demo-methods");
    let out =
        madiff().args(["demo", "--methods", "madiff,madif", "--out"]).arg(dir.join("demo")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("'madif'"), "{err}");
    for known in ["v4_bidirectional", "madiff", "seq2seq", "trajectory_only", "cvh"] {
        assert!(err.contains(known), "{known} not named: {err}");
    }
    assert!(!dir.join("demo").exists(), "the refused demo wrote its folder");
    let _ = std::fs::remove_dir_all(&dir);
}
