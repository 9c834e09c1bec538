//! `configs/official.toml` and `configs/official-h64.toml` are the release's recipe: the
//! official preset's network, losses and sampler, and the settings the release's training and
//! test loops use (docs/official-parity.md).

use madiff_experiment::config::{FeatureKind, LrSchedule, Method, MotionUnits, Origin, Preset};
use madiff_experiment::TrainConfig;
use madiff_model::diffusion::{SampleOptions, SamplerKind};
use madiff_model::losses::LossWeights;
use madiff_model::ModelConfig;
use std::path::Path;

fn load(name: &str) -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs").join(name);
    TrainConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Everything but the network sizes.
fn assert_official_recipe(cfg: &TrainConfig) {
    assert_eq!((cfg.method, cfg.preset), (Method::Madiff, Preset::Official));
    assert_eq!(cfg.losses, LossWeights::official());
    assert_eq!(cfg.features.source, FeatureKind::Npy);
    assert_eq!(cfg.model.visual_channels, 256);
    let o = &cfg.optim;
    // AdamW at a constant 1e-4 (the release never steps its cosine schedule), batch 64,
    // 800 epochs, decay 0.01 but none on the denoiser, no EMA.
    assert_eq!((o.lr, o.schedule, o.warmup_steps), (1e-4, LrSchedule::Constant, 0));
    assert_eq!((o.batch_size, o.epochs, o.weight_decay, o.ema_decay), (64, 800, 0.01, 0.0));
    assert!(!cfg.augment.enabled());
    // Skipped-step DDPM at t = 999, 666, 333, 0, the learned noise, one sample per clip.
    let s = cfg.sample_options((960, 540));
    assert_eq!(s, SampleOptions::official());
    assert_eq!((s.kind, s.gap, s.temperature), (SamplerKind::Ddpm, 333, 1.0));
    assert_eq!((cfg.sampling.samples, cfg.sampling.train_on_grid), (1, false));
    let r = &cfg.run;
    assert_eq!((r.max_len, r.motion_units, r.origin), (40, MotionUnits::Pixels, Origin::CanvasCentre));
    assert!(!r.hold_future_motion_in_training);
}

#[test]
fn official_toml_is_the_release_recipe_at_the_official_sizes() {
    let cfg = load("official.toml");
    assert_official_recipe(&cfg);
    assert_eq!(cfg.model, ModelConfig::official());
}

#[test]
fn official_h64_toml_is_the_same_recipe_at_a_reduced_width() {
    let cfg = load("official-h64.toml");
    assert_official_recipe(&cfg);
    let reduced = ModelConfig {
        hidden: 64,
        n_layers: 2,
        loc_mid: 32,
        post_h1: 64,
        post_h2: 32,
        ..ModelConfig::official()
    };
    assert_eq!(cfg.model, reduced);
    // Everything else of the two files agrees.
    let mut full = load("official.toml");
    full.model = reduced;
    assert_eq!(full, cfg);
}
