//! `madiff prepare` on small synthetic worlds (and the EK100 fixture): sharded runs agree byte
//! for byte with one process, reruns skip finished files and restore missing ones, one bad clip
//! is reported without stopping the others, and the loaders read the output back.

mod common;

use madiff_data::{Format, LoadOptions, Split};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Variables a scheduler may have set around the test run; each command starts without them.
const SCHEDULER_VARS: [&str; 5] = [
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_MIN",
    "SLURM_ARRAY_TASK_COUNT",
    "JOB_COMPLETION_INDEX",
    "MADIFF_SHARD_COUNT",
];

fn madiff() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_madiff"));
    for v in SCHEDULER_VARS {
        c.env_remove(v);
    }
    c
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-prepare-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A synthetic world of 8 clips (5 in train) without its motion files; returns the removed
/// true motion files by name.
fn world(dir: &Path, size: &str) -> BTreeMap<String, Vec<u8>> {
    let out = madiff()
        .args(["synth", "--clips", "8", "--size", size, "--frames", "12", "--out"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let truth = files(&dir.join("motion_feats"));
    std::fs::remove_dir_all(dir.join("motion_feats")).unwrap();
    truth
}

/// Every file of a folder (not recursive), name → bytes.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect()
}

fn prepare(root: &Path, extra: &[&str]) -> Command {
    let mut c = madiff();
    c.args(["prepare", "--format", "synth", "--split", "train", "--homographies", "--quiet", "--root"])
        .arg(root)
        .args(extra);
    c
}

fn summary(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("{e}: {} / {}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
    })
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let q = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &q);
        } else {
            std::fs::copy(&p, &q).unwrap();
        }
    }
}

#[test]
fn two_shards_in_parallel_write_the_same_bytes_as_one_process() {
    let d = scratch("shards");
    let (one, two) = (d.join("one"), d.join("two"));
    world(&one, "96x54");
    copy_tree(&one, &two);

    let out = prepare(&one, &[]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&out)["written"], 5);

    // Shard 0 by flag, shard 1 from Slurm's array variables, both at once.
    let a = prepare(&two, &["--shard", "0/2"]).stdout(std::process::Stdio::piped()).spawn().unwrap();
    let b = prepare(&two, &[])
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(a.status.success() && b.status.success());
    assert_eq!(summary(&a)["clips"], 3, "clips 0, 2 and 4 of 5");
    let sb = summary(&b);
    assert_eq!(sb["shard"], "1/2");
    assert_eq!(sb["clips"], 2, "clips 1 and 3 of 5");

    let (f1, f2) = (files(&one.join("motion_feats")), files(&two.join("motion_feats")));
    assert_eq!(f1.len(), 5);
    assert_eq!(f1.keys().collect::<Vec<_>>(), f2.keys().collect::<Vec<_>>());
    for (name, bytes) in &f1 {
        assert!(f2[name] == *bytes, "{name} differs between one process and two shards");
    }
    for r in ["prepare-report-shard-0-of-2.json", "prepare-report-shard-1-of-2.json"] {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(two.join(r)).unwrap()).unwrap();
        assert_eq!(v["failed"].as_array().map(Vec::len), Some(0), "{r}");
    }
}

#[test]
fn a_rerun_restores_a_deleted_output_and_skips_the_others() {
    let d = scratch("rerun");
    world(&d, "96x54");
    assert!(prepare(&d, &[]).status().unwrap().success());
    let dir = d.join("motion_feats");
    let before = files(&dir);
    let mtimes = |dir: &Path| -> BTreeMap<String, std::time::SystemTime> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap())
            .map(|e| {
                (e.file_name().to_string_lossy().into_owned(), e.metadata().unwrap().modified().unwrap())
            })
            .collect()
    };
    let t0 = mtimes(&dir);
    let victim = before.keys().nth(2).unwrap().clone();
    std::fs::remove_file(dir.join(&victim)).unwrap();

    let out = prepare(&d, &["--jobs", "1"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&out);
    assert_eq!((s["written"].as_u64(), s["skipped"].as_u64()), (Some(1), Some(4)));
    assert_eq!(files(&dir), before, "the restored file has the same bytes");
    let t1 = mtimes(&dir);
    for (name, t) in &t0 {
        if *name != victim {
            assert_eq!(t1[name], *t, "{name} was rewritten");
        }
    }
    // No temporary files left beside the outputs.
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with('.')));
}

