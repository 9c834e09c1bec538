//! `madiff homography`: camera egomotion from images or video (madiff-geometry).
//!
//! * `pair A B --json` prints `{"H": [[…],[…],[…]], "inliers": n, "matches": m, …}`, `H` mapping
//!   B's pixel coordinates into A (as the official motion files do: B = frame k, A = frame k−1).
//! * `clip INPUT --canvas first|last --out motion.npy` writes the (F, 3, 3) float64 stack of
//!   frame → canvas homographies (the layout of the official motion files), atomically.
//! * Every estimate passes plausibility gates (inliers, inlier ratio, determinant, perspective,
//!   corner shift, a convex warped frame; `madiff_geometry::gates`) unless `--no-gates`. A pair
//!   that fails or is rejected is written as `--fill` says (the identity, or the interpolation
//!   of its accepted neighbours), counted in the summary, and the command still exits 0 — the
//!   behaviour of `madiff prepare --homographies` (docs/prepare.md). Exit 1: the input could
//!   not be read or the output not written (nothing is written then).
//! * `--mask-boxes FILE.json` ignores keypoints inside boxes (hands, moving objects, as OCT's
//!   pipeline masks them): `{"a": [[x0,y0,x1,y1],…], "b": […]}` for `pair`, `{"<frame index>": [[…]], …}` or
//!   a list per frame for `clip` (layouts in `madiff_geometry::masks`).

use anyhow::{bail, Context};
use clap::{Subcommand, ValueEnum};
use madiff_data::npy::{self, NdArray};
use madiff_geometry::{
    clip_homographies_stream_masked, estimate_pair, frame_features, frames, load_clip_masks, load_pair_masks,
    CanvasChoice, Fill, FrameMasks, GreyImage, PairCounts, PairFailure, PairGates, PairMasks, PairParams,
};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Which frame the clip's stack maps into.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Canvas {
    /// Frame 0 (EgoPAT3D-DT, H2O-PT, MADiff release).
    First,
    /// The last frame (EK55/EK100/EGTEA protocol).
    Last,
}

/// The stand-in of a failed or rejected pair in a chain.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FillArg {
    /// The identity (no camera motion on that pair).
    Identity,
    /// The interpolation of the nearest accepted pairs before and after.
    Interpolate,
}

/// Options shared by both subcommands (and `madiff prepare`).
#[derive(clap::Args, Clone, Debug)]
pub struct EstimateOpts {
    /// Detect keypoints on frames shrunk by this factor (1 = native; H stays in native pixels).
    #[arg(long, default_value_t = 1.0)]
    downscale: f64,
    /// Do not double the image before detection (faster, fewer small-scale keypoints).
    #[arg(long)]
    no_upsample: bool,
    /// Keep only mutual nearest-neighbour matches.
    #[arg(long)]
    mutual: bool,
    /// RANSAC reprojection threshold in pixels.
    #[arg(long, default_value_t = 4.0)]
    threshold: f64,
    /// RANSAC seed.
    #[arg(long, default_value_t = 0x5eed)]
    seed: u64,
    /// Accept every RANSAC model (no plausibility gate), as the reference pipelines do.
    #[arg(long)]
    no_gates: bool,
    /// Gate: fewest RANSAC inliers of an accepted estimate [default: 12].
    #[arg(long, value_name = "N")]
    min_inliers: Option<usize>,
    /// Gate: lowest inliers / ratio-test matches [default: 0.2].
    #[arg(long, value_name = "R")]
    min_inlier_ratio: Option<f64>,
    /// Gate: smallest area of the inliers' bounding box, as a fraction of the frame
    /// [default: 0.1].
    #[arg(long, value_name = "F")]
    min_inlier_spread: Option<f64>,
    /// Gate: range of the determinant of H's upper-left 2×2 block [default: 0.5,2].
    #[arg(long, value_name = "LO,HI")]
    det_range: Option<String>,
    /// Gate: largest |H[2][0]|·width + |H[2][1]|·height [default: 0.2].
    #[allow(rustdoc::broken_intra_doc_links)] // `H[2][0]` is an index, not a link
    #[arg(long, value_name = "P")]
    max_perspective: Option<f64>,
    /// Gate: largest frame-corner displacement, as a fraction of the frame's longer side
    /// [default: 0.25].
    #[arg(long, value_name = "F")]
    max_corner_shift: Option<f64>,
    /// Stand-in of a failed or rejected pair in a clip's chain.
    #[arg(long, value_enum, default_value = "identity")]
    fill: FillArg,
}

impl EstimateOpts {
    /// The pair parameters these options select (checked).
    pub(crate) fn params(&self) -> anyhow::Result<PairParams> {
        if !(self.downscale.is_finite() && self.downscale >= 1.0) {
            bail!("--downscale must be a number >= 1, got {}", self.downscale);
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            bail!("--threshold must be a positive number of pixels, got {}", self.threshold);
        }
        let mut p = PairParams { downscale: self.downscale, mutual: self.mutual, ..PairParams::default() };
        p.sift.upsample = !self.no_upsample;
        p.ransac.threshold = self.threshold;
        p.ransac.seed = self.seed;
        p.gates = self.gates()?;
        p.fill = match self.fill {
            FillArg::Identity => Fill::Identity,
            FillArg::Interpolate => Fill::Interpolate,
        };
        Ok(p)
    }

