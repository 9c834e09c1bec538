//! `Experiment::init_from`: a new run that starts from a checkpoint's weights (madiff's own or an
//! official `.pth.tar`) instead of the seeded initialisation, and the checkpoints it refuses.

use candle_core::Device;
use madiff_data::{Canvas, Clip};
use madiff_experiment::{Experiment, TrainConfig};
use madiff_train::trainer::{train, TrainOptions};
use std::path::Path;

const TINY: &str = r#"
preset = "small"
seed = 3
[model]
hidden = 16
n_layers = 1
visual_channels = 4
loc_mid = 8
post_h1 = 16
post_h2 = 8
[features]
source = "none"
[optim]
lr = 3e-3
batch_size = 8
epochs = 2
[run]
max_len = 12
checkpoint_every = 1
validate_every = 0
"#;

/// The official fixture of madiff-model: `ModelConfig::small()` with 8 GLIP channels.
const OFFICIAL: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../madiff-model/tests/fixtures/madiff_small.pth.tar");

fn cfg(extra: &str) -> TrainConfig {
    TrainConfig::from_toml_layers(&[TINY, extra], Path::new("tiny.toml")).unwrap()
}

fn weights(exp: &Experiment) -> Vec<(String, Vec<f32>)> {
    exp.store
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

fn clips(n: usize) -> Vec<Clip> {
    (0..n)
        .map(|i| {
            let len = 10 + i % 3;
            let a = 0.2 + 0.6 * (i as f32 / n as f32);
            let points: Vec<[f32; 2]> = (0..len)
                .map(|k| [a + 0.02 * k as f32, 0.9 - 0.05 * k as f32 + 0.001 * (k * k) as f32])
                .collect();
            Clip {
                id: format!("s/r/c{i}"),
                hand: None,
                frame_size: (320, 180),
                point_valid: vec![true; len],
                n_obs: len * 3 / 5,
                frame_ids: (0..len as u32).collect(),
                canvas: Canvas::Local,
                homographies: None,
                features: None,
                frames: None,
                affordance: vec![[a, 0.3]],
                verb: None,
                points,
            }
        })
        .collect()
}

fn train_one_epoch(exp: &mut Experiment, dir: &Path) {
    let opts = exp.prepare_options();
    let tr = madiff_experiment::prepare::prepare_clips(&clips(16), &opts).unwrap();
    let o = TrainOptions { stop_after: Some(1), frame_size: (320, 180), ..Default::default() };
    train(exp, &tr, &[], dir, &o).unwrap();
}

#[test]
fn init_replaces_the_seeded_weights_by_the_checkpoints() {
    let d = tempfile::tempdir().unwrap();
    let source = Experiment::new(&cfg(""), &Device::Cpu, true).unwrap();
    let file = d.path().join("source.safetensors");
    source.save(&file, &Default::default()).unwrap();
    // Another seed: another initial draw, which --init replaces bit for bit.
    let other = cfg("seed = 11");
    let seeded = Experiment::new(&other, &Device::Cpu, true).unwrap();
    assert_ne!(weights(&seeded), weights(&source));
    let mut inited = Experiment::new(&other, &Device::Cpu, true).unwrap();
    inited.init_from(&file).unwrap();
    assert_eq!(weights(&inited), weights(&source));
    // Its first epoch is the epoch of the checkpoint's weights under this run's seeds: the same
    // as an experiment of this configuration holding those weights by loading the checkpoint.
    let (mut loaded, _) = Experiment::load(&file, &Device::Cpu, true).unwrap();
    loaded.cfg = other.clone();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    train_one_epoch(&mut inited, &a);
    train_one_epoch(&mut loaded, &b);
    let first = |p: &Path| madiff_train::trainer::read_metrics(&p.join("metrics.jsonl")).unwrap()[0].loss;
    assert_eq!(first(&a), first(&b));
    assert_eq!(weights(&inited), weights(&loaded));
    assert_ne!(weights(&inited), weights(&source));
}

#[test]
fn init_reads_an_official_checkpoint() {
    let path = Path::new(OFFICIAL);
    let exp = Experiment::new(
        &cfg(
            "[model]\nhidden = 32\nn_layers = 2\nvisual_channels = 8\nloc_mid = 16\npost_h1 = 16\npost_h2 = 8",
        ),
        &Device::Cpu,
        true,
    )
    .unwrap();
    exp.init_from(path).unwrap();
    let official: Vec<(String, Vec<f32>)> = madiff_model::checkpoint::read_official(path)
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect();
    assert_eq!(weights(&exp), official);
}

#[test]
fn init_refuses_another_architecture_naming_the_file_and_the_tensor() {
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("h16.safetensors");
    Experiment::new(&cfg(""), &Device::Cpu, true).unwrap().save(&file, &Default::default()).unwrap();
    let check = |extra: &str, path: &Path, tensor: &str| {
        let exp = Experiment::new(&cfg(extra), &Device::Cpu, true).unwrap();
        let before = weights(&exp);
        let e = exp.init_from(path).unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains(tensor), "{extra}: {e}");
        assert_eq!(weights(&exp), before, "{extra}: a refused checkpoint changed the weights");
    };
    // A wider model: the first tensor of another shape.
    check("[model]\nhidden = 24", &file, "shape");
    // A deeper model: the block the checkpoint lacks.
    check("[model]\nn_layers = 2", &file, "model_denoise.mamba_encoder.layers.1.");
    // A shallower one: the checkpoint's block the model does not have.
    let deep = d.path().join("deep.safetensors");
    Experiment::new(&cfg("[model]\nn_layers = 2"), &Device::Cpu, true)
        .unwrap()
        .save(&deep, &Default::default())
        .unwrap();
    check("", &deep, "model_denoise.mamba_encoder.layers.1.");
    // The official fixture (H = 32) into the H = 16 experiment.
    check("", Path::new(OFFICIAL), "shape");
    // Not a checkpoint at all.
    let junk = d.path().join("junk.safetensors");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    check("", &junk, "safetensors");
}
