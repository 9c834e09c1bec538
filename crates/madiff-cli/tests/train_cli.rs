//! `madiff synth → train → eval → predict → report` as a user chains them, on a tiny world.

mod common;

use common::*;
use std::path::Path;
use std::process::Command;

/// Epochs of the chain's run: with the demo's recipe (lr 4e-3, the trajectory terms ×10,
/// waypoints from the last observed point, deterministic DDIM at half-scale noise) enough for
/// the tiny model to beat CVH on its training clips (ADE about 0.10 against CVH's 0.128, in
/// about 3 s of training on 2 cores).
const CHAIN_EPOCHS: usize = 30;

/// The tiny experiment trained [`CHAIN_EPOCHS`] epochs with the demo's recipe.
fn chain_config() -> String {
    CONFIG.replace("lr = 2e-3\nbatch_size = 8\nepochs = 2", &format!("lr = 4e-3\nbatch_size = 8\nepochs = {CHAIN_EPOCHS}"))
        + "origin = \"last_observed\"\n[losses]\ndecoded = 10.0\nreg = 2.0\n[sampling]\nkind = \"ddim\"\neta = 0.0\ntemperature = 0.5\n"
}

#[test]
fn train_eval_predict_report_chain() {
    let dir = scratch("chain");
    let data = world(&dir);
    let cfg = dir.join("tiny.toml");
    let config = chain_config();
    assert!(config.contains(&format!("epochs = {CHAIN_EPOCHS}")));
    std::fs::write(&cfg, &config).unwrap();
    let run_dir = dir.join("run");
    let summary = run(&mut train(&cfg, &data, &run_dir));
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["epochs"].as_array().unwrap().len(), CHAIN_EPOCHS);
    for f in ["last.safetensors", "state.safetensors", "metrics.jsonl", "loss.png", "config.toml"] {
        assert!(run_dir.join(f).exists(), "{f} missing");
    }
    let eval = run(madiff()
        .args(["eval", "--split", "train", "--samples", "3", "--json", "--checkpoint"])
        .arg(&run_dir)
        .arg("--data")
        .arg(&data));
    let e: serde_json::Value = serde_json::from_str(&eval).unwrap();
    let ade = |m: &str| e["methods"][m]["overall"]["ADE"].as_f64().unwrap();
    for m in ["madiff", "cvh"] {
        assert!(ade(m).is_finite() && ade(m) > 0.0, "{m}: {}", ade(m));
    }
    // A trained run forecasts its own clips better than extrapolating the last velocity.
    assert!(ade("madiff") < ade("cvh"), "ADE: madiff {} is not below CVH's {}", ade("madiff"), ade("cvh"));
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
    assert_eq!(std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap().lines().count(), CHAIN_EPOCHS);
    // Resuming with another feature source is refused, naming both.
    let other = dir.join("other-source.toml");
    std::fs::write(
        &other,
        config.replace("source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1", "source = \"none\""),
    )
    .unwrap();
    let out = train(&other, &data, &run_dir).arg("--resume").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("features.source") && err.contains("\"backbone\"") && err.contains("\"none\""),
        "{err}"
    );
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

