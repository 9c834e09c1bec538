//! `madiff demo`: the embedded default, end to end (see `madiff_demo`).

use clap::Args;
use madiff_demo::{run as run_demo, DemoOptions};
use std::path::PathBuf;
use std::process::ExitCode;

/// `madiff demo` arguments.
#[derive(Args)]
pub struct DemoArgs {
    /// Output folder (report.md, report.json, figures, runs/, data-*/).
    #[arg(long, default_value = "madiff-demo")]
    out: PathBuf,
    /// Seed of the training world and of the first training run (the test world uses seed + 1,
    /// the other training runs seed + 1, seed + 2, …).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Training seeds: every method trains and is scored once per seed, and the report gives
    /// mean ± std over them.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=100))]
    seeds: u64,
    /// The synthetic world: egocentric (look-alike candidates, gaze-led head motion, hands
    /// entering and occluded, two hands, varied speeds, retargeting) or classic (one marked
    /// target on a table).
    #[arg(long, default_value = "egocentric", value_parser = ["egocentric", "classic"])]
    world: String,
    /// Clips of the training world.
    #[arg(long, default_value_t = 400)]
    train_clips: usize,
    /// Clips of the held-out world.
    #[arg(long, default_value_t = 320)]
    test_clips: usize,
    /// Epochs per method (default: configs/demo/base.toml's).
    #[arg(long)]
    epochs: Option<usize>,
    /// Only these methods (comma-separated names from the report; default: madiff,
    /// v1_no_egomotion, seq2seq); CVH always runs.
    #[arg(long, value_delimiter = ',', value_parser = clap::builder::PossibleValuesParser::new(madiff_demo::methods::known_methods()))]
    methods: Vec<String>,
    /// Every method: trajectory-only, the other ablations (v2-v4) and denoisers (MLP,
    /// Transformer) too.
    #[arg(long, conflicts_with = "methods")]
    all_methods: bool,
    /// Also train a MADiff variant of your own, NAME=FILE: configs/demo/base.toml with FILE's
    /// TOML on top (e.g. `[model]` or `[losses]` keys), reported as NAME; repeatable.
    #[arg(long = "variant", value_name = "NAME=FILE")]
    variants: Vec<String>,
    /// Use the synthetic world's true homographies instead of estimating them.
    #[arg(long)]
    true_homographies: bool,
    /// Samples per clip at evaluation.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Detect keypoints on frames shrunk by this factor (faster, slightly less accurate).
    #[arg(long, default_value_t = 2.0)]
    homography_downscale: f64,
    /// Frames per clip.
    #[arg(long, default_value_t = 24)]
    frames: usize,
    /// Frame size WxH.
    #[arg(long, default_value = "320x180")]
    size: String,
    /// A folder of photos used as extra table textures: a richer world than the embedded
    /// default (e.g. `.assets/skimage` from scripts/setup-assets.sh), with other scores.
    #[arg(long)]
    photos: Option<PathBuf>,
    /// Where the models train and sample: cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Runs the demo and prints the report's method table as JSON.
pub fn run(a: DemoArgs) -> anyhow::Result<ExitCode> {
    let o = DemoOptions {
        out: a.out.clone(),
        seed: a.seed,
        seeds: a.seeds as usize,
        world: madiff_synth::WorldPreset::parse(&a.world)?,
        all_methods: a.all_methods,
        train_clips: a.train_clips,
        test_clips: a.test_clips,
        epochs: a.epochs,
        methods: a.methods,
        variants: a
            .variants
            .iter()
            .map(|v| madiff_demo::methods::Variant::parse(v))
            .collect::<Result<_, _>>()?,
        samples: a.samples,
        true_homographies: a.true_homographies,
        frames: a.frames,
        homography_downscale: a.homography_downscale,
        size: madiff_synth::parse_size(&a.size)?,
        photos: a.photos,
        device: madiff_model::parse_device(&a.device)?,
        ..DemoOptions::default()
    };
    let (report, _) = run_demo(&o)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    eprintln!("report written to {}", a.out.join("report.md").display());
    Ok(ExitCode::SUCCESS)
}