#[test]
fn bad_frames_fail_their_clips_only_and_are_reported() {
    let d = scratch("corrupt");
    world(&d, "96x54");
    let m = madiff_data::adapters::read_manifest(&d.join("synth_manifest.json")).unwrap();
    let train: Vec<String> = m.clips.iter().filter(|c| c.split == "train").map(|c| c.id.clone()).collect();
    let (corrupt, gap, bad_label) = (&train[0], &train[1], &train[2]);
    let frames = |id: &str| d.join("video_clips_hand").join(id);
    std::fs::write(frames(corrupt).join("00005.jpg"), b"not a jpeg at all").unwrap();
    std::fs::remove_file(frames(gap).join("00004.jpg")).unwrap();
    // A broken trajectory file is the loader's business, not a reason to skip the clip's frames.
    std::fs::write(d.join("trajectory_repair").join(format!("{bad_label}.pkl")), b"junk").unwrap();

    let out = prepare(&d, &[]).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&out);
    assert_eq!(s["written"], 3);
    let mut expected = vec![corrupt.clone(), gap.clone()];
    expected.sort();
    assert_eq!(s["failed"], serde_json::json!(expected));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(corrupt.as_str()) && err.contains(gap.as_str()) && !err.contains("panicked"),
        "{err}"
    );

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("prepare-report.json")).unwrap()).unwrap();
    let failed = report["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 2);
    let reason =
        |id: &str| failed.iter().find(|f| f["clip"] == id).unwrap()["reason"].as_str().unwrap().to_owned();
    assert!(reason(corrupt).contains("00005.jpg"), "{}", reason(corrupt));
    assert!(reason(gap).contains("00004"), "{}", reason(gap));
    let written = files(&d.join("motion_feats"));
    assert_eq!(written.len(), 3);
    for id in [corrupt, gap] {
        assert!(!written.contains_key(&format!("video_clips_hand__{}.npy", id.replace('/', "__"))));
    }
    assert!(written.contains_key(&format!("video_clips_hand__{}.npy", bad_label.replace('/', "__"))));
}

#[test]
fn the_loader_reads_the_prepared_split_back_close_to_the_true_homographies() {
    let d = scratch("loadback");
    let truth = world(&d, "192x108");
    assert!(prepare(&d, &[]).status().unwrap().success());
    let clips = madiff_data::load(Format::Synth, &d, Split::Train, &LoadOptions::default()).unwrap();
    assert_eq!(clips.len(), 5);
    let (w, h) = (192.0, 108.0);
    let corners = [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h], [w / 2.0, h / 2.0]];
    let mut worst = Vec::new();
    for c in &clips {
        let hs = c.homographies.as_ref().expect("the loader finds the prepared motion file");
        assert_eq!(hs.len(), c.n_valid());
        assert!(hs.iter().flatten().flatten().all(|v| v.is_finite()));
        assert_eq!(hs[0], madiff_linalg::homography::IDENTITY);
        let name = format!("video_clips_hand__{}.npy", c.id.replace('/', "__"));
        let path = d.join("true.npy");
        std::fs::write(&path, &truth[&name]).unwrap();
        let true_h = madiff_data::features::read_homographies(&path).unwrap();
        let mut err: f64 = 0.0;
        for (e, t) in hs.iter().zip(&true_h) {
            for p in corners {
                let (a, b) = (
                    madiff_linalg::homography::apply(e, p).unwrap(),
                    madiff_linalg::homography::apply(t, p).unwrap(),
                );
                err = err.max((a[0] - b[0]).abs().max((a[1] - b[1]).abs()));
            }
        }
        worst.push(err);
    }
    worst.sort_by(f64::total_cmp);
    // The median clip stays within 2 % of the frame width at every frame of the chain.
    assert!(worst[2] < 0.02 * w, "worst corner error per clip (px): {worst:?}");
}