    /// The plausibility gates these options select (checked).
    fn gates(&self) -> anyhow::Result<PairGates> {
        let given = self.min_inliers.is_some()
            || self.min_inlier_ratio.is_some()
            || self.min_inlier_spread.is_some()
            || self.det_range.is_some()
            || self.max_perspective.is_some()
            || self.max_corner_shift.is_some();
        if self.no_gates {
            if given {
                bail!("--no-gates turns every gate off: drop the gate options (--min-inliers, --min-inlier-ratio, --min-inlier-spread, --det-range, --max-perspective, --max-corner-shift)");
            }
            return Ok(PairGates::off());
        }
        let mut g = PairGates::default();
        if let Some(n) = self.min_inliers {
            g.min_inliers = n;
        }
        if let Some(r) = self.min_inlier_ratio {
            g.min_inlier_ratio = r;
        }
        if let Some(f) = self.min_inlier_spread {
            g.min_inlier_spread = f;
        }
        if let Some(text) = &self.det_range {
            let bad = || anyhow::anyhow!("--det-range {text:?}: expected LO,HI, e.g. 0.5,2");
            let (lo, hi) = text.split_once(',').ok_or_else(bad)?;
            g.det_range = [lo.trim().parse().map_err(|_| bad())?, hi.trim().parse().map_err(|_| bad())?];
        }
        if let Some(p) = self.max_perspective {
            g.max_perspective = p;
        }
        if let Some(f) = self.max_corner_shift {
            g.max_corner_shift = f;
        }
        g.validate().map_err(|e| anyhow::anyhow!("gate option: {e}"))?;
        Ok(g)
    }
}

/// The `homography` subcommands.
#[derive(Subcommand)]
pub enum HomographyCommand {
    /// Homography mapping image B's pixels into image A.
    Pair {
        /// The earlier frame (the train set; H's target).
        a: PathBuf,
        /// The later frame (the queries; H's source).
        b: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Also report timings (median of --repeat runs, images already decoded): both detections
        /// + estimate, and the online figure (one new frame's keypoints + estimate).
        #[arg(long)]
        timing: bool,
        /// Runs for --timing.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// JSON boxes whose keypoints are ignored: `{"a": [[x0,y0,x1,y1],…], "b": […]}`.
        #[arg(long, value_name = "FILE.json")]
        mask_boxes: Option<PathBuf>,
        #[command(flatten)]
        opts: EstimateOpts,
    },
    /// Frame → canvas homographies of a folder of frames or a video, as an (F,3,3) float64 .npy.
    Clip {
        /// A folder of PNG/JPEG frames (sorted by name) or a video file (decoded by ffmpeg).
        input: PathBuf,
        /// The canvas frame.
        #[arg(long, value_enum, default_value = "first")]
        canvas: Canvas,
        /// Output .npy file.
        #[arg(long)]
        out: PathBuf,
        /// Also write the per-pair report (keypoints, matches, inliers, failures) as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
        /// JSON boxes whose keypoints are ignored, per frame: `{"<frame index>": [[x0,y0,x1,y1],…], …}`
        /// or a list with one list of boxes per frame.
        #[arg(long, value_name = "FILE.json")]
        mask_boxes: Option<PathBuf>,
        #[command(flatten)]
        opts: EstimateOpts,
    },
}

/// Runs a `homography` subcommand.
pub fn run(cmd: HomographyCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        HomographyCommand::Pair { a, b, json, timing, repeat, mask_boxes, opts } => {
            let masks = mask_boxes.as_deref().map(load_pair_masks).transpose()?.unwrap_or_default();
            pair(&a, &b, json, timing, repeat.max(1), &masks, &opts)
        }
        HomographyCommand::Clip { input, canvas, out, report, mask_boxes, opts } => {
            let masks = mask_boxes.as_deref().map(load_clip_masks).transpose()?.unwrap_or_default();
            clip(&input, canvas, &out, report.as_deref(), &masks, &opts)
        }
    }
}

