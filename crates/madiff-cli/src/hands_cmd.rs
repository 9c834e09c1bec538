//! `madiff hands`: MediaPipe's hand tracker over a video, a folder of frames or one image.

use anyhow::{bail, Context, Result};
use clap::Args;
use madiff_vision::hands::{self, HandRecord, TrackerConfig};
use madiff_vision::Provider;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `madiff hands`.
#[derive(Args)]
pub struct HandsArgs {
    /// A video file, a folder of frames (sorted by name) or one image.
    input: PathBuf,
    /// The JSON file to write (per frame: boxes, centres, 21 landmarks, handedness, scores).
    #[arg(long)]
    out: PathBuf,
    /// Also write the user-folder layout's waypoints (`frame,x,y`, box centres) of one track.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// The track written by --csv (default: the longest).
    #[arg(long)]
    track: Option<u32>,
    /// Also write every frame with its hands drawn, as PNGs into this folder.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Folder holding palm_detection_full.onnx and hand_landmark_full.onnx (default: each as
    /// installed: $MADIFF_PALM_MODEL / $MADIFF_LANDMARK_MODEL, then hands/ of $MADIFF_ASSETS or of
    /// the .assets/ that scripts/setup-assets.sh writes).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Most hands followed at once.
    #[arg(long, default_value_t = 2)]
    max_hands: usize,
    /// Minimum palm detection score.
    #[arg(long, default_value_t = 0.5)]
    min_detection: f32,
    /// Minimum landmark presence to keep a hand.
    #[arg(long, default_value_t = 0.5)]
    min_presence: f32,
    /// Detect palms on every frame (unordered images) instead of tracking.
    #[arg(long)]
    static_images: bool,
    /// cpu, cuda or cuda:N (ONNX Runtime's CUDA provider; needs the onnxruntime-gpu library).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Threads per model run (0: ONNX Runtime's default, one per core). One is fastest for
    /// these small models on 2 cores.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs the tracker and writes its outputs.
pub fn run(args: HandsArgs) -> Result<ExitCode> {
    if args.max_hands == 0 {
        bail!("--max-hands must be at least 1");
    }
    for (name, v) in [("--min-detection", args.min_detection), ("--min-presence", args.min_presence)] {
        if !(0.0..=1.0).contains(&v) {
            bail!("{name} must be in [0, 1], got {v}");
        }
    }
    let provider = Provider::parse(&args.device)?;
    let config = TrackerConfig {
        max_hands: args.max_hands,
        min_detection: args.min_detection,
        min_presence: args.min_presence,
        static_images: args.static_images,
        ..TrackerConfig::default()
    };
    let mut reader = madiff_geometry::frames::open(&args.input)
        .with_context(|| format!("cannot read frames from {}", args.input.display()))?;
    let mut tracker = hands::load_tracker(args.models.as_deref(), provider, args.threads, config)?;
    // Frames are drawn into a sibling folder that replaces --png only once every frame is done.
    let png_partial = args.png.as_ref().map(|d| partial_dir(d));
    if let Some(dir) = &png_partial {
        let _ = std::fs::remove_dir_all(dir);
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let bar = indicatif::ProgressBar::new_spinner();
    if args.quiet {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    } else if let Ok(style) =
        indicatif::ProgressStyle::with_template("hands {spinner} {pos} frames {per_sec} {elapsed}")
    {
        bar.set_style(style);
    }
    let started = Instant::now();
    let input = &args.input;
    let frames = std::iter::from_fn(|| reader.next_rgb())
        .enumerate()
        .map(|(i, f)| f.with_context(|| format!("frame {i} of {}", input.display())));
    let (file, times) =
        hands::track_stream(&mut tracker, frames, input.display().to_string(), |index, frame, records| {
            if let Some(dir) = &png_partial {
                draw(&dir.join(format!("frame_{index:06}.png")), frame, records, index)?;
            }
            bar.inc(1);
            Ok(())
        })?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let json = serde_json::to_vec_pretty(&file)?;
    madiff_files::write_atomic(&args.out, &json)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if let Some(csv) = &args.csv {
        let text = file.waypoints_csv(args.track).with_context(|| match args.track {
            Some(t) => format!("no frame has track {t}; {} not written", csv.display()),
            None => format!("no frame has a hand; {} not written", csv.display()),
        })?;
        madiff_files::write_atomic(csv, text.as_bytes())
            .with_context(|| format!("cannot write {}", csv.display()))?;
    }
    if let (Some(dir), Some(partial)) = (&args.png, &png_partial) {
        if dir.exists() {
            std::fs::remove_dir_all(dir).with_context(|| format!("cannot replace {}", dir.display()))?;
        }
        std::fs::rename(partial, dir)
            .with_context(|| format!("cannot move {} to {}", partial.display(), dir.display()))?;
    }
    let n = file.frames.len();
    let with_hand = file.frames.iter().filter(|f| !f.hands.is_empty()).count();
    let summary = serde_json::json!({
        "frames": n,
        "frames_with_hands": with_hand,
        "tracks": file.tracks().iter().map(|(id, len)| serde_json::json!({"id": id, "frames": len})).collect::<Vec<_>>(),
        "frames_per_second": n as f64 / seconds,
        "tracking_ms_per_frame": times.tracking_ms / n as f64,
        "palm_detector_runs": times.palm_runs,
        "palm_ms_mean": if times.palm_runs > 0 { times.palm_ms / times.palm_runs as f64 } else { 0.0 },
        "landmarks_ms_per_frame": times.landmarks_ms / n as f64,
        "out": args.out,
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}

/// `<dir>.partial`, next to `dir`.
fn partial_dir(dir: &Path) -> PathBuf {
    let mut name = dir.file_name().map(|n| n.to_os_string()).unwrap_or_else(|| "png".into());
    name.push(".partial");
    dir.with_file_name(name)
}

fn draw(path: &Path, mut frame: image::RgbImage, hands: &[HandRecord], index: usize) -> Result<()> {
    let points: Vec<Vec<(f32, f32)>> =
        hands.iter().map(|h| h.landmarks.iter().map(|p| (p[0], p[1])).collect()).collect();
    let drawings: Vec<madiff_viz::HandDrawing<'_>> = hands
        .iter()
        .zip(&points)
        .map(|(h, p)| madiff_viz::HandDrawing {
            id: h.id,
            landmarks: p,
            bbox: h.bbox,
            label: format!("#{} {:?} {:.2}", h.id, h.handedness, h.score).to_lowercase(),
        })
        .collect();
    madiff_viz::draw_hands(path, &mut frame, &drawings, &format!("frame {index}"))?;
    madiff_viz::write_png_atomic(path, &frame)?;
    Ok(())
}