#[test]
fn ek100_writes_the_homography_cache_the_loader_reads() {
    let d = scratch("ek100");
    let fixture = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../madiff-data/tests/fixtures/ek100"));
    let root = d.join("ek100");
    copy_tree(fixture, &root);
    let cache = root.join("data/homos_train/P01/homo/P01_01/frame_0000000406.npy");
    assert!(cache.is_file(), "the fixture has the cache file this test re-creates");
    std::fs::remove_dir_all(root.join("data/homos_train")).unwrap();
    // Raw frames for every frame the train clips use, taken from a synthetic world.
    let synth = d.join("synth");
    world(&synth, "192x108");
    let m = madiff_data::adapters::read_manifest(&synth.join("synth_manifest.json")).unwrap();
    let source = synth.join("video_clips_hand").join(&m.clips[0].id);
    let clips = madiff_data::load(Format::Ek100, &root, Split::Train, &LoadOptions::default()).unwrap();
    let frames = root.join("data/raw_images/EPIC-KITCHENS/P01/rgb_frames/P01_01");
    std::fs::create_dir_all(&frames).unwrap();
    let mut ids: Vec<u32> = clips.iter().flat_map(|c| c.frame_ids.clone()).collect();
    ids.sort();
    ids.dedup();
    for (k, id) in ids.iter().enumerate() {
        std::fs::copy(source.join(format!("{:05}.jpg", k % 12)), frames.join(format!("frame_{id:010}.jpg")))
            .unwrap();
    }

    let out = madiff()
        .args(["prepare", "--format", "ek100", "--split", "train", "--homographies", "--quiet", "--root"])
        .arg(&root)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(cache.is_file(), "{}", String::from_utf8_lossy(&out.stdout));
    let stack = madiff_data::features::read_homographies(&cache).unwrap();
    assert_eq!(stack.len(), 10);
    assert_eq!(stack[0], madiff_linalg::homography::IDENTITY);
    let again = madiff_data::load(Format::Ek100, &root, Split::Train, &LoadOptions::default()).unwrap();
    assert_eq!(again.len(), clips.len());
}

#[test]
fn bad_shards_and_unsupported_formats_are_clear_errors() {
    let d = scratch("bad");
    let cases: [(&[&str], &str); 11] = [
        (&["--features", "glip"], "mobilenet_v2, handfeat"),
        (&["--features", "mobilenet_v2", "--tap", "stride8"], "stride32 or stride16"),
        // Options of another source or stage are refused, not dropped.
        (
            &["--features", "handfeat", "--tap", "stride16"],
            "--tap is read with --features mobilenet_v2 only (here --features handfeat)",
        ),
        (&["--tap", "stride16"], "--tap is read with --features mobilenet_v2 only (here no --features)"),
        (
            &["--weights", "w.pth"],
            "--weights is read with --features mobilenet_v2 or handfeat only (here no --features)",
        ),
        (
            &["--features", "onnx", "--weights", "w.pth"],
            "--weights is read with --features mobilenet_v2 or handfeat only (here --features onnx)",
        ),
        (&["--models", "hands-models"], "--models is the hand tracker's, read with --hands only"),
        (&["--shard", "2/2"], "0-based"),
        (&["--shard", "0/0"], "at least 1"),
        (&["--shard", "one/two"], "I/N"),
        (&["--shard-count", "0"], "--shard-count"),
    ];
    for (args, needle) in cases {
        let out = prepare(&d, args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle) && !err.contains("panicked"), "{args:?}: {err}");
    }
    let out = prepare(&d, &[]).env("JOB_COMPLETION_INDEX", "1").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--shard-count") && err.contains("MADIFF_SHARD_COUNT"), "{err}");

    let out = madiff()
        .args(["prepare", "--format", "egtea", "--split", "test", "--homographies", "--root"])
        .arg(&d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("EGTEA"), "{err}");
    let out = madiff()
        .args(["prepare", "--format", "ek100", "--split", "test", "--features", "mobilenet_v2", "--root"])
        .arg(&d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("read no per-frame features"), "{err}");
    let out = madiff()
        .args(["prepare", "--format", "synth", "--split", "train", "--root"])
        .arg(&d)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--homographies"));
}