/// The options of `predict --video` are refused with `--clip`, and those of `--clip` with
/// `--video`, naming both (they were dropped without a word).
#[test]
fn predict_refuses_the_options_of_the_other_input() {
    let dir = scratch("predict-options");
    let base = |input: &str| {
        let mut c = madiff();
        c.args(["predict", "--checkpoint"]).arg(dir.join("run")).arg(input).arg(dir.join("in"));
        c.arg("--out").arg(dir.join("out"));
        c
    };
    for (input, extra, other) in [
        ("--clip", &["--every", "2"][..], "--video"),
        ("--clip", &["--stride", "3"][..], "--video"),
        ("--clip", &["--gif"][..], "--video"),
        ("--clip", &["--models", "hands"][..], "--video"),
        ("--video", &["--id", "c0"][..], "--clip"),
        ("--video", &["--format", "synth"][..], "--clip"),
        ("--video", &["--split", "train"][..], "--clip"),
    ] {
        let out = base(input).args(extra).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{input} {extra:?}: {err}");
        assert!(
            err.contains(&format!("'{}", extra[0]))
                && err.contains(&format!("'{input} "))
                && err.contains("cannot be used with"),
            "{input} {extra:?} ({other} only): {err}"
        );
    }
    assert!(!dir.join("out").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `madiff predict --video VIDEO --checkpoint RUN --out OUT`.
fn predict_video(run_dir: &Path, video: &Path, out: &Path) -> Command {
    let mut c = madiff();
    c.args(["predict", "--samples", "4", "--checkpoint"])
        .arg(run_dir)
        .arg("--video")
        .arg(video)
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn predict_video_refuses_npy_checkpoints_and_missing_videos() {
    let dir = scratch("video-refusals");
    let npy = CONFIG.replace("source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1", "source = \"none\"");
    let run_dir = tiny_run(&dir, &npy);
    let out = madiff()
        .args(["predict", "--checkpoint"])
        .arg(&run_dir)
        .args(["--video", "/no/such/clip.mp4", "--out"])
        .arg(dir.join("pred"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("/no/such/clip.mp4") && e.contains("no such file"), "{e}");
    // A run trained on precomputed maps cannot take a video: the message names what can.
    let npy_ck = dir.join("npy.safetensors");
    as_npy_run(&run_dir.join("last.safetensors"), &npy_ck);
    let frame = dir.join("clip.png");
    image::RgbImage::new(32, 24).save(&frame).unwrap();
    let out = madiff()
        .args(["predict", "--checkpoint"])
        .arg(&npy_ck)
        .arg("--video")
        .arg(&frame)
        .arg("--out")
        .arg(dir.join("pred"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("features.source") && e.contains("backbone, mobilenet_v2, handfeat, onnx, none"),
        "{e}"
    );
    assert!(!dir.join("pred/predictions.json").exists());
}

/// The own-video pipeline on real footage: tree.avi, where a real hand enters in the last ≈ 90
/// frames, with a checkpoint trained here on the synthetic world. Checks the structure, not
/// the accuracy.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn predict_video_on_tree_avi_forecasts_the_entering_hand() {
    let dir = scratch("video-tree");
    let run_dir = tiny_run(&dir, CONFIG);
    let out_dir = dir.join("pred");
    let summary = run(&mut predict_video(&run_dir, &asset("opencv-doc/tree.avi"), &out_dir));
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(s["frames"], 449);
    assert!(s["tracked_frames"].as_u64().unwrap() >= 30, "{s}");
    let p: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("predictions.json")).unwrap()).unwrap();
    let keys = p["keyframes"].as_array().unwrap();
    assert!(!keys.is_empty());
    let window = p["window"].as_u64().unwrap() as usize;
    for k in keys {
        let frame = k["frame"].as_u64().unwrap();
        assert!(frame >= 350 && frame % 4 == (window as u64 - 1) % 4, "keyframe {frame}");
        for h in k["hands"].as_array().unwrap() {
            assert_eq!(h["past"].as_array().unwrap().len(), window);
            let samples = h["samples"].as_array().unwrap();
            assert_eq!(samples.len(), 4);
            let all = samples.iter().flat_map(|s| s.as_array().unwrap()).chain(h["mean"].as_array().unwrap());
            for q in all {
                assert!(q[0].as_f64().unwrap().is_finite() && q[1].as_f64().unwrap().is_finite());
            }
            assert_eq!(h["hotspot"].as_array().unwrap().len(), 32);
        }
        assert!(k["latency"]["total_ms"].as_f64().unwrap() > 0.0);
    }
    // One overlay frame per video frame.
    let ffmpeg = asset("ffmpeg/ffmpeg");
    let probe = Command::new(ffmpeg)
        .arg("-i")
        .arg(out_dir.join("overlay.mp4"))
        .args(["-f", "null", "-"])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&probe.stderr);
    let frames = log.rsplit("frame=").next().unwrap().split_whitespace().next().unwrap().to_string();
    assert_eq!(frames, "449", "{log}");
    assert!(!out_dir.join(format!(".frames-{}", std::process::id())).exists());
}

#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn predict_video_without_a_hand_or_too_short_writes_nothing() {
    let dir = scratch("video-empty");
    let run_dir = tiny_run(&dir, CONFIG);
    let ffmpeg = asset("ffmpeg/ffmpeg");
    // The first 60 frames of tree.avi (no hand yet), and its first 3 (shorter than a window).
    for (name, frames) in [("nohand.mp4", "60"), ("short.mp4", "3")] {
        let st = Command::new(&ffmpeg)
            .args(["-v", "error", "-y", "-i"])
            .arg(asset("opencv-doc/tree.avi"))
            .args(["-frames:v", frames, "-pix_fmt", "yuv420p"])
            .arg(dir.join(name))
            .status()
            .unwrap();
        assert!(st.success());
    }
    let out = predict_video(&run_dir, &dir.join("nohand.mp4"), &dir.join("p1")).output().unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no hand was tracked"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = predict_video(&run_dir, &dir.join("short.mp4"), &dir.join("p2")).output().unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("a forecast needs"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for d in ["p1", "p2"] {
        let left: Vec<_> = std::fs::read_dir(dir.join(d)).map(|r| r.flatten().collect()).unwrap_or_default();
        assert!(left.is_empty(), "{d}: {left:?}");
    }
}

