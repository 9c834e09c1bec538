//! `madiff train --init CHECKPOINT`: a new run from a checkpoint's weights, and the checkpoints
//! it refuses.

mod common;

use common::*;
use std::path::Path;

/// The official fixture of madiff-model (H = 32, 8 GLIP channels).
const OFFICIAL: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../madiff-model/tests/fixtures/madiff_small.pth.tar");

fn first_loss(run_dir: &Path) -> f64 {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap();
    let m: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    m["loss"].as_f64().unwrap()
}

fn failure(cmd: &mut std::process::Command) -> String {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "{cmd:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn train_init_starts_from_a_checkpoint_and_refuses_another_architecture() {
    let dir = scratch("init");
    let data = world(&dir);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let source = dir.join("source");
    run(&mut train(&cfg, &data, &source));
    let ck = source.join("last.safetensors");

    // Another seed, one epoch: from the checkpoint's weights, then from the seeded draw.
    let other = dir.join("other.toml");
    std::fs::write(&other, CONFIG.replace("seed = 2", "seed = 9").replace("epochs = 2", "epochs = 1"))
        .unwrap();
    let (a, b, c, seeded) = (dir.join("a"), dir.join("b"), dir.join("c"), dir.join("seeded"));
    run(train(&other, &data, &a).arg("--init").arg(&ck));
    run(&mut train(&other, &data, &seeded));
    assert_ne!(first_loss(&a), first_loss(&seeded), "--init did not change the initial weights");
    // A run folder means its checkpoint: best.safetensors, else last.safetensors.
    let best = source.join("best.safetensors");
    run(train(&other, &data, &b).arg("--init").arg(&source));
    run(train(&other, &data, &c).arg("--init").arg(if best.exists() { &best } else { &ck }));
    assert_eq!(first_loss(&b), first_loss(&c), "the run folder and its checkpoint start differently");

    // Another width: refused before anything is written, naming the file and the tensor.
    let wide = dir.join("wide.toml");
    std::fs::write(&wide, CONFIG.replace("hidden = 16", "hidden = 24")).unwrap();
    let refused = dir.join("refused");
    let e = failure(train(&wide, &data, &refused).arg("--init").arg(&ck));
    assert!(e.contains("last.safetensors") && e.contains("shape") && e.contains("_encoder."), "{e}");
    assert!(!refused.exists(), "a refused --init wrote {}", refused.display());
    // An official checkpoint of other sizes is read as one, and refused the same way.
    let e = failure(train(&cfg, &data, &refused).arg("--init").arg(OFFICIAL));
    assert!(e.contains("madiff_small.pth.tar") && e.contains("shape"), "{e}");
    // --init starts a run; --resume continues one.
    let e = failure(train(&cfg, &data, &source).args(["--resume", "--init"]).arg(&ck));
    assert!(e.contains("--init") && e.contains("--resume"), "{e}");
}
