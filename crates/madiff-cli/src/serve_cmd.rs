//! `madiff serve` (the streaming service) and `madiff client` (its reference client and load test).

use anyhow::Context;
use clap::builder::TypedValueParser;
use clap::Args;
use madiff_serve::client::{encode_video, Encoding, ServiceClient};
use madiff_serve::limits::{parse_fps, parse_rate, parse_seconds, parse_seconds_or_zero};
use madiff_serve::protocol::{CanvasMode, ClientHand, ServerMessage, StreamOptions};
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
    /// Device of the network, its feature source and the hand tracker (ONNX Runtime's CUDA
    /// provider; the GPU build of onnxruntime): cpu, cuda or cuda:N. Decoding, the egomotion
    /// (SIFT and the homographies) and the keyframe image stay on the CPU.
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
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    max_streams: usize,
    /// Pixels of one frame (width × height).
    #[arg(long, default_value_t = 1920 * 1080, value_parser = clap::value_parser!(u64).range(1..))]
    max_frame_pixels: u64,
    /// Bytes of one WebSocket message or request body.
    #[arg(long, default_value_t = 8 << 20, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    max_message_bytes: usize,
    /// Frames per second one stream may send.
    #[arg(long, default_value_t = 60.0, value_parser = parse_rate)]
    stream_fps: f64,
    /// HTTP requests per second over the whole service.
    #[arg(long, default_value_t = 500.0, value_parser = parse_rate)]
    global_rps: f64,
    /// Samples one forecast may ask for.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    max_samples: usize,
    /// Frames waiting per stream before the oldest is dropped.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    queue_depth: usize,
    /// Seconds a created stream may wait for its WebSocket, and seconds a connected client may
    /// send nothing (no frame, no control message) before its stream ends (reason `idle`).
    #[arg(long, default_value_t = 60.0, value_parser = parse_seconds)]
    idle_timeout: f64,
    /// Seconds between two WebSocket pings to a connected client.
    #[arg(long, default_value_t = 15.0, value_parser = parse_seconds)]
    ping_interval: f64,
    /// Seconds a client has to answer a ping before its stream ends (reason `pong timeout`).
    #[arg(long, default_value_t = 10.0, value_parser = parse_seconds)]
    pong_timeout: f64,
    /// Seconds one message to a client may take to be sent before its stream ends (reason
    /// `send timeout`: a client that stops reading).
    #[arg(long, default_value_t = 10.0, value_parser = parse_seconds)]
    send_timeout: f64,
    /// `POST /v1/predict` requests waiting or running at once; beyond, 503 with Retry-After.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    predict_queue: usize,
    /// Detect the egomotion keypoints on frames shrunk by this factor (1: native).
    #[arg(long, default_value_t = 1.0)]
    egomotion_downscale: f64,
    /// Start SIFT's scale space on the frame upsampled 2× (OpenCV's `firstOctave = -1`), as
    /// `madiff predict --video` does. Off by default here: the first octave then holds the
    /// frame itself, about 3× faster at 456×256 (docs/serve.md gives the accuracy it costs).
    #[arg(long)]
    egomotion_upsample: bool,
    /// Most hands followed at once per stream, and given by a client in one frame.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    max_hands: usize,
    /// While a hand is followed and fewer than --max-hands, the palm detector looks for more
    /// hands on one frame in this many (1: every frame, as `madiff predict --video`). With no
    /// hand followed it runs on every frame.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
    palm_every: usize,
    /// Fast inference: the denoiser's products in bf16 on AMX tiles (f32 sums) and its scans in
    /// fused arithmetic. Forecasts about 2.5× faster on a CPU with AMX, with relative errors of
    /// about 1e-3 in those products. Refused elsewhere.
    #[arg(long)]
    bf16: bool,
    /// Seconds given to open streams and requests in flight to finish on SIGTERM or Ctrl-C (a
    /// second signal stops at once).
    #[arg(long, default_value_t = 30.0, value_parser = parse_seconds_or_zero)]
    grace: f64,
}