/// A run on torchvision's ImageNet MobileNetV2 (frozen, its map computed once per clip) trains,
/// evaluates and writes its checkpoint; a missing weight file names the setup script.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_mobilenet_v2_run_trains_and_evaluates() {
    let dir = scratch("mobilenet");
    let cfg = CONFIG.replace(
        "source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1",
        "source = \"mobilenet_v2\"\ninput_size = [384, 224]\ntap = \"stride16\"",
    );
    let run_dir = tiny_run(&dir, &cfg);
    assert!(run_dir.join("best.safetensors").exists());
    let data = dir.join("data");
    evaluates(&run_dir, &data);
    let missing = cfg.replace("tap = \"stride16\"", "tap = \"stride16\"\nweights = \"/no/mobilenet.pth\"");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, missing).unwrap();
    let o = train(&bad, &data, &dir.join("run2")).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/no/mobilenet.pth") && e.contains("setup-assets.sh"), "{e}");
}

/// A run on MobileNetV2 with the goal detector (trained on the frames at a quarter of
/// mobilenet_v2's 384×224) trains, writes the detector's report and evaluates; the projection
/// makes all but the 5 goal channels.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_mobilenet_v2_run_with_the_goal_detector_trains_and_evaluates() {
    let dir = scratch("mobilenet-goal");
    let cfg = CONFIG.replace(
        "source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1",
        "source = \"mobilenet_v2\"\ninput_size = [384, 224]\n[features.goal]\nenabled = true\ninput_size = [96, 56]\nwidth = 4\ndepth = 1\nepochs = 1",
    );
    let run_dir = tiny_run(&dir, &cfg);
    assert!(run_dir.join("goal.json").exists() && run_dir.join("goal.safetensors").exists());
    let ck = madiff_experiment::experiment::Experiment::read_checkpoint(&run_dir.join("last.safetensors"))
        .unwrap();
    assert_eq!(ck.tensors["pretrained.project.weight"].dims(), &[12 - 5, 1280]);
    evaluates(&run_dir, &dir.join("data"));
    // A goal frame that does not divide mobilenet_v2's is named.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, cfg.replace("input_size = [96, 56]", "input_size = [100, 56]")).unwrap();
    let o = train(&bad, &dir.join("data"), &dir.join("run2")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("features.goal.input_size"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run that fine-tunes MobileNetV2's last stage (and head) trains them: the checkpoint holds
/// them, moved from the pretrained weights, and evaluation reads them back (the same scores
/// twice). Bad `finetune_stages` are named.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_fine_tuned_mobilenet_v2_run_trains_and_evaluates() {
    let dir = scratch("mobilenet-finetune");
    let cfg = CONFIG.replace(
        "source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1",
        "source = \"mobilenet_v2\"\ninput_size = [384, 224]\nfinetune_stages = 1",
    );
    let run_dir = tiny_run(&dir, &cfg);
    let data = dir.join("data");
    let ck = madiff_experiment::experiment::Experiment::read_checkpoint(&run_dir.join("last.safetensors"))
        .unwrap();
    let weights = madiff_experiment::features::pretrained::weight_path(None);
    let net = madiff_vision::backbones::MobileNetV2::load(&weights, &candle_core::Device::Cpu).unwrap();
    let pretrained = net.suffix(madiff_vision::backbones::Tap::Stride32, 1).unwrap().params();
    assert_eq!(pretrained.len(), 8);
    for (name, t) in pretrained {
        let saved = &ck.tensors[&format!("pretrained.finetune.{name}")];
        assert_eq!(saved.dims(), t.dims(), "{name}");
        let moved = (saved - &t).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(moved > 0.0, "{name} did not train");
    }
    let eval = || {
        run(madiff()
            .args(["eval", "--split", "train", "--samples", "2", "--json", "--checkpoint"])
            .arg(&run_dir)
            .arg("--data")
            .arg(&data))
    };
    let first: serde_json::Value = serde_json::from_str(&eval()).unwrap();
    assert!(first.to_string().contains("ADE"), "{first}");
    let second: serde_json::Value = serde_json::from_str(&eval()).unwrap();
    assert_eq!(first["methods"], second["methods"]);
    for (text, want) in [
        ("finetune_stages = 8", "7 stages before the stride32 tap"),
        ("tap = \"stride16\"\nfinetune_stages = 6", "5 stages before the stride16 tap"),
        ("finetune_stage = 1", "finetune_stage"),
    ] {
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, cfg.replace("finetune_stages = 1", text)).unwrap();
        let o = train(&bad, &data, &dir.join("run2")).output().unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains("bad.toml") && e.contains(want), "{text}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run on the palm detector's hand-aware map (frozen, 256 channels, as GLIP's) trains,
/// evaluates and forecasts on a video; a missing model names the setup script.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn a_handfeat_run_trains_evaluates_and_forecasts_a_video() {
    let dir = scratch("handfeat");
    let cfg = CONFIG
        .replace(
            "source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1",
            "source = \"handfeat\"\ninput_size = [384, 224]",
        )
        .replace("visual_channels = 12", "visual_channels = 256");
    let run_dir = tiny_run(&dir, &cfg);
    let data = dir.join("data");
    evaluates(&run_dir, &data);
    let pred = dir.join("pred");
    run(&mut predict_video(&run_dir, &asset("opencv-doc/tree.avi"), &pred));
    let p: serde_json::Value =
        serde_json::from_slice(&std::fs::read(pred.join("predictions.json")).unwrap()).unwrap();
    assert!(!p["keyframes"].as_array().unwrap().is_empty());
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        cfg.replace("input_size = [384, 224]", "input_size = [384, 224]\nweights = \"/no/palm.onnx\""),
    )
    .unwrap();
    let o = train(&bad, &data, &dir.join("run2")).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/no/palm.onnx") && e.contains("setup-assets.sh"), "{e}");
    let wrong = dir.join("wrong.toml");
    std::fs::write(&wrong, cfg.replace("input_size = [384, 224]", "input_size = [96, 56]")).unwrap();
    let o = train(&wrong, &data, &dir.join("run3")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("handfeat takes [384, 224]"), "{e}");
}

