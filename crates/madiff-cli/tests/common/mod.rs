//! What the CLI's integration tests share: the binary, scratch folders, a tiny world and a tiny
//! trained run, and the assets of the setup script.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn madiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_madiff"))
}

pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("madiff-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `madiff train --config CFG --data DATA --out RUN`.
pub fn train(cfg: &Path, data: &Path, run_dir: &Path) -> Command {
    let mut c = madiff();
    c.arg("train").arg("--config").arg(cfg).arg("--data").arg(data).arg("--out").arg(run_dir);
    c
}

pub fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{:?} failed: {}", cmd, String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

pub const CONFIG: &str = r#"
preset = "small"
seed = 2
[model]
hidden = 16
n_layers = 1
visual_channels = 12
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

pub fn world(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    run(madiff()
        .args(["synth", "--clips", "24", "--seed", "5", "--size", "96x54", "--frames", "12", "--out"])
        .arg(&data));
    data
}

/// A tiny trained run for the video tests (returns the run folder).
pub fn tiny_run(dir: &Path, config: &str) -> PathBuf {
    let data = world(dir);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, config).unwrap();
    let run_dir = dir.join("run");
    run(&mut train(&cfg, &data, &run_dir));
    run_dir
}

/// Writes `checkpoint` (a run with `features.source = "none"`) as a run on precomputed maps
/// (`"npy"`) at `out`, with the same weights: the checkpoint embeds its configuration as JSON, and
/// the source is swapped in place.
pub fn as_npy_run(checkpoint: &Path, out: &Path) {
    let bytes = std::fs::read(checkpoint).unwrap();
    let needle = br#"\"source\":\"none\""#;
    let at = bytes.windows(needle.len()).position(|w| w == needle).expect("the checkpoint embeds its config");
    let mut patched = bytes;
    patched[at..at + needle.len()].copy_from_slice(br#"\"source\":\"npy\" "#);
    std::fs::write(out, patched).unwrap();
}

pub fn asset(rel: &str) -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../.assets")).join(rel);
    assert!(p.exists(), "{} missing: run scripts/setup-assets.sh", p.display());
    p
}

/// Frames of a textured scene panning one pixel per frame, as PNGs (a stream for `madiff serve`).
pub fn panning(n: usize, (w, h): (u32, u32)) -> madiff_serve::client::EncodedVideo {
    let mut state = 12345u32;
    let scene = image::RgbImage::from_fn(w + n as u32, h, |x, y| {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        let v = ((x / 3 + y / 3) % 2) as u8 * 120 + (state >> 25) as u8;
        image::Rgb([v, v / 2 + 40, 255 - v])
    });
    let frames = (0..n)
        .map(|i| {
            let f = image::imageops::crop_imm(&scene, i as u32, 0, w, h).to_image();
            madiff_serve::client::encode_image(&f, madiff_serve::client::Encoding::Png).unwrap()
        })
        .collect();
    madiff_serve::client::EncodedVideo { size: (w, h), frames, maps: Vec::new() }
}