/// Runs `madiff serve` until SIGTERM or Ctrl-C.
pub fn serve(a: ServeArgs) -> anyhow::Result<ExitCode> {
    let device = madiff_model::parse_device(&a.device)?;
    let provider = madiff_vision::Provider::parse(&a.device)?;
    let file = madiff_experiment::runs::resolve_checkpoint(&a.checkpoint)?;
    let (mut exp, _) = madiff_experiment::Experiment::load(&file, &device, false)
        .with_context(|| format!("loading {}", file.display()))?;
    if a.bf16 {
        anyhow::ensure!(
            device.is_cpu() && madiff_model::ops::bf16_available(),
            "--bf16 needs a CPU with AMX (amx-bf16, amx-tile) and Linux's permission for its tiles"
        );
        exp.precision = madiff_model::diffusion::Precision::Bf16;
    }
    if exp.cfg.features.source == madiff_experiment::config::FeatureKind::Npy {
        eprintln!(
            "madiff serve: {} reads precomputed maps (features.source \"npy\"): every frame must carry its [{}, 7, 12] map (`madiff client --maps`)",
            file.display(),
            exp.cfg.model.visual_channels
        );
    }
    anyhow::ensure!(
        a.egomotion_downscale >= 1.0 && a.egomotion_downscale.is_finite(),
        "--egomotion-downscale must be at least 1"
    );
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
        ping_interval_s: a.ping_interval,
        pong_timeout_s: a.pong_timeout,
        send_timeout_s: a.send_timeout,
        predict_queue: a.predict_queue,
        max_hands: a.max_hands,
        ..Default::default()
    };
    let trackers = madiff_serve::trackers::Trackers::new(
        a.models.clone(),
        provider,
        madiff_vision::hands::TrackerConfig {
            max_hands: a.max_hands,
            search_every: a.palm_every,
            ..Default::default()
        },
        workers,
    );
    // Every tracker is loaded now, so that no stream's first frame waits for one. Without the
    // models the service still serves clients that give their hands.
    match trackers.preload() {
        Ok(n) => eprintln!(
            "madiff serve: hand tracker: {n} sessions in {}, shared by every stream",
            where_(provider)
        ),
        Err(e) => eprintln!("madiff serve: hand tracker not available ({e}): frames must give their hands"),
    }
    eprintln!(
        "madiff serve: device {} for the network, its feature source and the hand tracker; the CPU for decoding, the egomotion (SIFT, homographies) and the keyframe image",
        a.device
    );
    let scratch = std::env::temp_dir().join(format!("madiff-serve-{}", std::process::id()));
    let cfg = madiff_serve::ServeConfig {
        shared: madiff_serve::Shared { exp, pair, trackers },
        checkpoint: file.clone(),
        limits,
        workers,
        worker_threads: per_core(a.worker_threads),
        scratch: scratch.clone(),
    };
    let service = madiff_serve::Service::new(cfg).map_err(anyhow::Error::msg)?;
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(&a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        let addr = listener.local_addr()?;
        let signals = madiff_serve::signals();
        eprintln!("madiff serve: {} on http://{addr} (live page at /, {workers} workers)", file.display());
        madiff_serve::serve(service, listener, signals, Duration::from_secs_f64(a.grace))
            .await
            .context("serving")
    });
    // Requests cut off at the deadline are not waited for.
    rt.shutdown_timeout(Duration::from_millis(200));
    let _ = std::fs::remove_dir_all(&scratch);
    match result? {
        madiff_serve::Stopped::Drained => eprintln!("madiff serve: stopped"),
        madiff_serve::Stopped::Deadline => {
            eprintln!(
                "madiff serve: stopped at the end of the grace period ({} s), cutting off what was in flight",
                a.grace
            )
        }
        madiff_serve::Stopped::Forced => {
            eprintln!("madiff serve: stopped at once on a second signal");
            return Ok(ExitCode::from(1));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Where ONNX models run, in words.
fn where_(p: madiff_vision::Provider) -> String {
    match p {
        madiff_vision::Provider::Cpu => "cpu".into(),
        madiff_vision::Provider::Cuda(n) => format!("cuda:{n}"),
    }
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
    /// Frames sent per second (0: as fast as the connection takes them; else 0.001 or more).
    #[arg(long, default_value_t = 8.0, value_parser = parse_fps)]
    fps: f64,
    /// Resize frames to this width before sending.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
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
    /// Send each frame's hands from this file (what `madiff hands` writes, a frame per video
    /// frame) in place of the service's tracker.
    #[arg(long)]
    hands: Option<PathBuf>,
    /// Concurrent streams of the same frames (more than one: a load test).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..).map(|v| v as usize))]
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
            madiff_files::write_atomic(out, json.as_bytes())?;
        }
        println!("{json}");
        return Ok(if report.frames_accounted { ExitCode::SUCCESS } else { ExitCode::from(1) });
    }
    let given = match &a.hands {
        Some(path) => Some(client_hands(path, video.frames.len())?),
        None => None,
    };
    let hands_of = |i: usize| given.as_ref().map(|g| g[i].clone()).unwrap_or_default();
    let hands: Option<&(dyn Fn(usize) -> Vec<ClientHand> + Sync)> =
        if given.is_some() { Some(&hands_of) } else { None };
    let mut lines = String::new();
    let client = ServiceClient::new(&a.server);
    let report = rt.block_on(client.stream(&opts, &video, a.fps, hands, &mut |m| {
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
        madiff_files::write_atomic(out, lines.as_bytes())?;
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

/// Every frame's hands from a `madiff hands` file, as a client gives them (`frames` frames; the
/// file must cover them).
fn client_hands(path: &std::path::Path, frames: usize) -> anyhow::Result<Vec<Vec<ClientHand>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let file: madiff_vision::hands::HandsFile = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a hands file (madiff hands)", path.display()))?;
    anyhow::ensure!(
        file.frames.len() >= frames,
        "{}: frames: {} frames of hands for {frames} video frames",
        path.display(),
        file.frames.len()
    );
    Ok(file.frames[..frames]
        .iter()
        .map(|f| {
            f.hands
                .iter()
                .map(|h| ClientHand {
                    id: h.id,
                    position: h.box_centre,
                    side: Some(match h.handedness {
                        madiff_vision::hands::Side::Left => "left".into(),
                        madiff_vision::hands::Side::Right => "right".into(),
                    }),
                    bbox: Some(h.bbox),
                })
                .collect()
        })
        .collect())
}