/// Needs the hand tracker's models (`.assets/hands/`).
#[test]
#[ignore]
fn hands_are_tracked_into_hands_files_and_mask_the_homographies() {
    let d = scratch("hands");
    world(&d, "192x108");
    let out = prepare(&d, &["--hands"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let hands = files(&d.join("hands"));
    assert_eq!(hands.len(), 5);
    for (name, bytes) in &hands {
        let f: madiff_vision::hands::HandsFile = serde_json::from_slice(bytes).unwrap();
        assert_eq!(f.frames.len(), 12, "{name}");
        assert_eq!(f.frame_size, [192, 108]);
        assert!(f.source.starts_with("video_clips_hand/"), "{}", f.source);
    }
    assert_eq!(files(&d.join("motion_feats")).len(), 5);
    // A second run finds both outputs of every clip.
    let s = summary(&prepare(&d, &["--hands"]).output().unwrap());
    assert_eq!(s["skipped"], 5);
}

/// Needs ffmpeg (`.assets/ffmpeg/`, `$MADIFF_FFMPEG` or on PATH) to make the fixture's video.
#[test]
#[ignore]
fn h2o_writes_per_video_motion_files_the_loader_re_anchors() {
    let d = scratch("h2o");
    let fixture = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../madiff-data/tests/fixtures/h2o"));
    let root = d.join("h2o");
    copy_tree(fixture, &root);
    std::fs::remove_dir_all(root.join("motion_feats")).unwrap();
    // One synthetic clip long enough for the test windows (frames 0…263) as the sample's video.
    let synth = d.join("synth");
    let out = madiff()
        .args([
            "synth",
            "--clips",
            "1",
            "--size",
            "128x72",
            "--frames",
            "270",
            "--split-mix",
            "0,0,1,0",
            "--out",
        ])
        .arg(&synth)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m = madiff_data::adapters::read_manifest(&synth.join("synth_manifest.json")).unwrap();
    let frames = synth.join("video_clips_hand").join(&m.clips[0].id);
    std::fs::create_dir_all(root.join("video")).unwrap();
    let ffmpeg = madiff_geometry::frames::find_ffmpeg().expect("ffmpeg");
    let status = Command::new(ffmpeg)
        .args(["-y", "-loglevel", "error", "-framerate", "30", "-i"])
        .arg(frames.join("%05d.jpg"))
        .args(["-c:v", "mpeg4", "-q:v", "2"])
        .arg(root.join("video/sub1_h1_0.mp4"))
        .status()
        .unwrap();
    assert!(status.success());

    let out = madiff()
        .args(["prepare", "--format", "h2o", "--split", "test", "--homographies", "--quiet", "--root"])
        .arg(&root)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&out)["written"], 1, "one job per video, not per window");
    let stack =
        madiff_data::features::read_homographies(&root.join("motion_feats/video__sub1_h1_0.npy")).unwrap();
    assert_eq!(stack.len(), 270);
    assert_eq!(stack[0], madiff_linalg::homography::IDENTITY);
    let clips = madiff_data::load(Format::H2o, &root, Split::Test, &LoadOptions::default()).unwrap();
    assert_eq!(clips.len(), 4);
    for c in &clips {
        let hs = c.homographies.as_ref().expect("the loader finds the prepared motion file");
        assert_eq!(hs.len(), c.n_valid());
        let off: f64 = hs[0]
            .iter()
            .flatten()
            .zip(madiff_linalg::homography::IDENTITY.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(off < 1e-9, "{}: not re-anchored to the window start: {:?}", c.id, hs[0]);
        assert!(hs.iter().flatten().flatten().all(|v| v.is_finite()));
    }
}

/// Every frame's map of a frozen `source` (`channels` per map, `extra` arguments to `prepare`)
/// lands in `glip_feats/` in the official naming, a rerun skips it, and a run with
/// `features.source = "npy"` trains on it. Returns the world.
fn features_are_written_where_the_npy_source_reads_them(
    source: &str,
    channels: usize,
    extra: &[&std::ffi::OsStr],
) -> PathBuf {
    let d = scratch(&format!("features-{source}"));
    world(&d, "96x54");
    let features = |split: &str| {
        madiff()
            .args([
                "prepare",
                "--format",
                "synth",
                "--features",
                source,
                "--quiet",
                "--split",
                split,
                "--root",
            ])
            .arg(&d)
            .args(extra)
            .output()
            .unwrap()
    };
    for split in ["train", "val"] {
        let out = features(split);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let feats = files(&d.join("glip_feats"));
    assert!(!feats.is_empty());
    for (name, bytes) in &feats {
        let head = String::from_utf8_lossy(&bytes[..128]);
        let shape = format!("'shape': (12, {channels}, 7, 12)");
        assert!(head.contains(&shape) && head.contains("<f4"), "{name}: {head}");
    }
    let again = features("train");
    assert_eq!(summary(&again)["written"], 0);
    let cfg = d.join("npy.toml");
    std::fs::write(
        &cfg,
        format!("preset = \"small\"\n[model]\nhidden = 16\nn_layers = 1\nvisual_channels = {channels}\nloc_mid = 8\npost_h1 = 16\npost_h2 = 8\n[features]\nsource = \"npy\"\n[optim]\nbatch_size = 4\nepochs = 1\n[run]\nmax_len = 12\n"),
    )
    .unwrap();
    let out = madiff()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--data")
        .arg(&d)
        .arg("--out")
        .arg(d.join("run"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(d.join("run/last.safetensors").exists());
    d
}

/// Needs torchvision's MobileNetV2 weights (`.assets/mobilenet/`).
#[test]
#[ignore]
fn mobilenet_features_are_written_where_the_npy_source_reads_them() {
    features_are_written_where_the_npy_source_reads_them("mobilenet_v2", 1280, &[]);
}

/// Needs MediaPipe's palm model (`.assets/hands/`).
#[test]
#[ignore]
fn palm_features_are_written_where_the_npy_source_reads_them() {
    features_are_written_where_the_npy_source_reads_them("handfeat", 256, &[]);
}

/// An experiment file on the committed ONNX fixture (`scripts/make_onnx_fixture.py`: image +
/// text, read at an intermediate node, 8 channels) at 96×56, in `dir`.
fn onnx_experiment(dir: &Path) -> PathBuf {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../madiff-vision/tests/fixtures");
    let section = format!(
        "source = \"onnx\"\ninput_size = [96, 56]\n[features.onnx]\nmodel = \"{}\"\nmean = [0.5, 0.5, 0.5]\nstd = [0.25, 0.25, 0.25]\ntap_node = \"fuse/\"\nchannels = 8\n[features.onnx.text]\ntokenizer = \"{}\"\nprompt = \"hand, which is cutting\"",
        fixtures.join("prompted.onnx").display(),
        fixtures.join("prompted_tokenizer.json").display()
    );
    let cfg = dir.join("onnx.toml");
    std::fs::write(
        &cfg,
        common::CONFIG.replace("source = \"backbone\"\ninput_size = [24, 14]\nblocks = 1", &section),
    )
    .unwrap();
    cfg
}

/// `--features onnx --config E` writes the maps of E's `[features.onnx]` model at
/// `features.input_size`, equal to those the training source computes for the same frames.
#[test]
#[ignore = "needs scripts/setup-assets.sh (ONNX Runtime)"]
fn onnx_features_are_the_training_sources_maps() {
    let conf = scratch("onnx-config");
    let cfg = onnx_experiment(&conf);
    let d = features_are_written_where_the_npy_source_reads_them(
        "onnx",
        8,
        &["--config".as_ref(), cfg.as_os_str()],
    );
    // The training source on the same clips: the last observed frame's map.
    let exp = madiff_experiment::Experiment::new(
        &madiff_experiment::TrainConfig::load(&cfg).unwrap(),
        &candle_core::Device::Cpu,
        false,
    )
    .unwrap();
    let clips = madiff_data::load(Format::Synth, &d, Split::Train, &LoadOptions::default()).unwrap();
    assert!(!clips.is_empty());
    let mut items = madiff_experiment::prepare::prepare_clips(&clips, &exp.prepare_options()).unwrap();
    exp.features.precompute(&mut items).unwrap();
    for (clip, p) in clips.iter().zip(&items) {
        let fr = clip.features.as_ref().expect("the loader finds the prepared maps");
        let arr = madiff_data::npy::read(&fr.path).unwrap();
        assert_eq!(arr.shape, [12, 8, 7, 12], "{}", fr.path.display());
        let row = fr.frames.start + p.n_obs - 1;
        let written = &arr.to_f32()[row * 8 * 84..(row + 1) * 8 * 84];
        assert!(written.iter().any(|v| *v != written[0]), "{}: a constant map", clip.id);
        let trained = p.visual.as_ref().expect("precomputed");
        assert_eq!(written, trained.as_slice(), "{}: row {row}", clip.id);
    }
}

/// `--features onnx` without `--config`, with an experiment of another source, with a missing
/// model or tokenizer, or with an unknown key is an error naming the file and the field.
#[test]
fn onnx_features_need_an_onnx_experiment() {
    let d = scratch("onnx-errors");
    let cfg = onnx_experiment(&d);
    let text = std::fs::read_to_string(&cfg).unwrap();
    let attempt = |extra: &[&std::ffi::OsStr]| {
        let out = madiff()
            .args([
                "prepare",
                "--format",
                "synth",
                "--split",
                "train",
                "--features",
                "onnx",
                "--quiet",
                "--root",
            ])
            .arg(&d)
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let with = |name: &str, body: String| {
        let p = d.join(name);
        std::fs::write(&p, body).unwrap();
        let e = attempt(&["--config".as_ref(), p.as_os_str()]);
        assert!(e.contains(&p.display().to_string()), "{e}");
        e
    };
    let e = attempt(&[]);
    assert!(e.contains("--features onnx needs --config"), "{e}");
    let e = with("backbone.toml", common::CONFIG.to_string());
    assert!(e.contains("features.source") && e.contains("\"backbone\""), "{e}");
    let e = with("no_model.toml", text.replace("prompted.onnx", "absent.onnx"));
    assert!(e.contains("absent.onnx") && e.contains("features.onnx.model"), "{e}");
    let e = with("no_tokenizer.toml", text.replace("prompted_tokenizer.json", "absent.json"));
    assert!(e.contains("absent.json") && e.contains("features.onnx.text.tokenizer"), "{e}");
    let e = with("unknown.toml", text.replace("channels = 8\n", "channels = 8\ncolour = 1\n"));
    assert!(e.contains("colour"), "{e}");
    let e = with(
        "glimpse.toml",
        text.replace("input_size = [96, 56]\n", "input_size = [96, 56]\nglimpse = 0.5\n"),
    );
    assert!(e.contains("features.glimpse"), "{e}");
    let out = madiff()
        .args(["prepare", "--format", "synth", "--split", "train", "--homographies", "--quiet", "--root"])
        .arg(&d)
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("--config is read with --features onnx only"), "{e}");
}