/// A run on a user's ONNX model with a text prompt (the fixture of
/// `scripts/make_onnx_fixture.py`, read at an intermediate node) trains and evaluates; a
/// missing tap section or model file is named.
#[test]
#[ignore = "needs scripts/setup-assets.sh"]
fn an_onnx_run_with_a_text_prompt_trains_and_evaluates() {
    let dir = scratch("onnx");
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../madiff-vision/tests/fixtures");
    let section = format!(
        "source = \"onnx\"\ninput_size = [96, 56]\n[features.onnx]\nmodel = \"{}\"\nmean = [0.5, 0.5, 0.5]\nstd = [0.25, 0.25, 0.25]\ntap_node = \"fuse/\"\nchannels = 8\n[features.onnx.text]\ntokenizer = \"{}\"\nprompt = \"hand, which is cutting\"",
        fixtures.join("prompted.onnx").display(),
        fixtures.join("prompted_tokenizer.json").display()
    );
    // [features.onnx] and its text table follow the [features] keys, before [optim].
    let cfg = CONFIG.replace("source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1", &section);
    let run_dir = tiny_run(&dir, &cfg);
    let data = dir.join("data");
    evaluates(&run_dir, &data);
    let missing = dir.join("missing.toml");
    std::fs::write(&missing, cfg.replace("prompted.onnx", "absent.onnx")).unwrap();
    let o = train(&missing, &data, &dir.join("run2")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("absent.onnx") && e.contains("features.onnx.model"), "{e}");
    let no_tap = dir.join("no_tap.toml");
    std::fs::write(&no_tap, cfg.replace("tap_node = \"fuse/\"\n", "")).unwrap();
    let o = train(&no_tap, &data, &dir.join("run3")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("onnx.tap"), "{e}");
}

/// `madiff eval` of `run_dir` on `data`'s training split reports ADE.
fn evaluates(run_dir: &Path, data: &Path) {
    let out = run(madiff()
        .args(["eval", "--split", "train", "--samples", "2", "--json", "--checkpoint"])
        .arg(run_dir)
        .arg("--data")
        .arg(data));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v.to_string().contains("ADE"), "{v}");
}
