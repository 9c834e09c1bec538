//! `madiff serve` (the streaming service) and `madiff client` (its reference client and load test).

use anyhow::Context;
use clap::Args;
use madiff_serve::client::{encode_video, Encoding, ServiceClient};
use madiff_serve::protocol::{CanvasMode, ServerMessage, StreamOptions};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// `madiff serve` options.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Run folder or checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: String,
    /// Folder of the hand models (default: installed by scripts/setup-assets.sh).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Device of the network: cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Frames processed at once over all streams (0: one per core).
    #[arg(long, default_value_t = 0)]
    workers: usize,
    /// Threads of each worker's own pool for the parallel kernels of its frame (SIFT, the
    /// network), so that workers never wait on one another's kernels (0: one per core).
    #[arg(long, default_value_t = 0)]
    worker_threads: usize,
    /// Streams open at once.
    #[arg(long, default_value_t = 64)]
    max_streams: usize,
    /// Pixels of one frame (width × height).
    #[arg(long, default_value_t = 1920 * 1080)]
    max_frame_pixels: u64,
    /// Bytes of one WebSocket message or request body.
    #[arg(long, default_value_t = 8 << 20)]
    max_message_bytes: usize,
    /// Frames per second one stream may send.
    #[arg(long, default_value_t = 60.0)]
    stream_fps: f64,
    /// HTTP requests per second over the whole service.
    #[arg(long, default_value_t = 500.0)]
    global_rps: f64,
    /// Samples one forecast may ask for.
    #[arg(long, default_value_t = 64)]
    max_samples: usize,
    /// Frames waiting per stream before the oldest is dropped.
    #[arg(long, default_value_t = 2)]
    queue_depth: usize,
    /// Seconds a created stream may wait for its WebSocket.
    #[arg(long, default_value_t = 60.0)]
    idle_timeout: f64,
    /// Detect the egomotion keypoints on frames shrunk by this factor (1: native).
    #[arg(long, default_value_t = 1.0)]
    egomotion_downscale: f64,
    /// Start SIFT's scale space on the frame upsampled 2× (OpenCV's `firstOctave = -1`), as
    /// `madiff predict --video` does. Off by default here: the first octave then holds the
    /// frame itself, about 3× faster at 456×256 (docs/serve.md gives the accuracy it costs).
    #[arg(long)]
    egomotion_upsample: bool,
    /// Most hands followed at once per stream.
    #[arg(long, default_value_t = 2)]
    max_hands: usize,
    /// While a hand is followed and fewer than --max-hands, the palm detector looks for more
    /// hands on one frame in this many (1: every frame, as `madiff predict --video`). With no
    /// hand followed it runs on every frame.
    #[arg(long, default_value_t = 4)]
    palm_every: usize,
    /// Fast inference: the denoiser's products in bf16 on AMX tiles (f32 sums) and its scans in
    /// fused arithmetic. Forecasts about 2.5× faster on a CPU with AMX, with relative errors of
    /// about 1e-3 in those products. Refused elsewhere.
    #[arg(long)]
    bf16: bool,
    /// Seconds given to open streams to finish on SIGTERM.
    #[arg(long, default_value_t = 30.0)]
    grace: f64,
}

/// Runs `madiff serve` until SIGTERM or Ctrl-C.
pub fn serve(a: ServeArgs) -> anyhow::Result<ExitCode> {
    let device = madiff_model::parse_device(&a.device)?;
    let file = madiff_train::commands::resolve_checkpoint(&a.checkpoint)?;
    let (mut exp, _) = madiff_train::Experiment::load(&file, &device, false)
        .with_context(|| format!("loading {}", file.display()))?;
    if a.bf16 {
        anyhow::ensure!(
            device.is_cpu() && madiff_model::ops::bf16_available(),
            "--bf16 needs a CPU with AMX (amx-bf16, amx-tile) and Linux's permission for its tiles"
        );
        exp.precision = madiff_model::diffusion::Precision::Bf16;
    }
    if exp.cfg.features.source == madiff_train::config::FeatureKind::Npy {
        eprintln!(
            "madiff serve: {} reads precomputed maps (features.source \"npy\"): every frame must carry its [{}, 7, 12] map (`madiff client --maps`)",
            file.display(),
            exp.cfg.model.glip_channels
        );
    }
    anyhow::ensure!(
        a.egomotion_downscale >= 1.0 && a.egomotion_downscale.is_finite(),
        "--egomotion-downscale must be at least 1"
    );
    anyhow::ensure!(a.palm_every >= 1, "--palm-every must be at least 1");
    let pair = madiff_geometry::PairParams {
        downscale: a.egomotion_downscale,
        sift: madiff_geometry::SiftParams { upsample: a.egomotion_upsample, ..Default::default() },
        ..Default::default()
    };
    // 0 in a thread count: one per core.
    let per_core = |n: usize| if n == 0 { rayon::current_num_threads().max(1) } else { n };
    let workers = per_core(a.workers);
    let limits = madiff_serve::Limits {
        max_streams: a.max_streams,
        max_frame_pixels: a.max_frame_pixels,
        max_message_bytes: a.max_message_bytes,
        stream_fps: a.stream_fps,
        global_rps: a.global_rps,
        queue_depth: a.queue_depth,
        max_samples: a.max_samples,
        idle_timeout_s: a.idle_timeout,
        ..Default::default()
    };
    let scratch = std::env::temp_dir().join(format!("madiff-serve-{}", std::process::id()));
    let cfg = madiff_serve::ServeConfig {
        shared: madiff_serve::Shared {
            exp,
            models: a.models.clone(),
            pair,
            tracker: madiff_vision::hands::TrackerConfig {
                max_hands: a.max_hands.max(1),
                search_every: a.palm_every,
                ..Default::default()
            },
        },
        checkpoint: file.clone(),
        limits,
        workers,
        worker_threads: per_core(a.worker_threads),
        scratch: scratch.clone(),
    };
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(&a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        let addr = listener.local_addr()?;
        eprintln!("madiff serve: {} on http://{addr} (live page at /, {workers} workers)", file.display());
        let service = madiff_serve::Service::new(cfg);
        madiff_serve::serve(
            service,
            listener,
            madiff_serve::termination(),
            Duration::from_secs_f64(a.grace.max(0.0)),
        )
        .await
        .context("serving")?;
        anyhow::Ok(())
    });
    let _ = std::fs::remove_dir_all(&scratch);
    result?;
    eprintln!("madiff serve: stopped");
    Ok(ExitCode::SUCCESS)
}