/// CPU time of the whole process (all threads) in milliseconds, from `/proc/self/stat`
/// (utime + stime, clock ticks of 10 ms); `None` where that file is unavailable.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn pair(
    a: &Path,
    b: &Path,
    as_json: bool,
    timing: bool,
    repeat: usize,
    masks: &PairMasks,
    opts: &EstimateOpts,
) -> anyhow::Result<ExitCode> {
    let params = opts.params()?;
    let ia = GreyImage::load(a)?;
    let ib = GreyImage::load(b)?;
    let (mut det_ms, mut est_ms, mut online_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut result = None;
    let mut counts = (0, 0);
    let mut cpu_ms = 0.0;
    for _ in 0..repeat {
        let c0 = process_cpu_ms();
        let t0 = Instant::now();
        let (fa, fb) =
            rayon::join(|| frame_features(&ia, &params, &masks.a), || frame_features(&ib, &params, &masks.b));
        let t1 = Instant::now();
        let r = estimate_pair(&fa, &fb, &params);
        let t2 = Instant::now();
        cpu_ms += process_cpu_ms().zip(c0).map(|(a, b)| a - b).unwrap_or(f64::NAN);
        det_ms.push((t1 - t0).as_secs_f64() * 1e3);
        est_ms.push((t2 - t1).as_secs_f64() * 1e3);
        counts = (fa.len(), fb.len());
        result = Some(r);
        if timing {
            // Online use: only the new frame's keypoints (the previous frame's are kept).
            let t3 = Instant::now();
            let fb2 = frame_features(&ib, &params, &masks.b);
            let _ = estimate_pair(&fa, &fb2, &params);
            online_ms.push(t3.elapsed().as_secs_f64() * 1e3);
        }
    }
    let r = result.expect("repeat >= 1");
    let mut v = json!({
        "H": r.h,
        "inliers": r.inliers,
        "matches": r.matches,
        "ok": r.ok,
        "failure": r.failure,
        "keypoints": [counts.0, counts.1],
    });
    if let Some(h) = r.rejected {
        v["rejected_H"] = json!(h);
    }
    if timing {
        let (d, e) = (median(det_ms), median(est_ms));
        v["detect_ms"] = json!(d);
        v["estimate_ms"] = json!(e);
        v["total_ms"] = json!(d + e);
        v["online_ms"] = json!(median(online_ms));
        // Mean process CPU time (all threads) of one detect-both + estimate run (10 ms ticks).
        v["cpu_ms"] = json!(cpu_ms / repeat as f64);
        v["threads"] = json!(rayon::current_num_threads());
    }
    if as_json {
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!("H (maps {} into {}):", b.display(), a.display());
        for row in r.h {
            println!("  [{:>14.8e} {:>14.8e} {:>14.8e}]", row[0], row[1], row[2]);
        }
        println!("inliers {} of {} matches (keypoints {} / {})", r.inliers, r.matches, counts.0, counts.1);
        match r.failure {
            Some(PairFailure::Rejected(gate)) => {
                println!("estimate rejected by the {gate:?} gate (--no-gates accepts it): H is the identity")
            }
            Some(f) => println!("estimate failed ({f:?}): H is the identity"),
            None => {}
        }
        if timing {
            println!("detect {:.1} ms, estimate {:.1} ms", v["detect_ms"], v["estimate_ms"]);
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn clip(
    input: &Path,
    canvas: Canvas,
    out: &Path,
    report: Option<&Path>,
    masks: &FrameMasks,
    opts: &EstimateOpts,
) -> anyhow::Result<ExitCode> {
    let params = opts.params()?;
    let reader = frames::open(input)?;
    let canvas = match canvas {
        Canvas::First => CanvasChoice::First,
        Canvas::Last => CanvasChoice::Last,
    };
    let t0 = Instant::now();
    let (stack, pairs) = clip_homographies_stream_masked(reader, canvas, &params, masks)
        .with_context(|| format!("{}", input.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    let data: Vec<f64> = stack.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let arr = NdArray::from_f64(vec![stack.len(), 3, 3], data).map_err(anyhow::Error::msg)?;
    npy::write(out, &arr)?;
    let failed: Vec<usize> = pairs.iter().filter(|p| !p.ok && !p.rejected()).map(|p| p.frame).collect();
    let rejected: Vec<usize> = pairs.iter().filter(|p| p.rejected()).map(|p| p.frame).collect();
    let counts = PairCounts::of(&pairs);
    if let Some(path) = report {
        let text =
            serde_json::to_string_pretty(&json!({ "input": input, "counts": counts, "pairs": pairs }))?;
        madiff_files::write_atomic(path, text.as_bytes())?;
    }
    let fill = match params.fill {
        Fill::Identity => "identity",
        Fill::Interpolate => "interpolate",
    };
    let summary = json!({
        "frames": stack.len(),
        "pairs": pairs.len(),
        "failed_pairs": failed,
        "rejected_pairs": rejected,
        "interpolated_pairs": counts.interpolated,
        "fill": fill,
        "out": out,
        "seconds": secs,
    });
    println!("{}", serde_json::to_string(&summary)?);
    if counts.failed + counts.rejected > 0 {
        eprintln!(
            "madiff: {} of {} pairs failed, {} rejected by the gates: {} interpolated from their \
             neighbours, {} written as the identity; the stack is complete (exit status 0)",
            counts.failed,
            counts.pairs,
            counts.rejected,
            counts.interpolated,
            counts.failed + counts.rejected - counts.interpolated,
        );
    }
    if stack.len() == 1 {
        eprintln!("madiff: warning: {} has one frame: the stack is the identity", input.display());
    }
    if let Some((&last, _)) = masks.iter().next_back().filter(|(&k, _)| k >= stack.len()) {
        eprintln!(
            "madiff: warning: --mask-boxes names frame {last}, but {} has {} frames",
            input.display(),
            stack.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}
