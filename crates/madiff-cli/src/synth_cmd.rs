//! `madiff synth`: write a synthetic egocentric dataset in the EgoPAT3D-DT layout, with a
//! progress bar and a closing speed line.

use anyhow::Context;
use madiff_synth::{
    parse_size, write_dataset_with_progress, EgoBehaviour, SplitMix, SynthConfig, WorldPreset,
};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Options of `madiff synth`.
#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    /// Output folder (created; existing clip files are overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of clips.
    #[arg(long, default_value_t = 100)]
    pub clips: usize,
    /// Seed of every random choice (same seed, same bytes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frame size WxH.
    #[arg(long, default_value = "320x180")]
    pub size: String,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Frames per clip.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Split weights train,val,test,test_unseen.
    #[arg(long, default_value = "0.7,0.1,0.1,0.1")]
    pub split_mix: String,
    /// A folder of photos used as extra table textures (e.g. `.assets/skimage` from
    /// scripts/setup-assets.sh); without it, procedural textures only.
    #[arg(long)]
    pub photos: Option<PathBuf>,
    /// A low-texture world: plain tables (few keypoints off the objects and hands) and a head
    /// that never turns fast, to test egomotion where SIFT finds little to match.
    #[arg(long)]
    pub low_texture: bool,
    /// World preset: classic (one marked target on a table) or egocentric (look-alike
    /// candidates, gaze-led head turns, glances, walking, hands entering and occluded, two
    /// hands, varied speeds, pauses, target switches; see docs/synth.md).
    /// [default: classic]
    #[arg(long)]
    pub world: Option<String>,
    /// Only these egocentric properties, comma-separated (candidates, gaze, glance, walk,
    /// enter, occluder, two_hands, speed, pause, retarget); implies the egocentric world.
    #[arg(long)]
    pub ego: Option<String>,
}

/// Run `madiff synth`.
pub fn run(args: SynthArgs) -> anyhow::Result<ExitCode> {
    let (width, height) = parse_size(&args.size)?;
    let photo_dir = args.photos.clone();
    if let Some(p) = &args.photos {
        anyhow::ensure!(p.is_dir(), "--photos {}: not a folder", p.display());
    }
    let cfg = SynthConfig {
        clips: args.clips,
        seed: args.seed,
        width,
        height,
        fps: args.fps,
        frames: args.frames,
        split_mix: SplitMix::parse(&args.split_mix)?,
        photo_dir: photo_dir.clone(),
        low_texture: args.low_texture,
        ego: match (args.world.as_deref().map(WorldPreset::parse).transpose()?, &args.ego) {
            (Some(WorldPreset::Classic), Some(_)) => {
                anyhow::bail!("--ego selects egocentric properties: it does not go with --world classic")
            }
            (_, Some(names)) => Some(EgoBehaviour::only(names)?),
            (world, None) => world.unwrap_or_default().behaviour(),
        },
    };
    cfg.validate()?;
    let bar = indicatif::ProgressBar::new(cfg.clips as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("synth {bar:40} {pos}/{len} clips {elapsed} eta {eta}")
            .context("progress bar template")?,
    );
    let t0 = Instant::now();
    let manifest = write_dataset_with_progress(&args.out, &cfg, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    let n = manifest.clips.len();
    eprintln!(
        "madiff synth: {n} clips of {} frames at {width}x{height} in {secs:.1} s ({:.1} clips/s), {} -> {}",
        cfg.frames,
        n as f64 / secs.max(1e-9),
        match &photo_dir {
            Some(p) => format!("photos from {}", p.display()),
            None => "procedural textures only".to_string(),
        },
        args.out.join("synth_manifest.json").display()
    );
    Ok(ExitCode::SUCCESS)
}
