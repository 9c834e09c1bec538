//! The plausibility gates of `madiff_geometry::gates` against the true pair homographies of the
//! synthetic world: how many right estimates they reject, how many wrong ones they stop, and
//! what the written chains look like with and without them (identity or interpolated fill).
//!
//! The fast test checks a few clips of both worlds; the ignored ones print the table of
//! `docs/geometry.md`:
//! `cargo test --release -p madiff-synth --test egomotion_gates -- --ignored --nocapture`
//! (`MADIFF_GATES_CLIPS` sets the clip count, 60 by default).

use madiff_geometry::gates::{fill_pairs, guard_chain, shape_of, Fill, PairGates, Support};
use madiff_geometry::homography::{invert, mean_corner_error, mul, Homography};
use madiff_geometry::{
    chain_to_canvas, clip_homographies, estimate_pair, frame_features, CanvasChoice, GreyImage, PairParams,
};
use madiff_synth::{generate, SynthConfig};

/// An estimate within this mean corner distance (px) of the true pair homography is right.
const RIGHT_PX: f64 = 4.0;

/// One pair: the raw RANSAC model (gates off), whether the default gates accept it, the truth.
struct PairCase {
    raw: Option<Homography>,
    support: Support,
    truth: Homography,
}

struct ClipCase {
    pairs: Vec<PairCase>,
    truth: Vec<Homography>,
    size: (usize, usize),
}

fn cases(cfg: &SynthConfig) -> (Vec<ClipCase>, f64) {
    let clips = generate(cfg).unwrap();
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    // `MADIFF_GATES_DOWNSCALE=2` detects on half-size frames (the demo's setting).
    let downscale = std::env::var("MADIFF_GATES_DOWNSCALE").ok().and_then(|v| v.parse().ok()).unwrap_or(1.0);
    let raw_params = PairParams { gates: PairGates::off(), downscale, ..PairParams::default() };
    let mut keypoints = Vec::new();
    let out = clips
        .iter()
        .map(|clip| {
            let grey: Vec<GreyImage> =
                clip.frames.iter().map(|f| GreyImage::from_rgb8(w, h, f.as_raw()).unwrap()).collect();
            let feats: Vec<_> = grey.iter().map(|g| frame_features(g, &raw_params, &[])).collect();
            keypoints.extend(feats.iter().map(|f| f.len() as f64));
            let pairs = (1..feats.len())
                .map(|k| {
                    let r = estimate_pair(&feats[k - 1], &feats[k], &raw_params);
                    let t = &clip.homographies;
                    PairCase {
                        raw: r.ok.then_some(r.h),
                        support: Support { inliers: r.inliers, matches: r.matches, spread: r.inlier_spread },
                        truth: mul(&invert(&t[k - 1]).unwrap(), &t[k]),
                    }
                })
                .collect();
            ClipCase { pairs, truth: clip.homographies.clone(), size: (w, h) }
        })
        .collect();
    let mean_kp = keypoints.iter().sum::<f64>() / keypoints.len().max(1) as f64;
    (out, mean_kp)
}

/// A chain matrix that is no usable frame → canvas map: not finite, orientation-flipping, or
/// sending part of the frame to or past the horizon.
fn degenerate(m: &Homography, size: (usize, usize)) -> bool {
    madiff_geometry::gates::degenerate(m, size.0, size.1) || invert(m).is_none()
}