/// `madiff client` options.
#[derive(Args, Debug)]
pub struct ClientArgs {
    /// The service (`http://host:port`).
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    server: String,
    /// Video file, folder of frames or image.
    video: PathBuf,
    /// Samples per forecast.
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// A keyframe every this many frames.
    #[arg(long, default_value_t = 4)]
    every: usize,
    /// Frames between two waypoints.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Sampling seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frames sent per second (0: as fast as the connection takes them).
    #[arg(long, default_value_t = 8.0)]
    fps: f64,
    /// Resize frames to this width before sending.
    #[arg(long)]
    width: Option<u32>,
    /// Send lossless PNG instead of JPEG.
    #[arg(long)]
    png: bool,
    /// Send at most this many frames.
    #[arg(long)]
    max_frames: Option<usize>,
    /// Send each frame's feature map from this (F, C, 7, 12) float `.npy` file (a row per frame),
    /// for a run on precomputed maps (`features.source = "npy"`).
    #[arg(long)]
    maps: Option<PathBuf>,
    /// Concurrent streams of the same frames (more than one: a load test).
    #[arg(long, default_value_t = 1)]
    streams: usize,
    /// Print (and with --out write) the load report instead of the answers, whatever --streams.
    #[arg(long)]
    load: bool,
    /// Write every answer (JSON lines) or, for a load test, its report (JSON) here.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `madiff client`.
pub fn client(a: ClientArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(a.streams >= 1, "--streams must be at least 1");
    let encoding = if a.png { Encoding::Png } else { Encoding::Jpeg(85) };
    let mut video = encode_video(&a.video, a.width, encoding, a.max_frames)?;
    if let Some(maps) = &a.maps {
        video = video.with_maps(maps)?;
    }
    let opts = StreamOptions {
        samples: a.samples,
        every: a.every,
        stride: a.stride,
        canvas: CanvasMode::Window,
        seed: a.seed,
        ..Default::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    if a.streams > 1 || a.load {
        let (report, _) =
            rt.block_on(madiff_serve::load::run_load(&a.server, &opts, &video, a.streams, a.fps))?;
        let json = serde_json::to_string_pretty(&report)?;
        if let Some(out) = &a.out {
            madiff_data::write_atomic(out, json.as_bytes())?;
        }
        println!("{json}");
        return Ok(if report.frames_accounted { ExitCode::SUCCESS } else { ExitCode::from(1) });
    }
    let mut lines = String::new();
    let client = ServiceClient::new(&a.server);
    let report = rt.block_on(client.stream(&opts, &video, a.fps, None, &mut |m| {
        let line = serde_json::to_string(m).unwrap_or_default();
        match m {
            ServerMessage::Forecast(f) => {
                let hands: Vec<String> = f
                    .hands
                    .iter()
                    .map(|h| {
                        let end = h.mean.last().copied().unwrap_or_default();
                        format!("hand {} → ({:.0}, {:.0})", h.hand_id, end[0], end[1])
                    })
                    .collect();
                eprintln!(
                    "frame {:>5}: {} [{:.0} ms]",
                    f.frame,
                    if hands.is_empty() { "no forecast".to_string() } else { hands.join(", ") },
                    f.latency.stages.total_ms
                );
            }
            ServerMessage::Error { frame, field, message } => {
                eprintln!("frame {frame:?}: error ({field}): {message}");
            }
            _ => {}
        }
        lines.push_str(&line);
        lines.push('\n');
    }))?;
    if let Some(out) = &a.out {
        madiff_data::write_atomic(out, lines.as_bytes())?;
    }
    let summary = serde_json::json!({
        "stream": report.id,
        "sent": report.sent,
        "processed": report.observed.len(),
        "dropped": report.dropped.len(),
        "forecasts": report.forecasts.len(),
        "errors": report.errors.len(),
        "frames_accounted": madiff_serve::load::frames_accounted(&report),
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}