#[derive(Default, Debug)]
struct Table {
    pairs: usize,
    no_model: usize,
    right: usize,
    wrong: usize,
    rejected_right: usize,
    rejected_wrong: usize,
    /// Per fill (gates off, identity, interpolate): degenerate chains, pairs the chain guard
    /// replaced, median and p90 of the mean corner error of every frame → canvas matrix against
    /// the truth.
    chains: Vec<(String, usize, usize, f64, f64)>,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(((v.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN)
}

fn table(clips: &[ClipCase], gates: &PairGates) -> Table {
    let mut t = Table::default();
    // `MADIFF_GATES_DUMP=FILE` writes one CSV row per estimated pair (for choosing limits).
    let mut dump = std::env::var_os("MADIFF_GATES_DUMP").map(|_| {
        String::from("clip,frame,inliers,matches,spread,det,perspective,corner_shift,convex,error_px\n")
    });
    for (ci, c) in clips.iter().enumerate() {
        for (k, p) in c.pairs.iter().enumerate() {
            if let (Some(d), Some(h)) = (dump.as_mut(), p.raw) {
                let s = shape_of(&h, c.size.0 as f64, c.size.1 as f64).unwrap();
                let e = mean_corner_error(&h, &p.truth, c.size.0 as f64, c.size.1 as f64);
                d.push_str(&format!(
                    "{ci},{},{},{},{},{},{},{},{},{e}\n",
                    k + 1,
                    p.support.inliers,
                    p.support.matches,
                    p.support.spread,
                    s.det,
                    s.perspective,
                    s.corner_shift,
                    s.convex
                ));
            }
            t.pairs += 1;
            let Some(h) = p.raw else {
                t.no_model += 1;
                continue;
            };
            let right = mean_corner_error(&h, &p.truth, c.size.0 as f64, c.size.1 as f64) <= RIGHT_PX;
            let rejected = gates.check(&h, &p.support, c.size.0, c.size.1).is_some();
            match (right, rejected) {
                (true, false) => t.right += 1,
                (false, false) => t.wrong += 1,
                (true, true) => t.rejected_right += 1,
                (false, true) => t.rejected_wrong += 1,
            }
        }
    }
    for (name, fill, gated) in [
        ("no gates", Fill::Identity, false),
        ("identity", Fill::Identity, true),
        ("interpolate", Fill::Interpolate, true),
    ] {
        let (mut bad, mut errs, mut guarded) = (0, Vec::new(), 0);
        for c in clips {
            let raw: Vec<Homography> =
                c.pairs.iter().map(|p| p.raw.unwrap_or(madiff_geometry::IDENTITY)).collect();
            let ok: Vec<bool> = c
                .pairs
                .iter()
                .map(|p| {
                    p.raw.is_some_and(|h| !gated || gates.check(&h, &p.support, c.size.0, c.size.1).is_none())
                })
                .collect();
            let (mut filled, _) = fill_pairs(&raw, &ok, fill, gates, c.size);
            if gated {
                guarded += guard_chain(&mut filled, c.size).len();
            }
            let chain = chain_to_canvas(&filled, CanvasChoice::First);
            bad += usize::from(chain.iter().any(|m| degenerate(m, c.size)));
            errs.extend(
                chain
                    .iter()
                    .zip(&c.truth)
                    .skip(1)
                    .map(|(e, t)| mean_corner_error(e, t, c.size.0 as f64, c.size.1 as f64).min(1e6)),
            );
        }
        t.chains.push((name.into(), bad, guarded, percentile(&mut errs, 0.5), percentile(&mut errs, 0.9)));
    }
    if let (Some(d), Some(path)) = (dump, std::env::var_os("MADIFF_GATES_DUMP")) {
        std::fs::write(path, d).unwrap();
    }
    t
}

fn print(name: &str, cfg: &SynthConfig, kp: f64, t: &Table) {
    eprintln!(
        "{name}: {} clips x {} frames at {}x{}, {kp:.0} keypoints per frame; {} pairs: {} without a model, \
         {} right accepted, {} wrong accepted, {} right rejected, {} wrong rejected (right = within {RIGHT_PX} px)",
        cfg.clips, cfg.frames, cfg.width, cfg.height, t.pairs, t.no_model, t.right, t.wrong, t.rejected_right,
        t.rejected_wrong
    );
    for (fill, bad, guarded, med, p90) in &t.chains {
        eprintln!(
            "  chains, {fill}: {bad} degenerate, {guarded} pairs dropped by the chain guard; \
             corner error median {med:.2} px, p90 {p90:.2} px"
        );
    }
}

fn clip_count() -> usize {
    std::env::var("MADIFF_GATES_CLIPS").ok().and_then(|v| v.parse().ok()).unwrap_or(60)
}

#[test]
fn gated_clip_estimates_equal_the_gates_applied_to_raw_estimates() {
    // What clip_homographies writes is the raw estimate where the gates accept it, the fill
    // elsewhere: checked on a few low-texture clips, where the gates do reject.
    for fill in [Fill::Identity, Fill::Interpolate] {
        let cfg = SynthConfig { clips: 3, seed: 5, frames: 10, low_texture: true, ..Default::default() };
        let (cases, _) = cases(&cfg);
        let frames = generate(&cfg).unwrap();
        let params = PairParams { fill, ..PairParams::default() };
        let mut rejections = 0;
        for (clip, case) in frames.iter().zip(&cases) {
            let grey: Vec<GreyImage> =
                clip.frames.iter().map(|f| GreyImage::from_rgb8(320, 180, f.as_raw()).unwrap()).collect();
            let (stack, reports) = clip_homographies(&grey, CanvasChoice::First, &params);
            let raw: Vec<Homography> =
                case.pairs.iter().map(|p| p.raw.unwrap_or(madiff_geometry::IDENTITY)).collect();
            let ok: Vec<bool> = case
                .pairs
                .iter()
                .map(|p| p.raw.is_some_and(|h| params.gates.check(&h, &p.support, 320, 180).is_none()))
                .collect();
            rejections += reports.iter().filter(|r| r.rejected()).count();
            let (mut filled, _) = fill_pairs(&raw, &ok, fill, &params.gates, (320, 180));
            guard_chain(&mut filled, (320, 180));
            assert_eq!(stack, chain_to_canvas(&filled, CanvasChoice::First));
            assert!(!stack.iter().any(|m| degenerate(m, (320, 180))), "a degenerate chain was written");
        }
        eprintln!("{fill:?}: {rejections} rejected pairs");
    }
}

#[test]
fn the_gates_stop_wrong_estimates_of_the_low_texture_world() {
    let cfg = SynthConfig { clips: 4, seed: 3, frames: 12, low_texture: true, ..Default::default() };
    let (cases, kp) = cases(&cfg);
    let t = table(&cases, &PairGates::default());
    print("low texture", &cfg, kp, &t);
    assert!(kp < 150.0, "the low-texture world has {kp:.0} keypoints per frame");
    // With the gates, no chain is degenerate.
    assert_eq!((t.chains[1].1, t.chains[2].1), (0, 0), "{t:?}");
}

#[test]
#[ignore = "long: the table of docs/geometry.md (run with --release --nocapture)"]
fn gates_table_low_texture_world() {
    let cfg = SynthConfig { clips: clip_count(), seed: 7, low_texture: true, ..Default::default() };
    let (cases, kp) = cases(&cfg);
    let t = table(&cases, &PairGates::default());
    print("low texture, default gates", &cfg, kp, &t);
    assert_eq!((t.chains[1].1, t.chains[2].1), (0, 0), "degenerate chains written: {t:?}");
    // A tighter corner bound for a slow camera at 30 fps.
    std::env::remove_var("MADIFF_GATES_DUMP");
    let tight = PairGates { max_corner_shift: 0.05, ..PairGates::default() };
    let t = table(&cases, &tight);
    print("low texture, --max-corner-shift 0.05", &cfg, kp, &t);
}

#[test]
#[ignore = "long: the table of docs/geometry.md (run with --release --nocapture)"]
fn gates_table_default_world() {
    let frames = std::env::var("MADIFF_GATES_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(40);
    let cfg = SynthConfig { clips: clip_count(), seed: 7, frames, ..Default::default() };
    let (cases, kp) = cases(&cfg);
    let t = table(&cases, &PairGates::default());
    print("default", &cfg, kp, &t);
    assert_eq!(t.chains[1].1, 0, "degenerate chains written: {t:?}");
}
