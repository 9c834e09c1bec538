//! Development probe: `cargo run -p madiff-geometry --example graf -- A B [H.xml]` prints the pair
//! homography (B's pixels into A), support, timings and, with a ground-truth OpenCV XML matrix
//! mapping A into B, the mean corner error.
use madiff_geometry::{homography, *};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (ia, ib) = if std::env::var("REV").is_ok() { (2, 1) } else { (1, 2) };
    let a = GreyImage::load(args[ia].as_ref()).unwrap();
    let b = GreyImage::load(args[ib].as_ref()).unwrap();
    let mut p = PairParams::default();
    if let Ok(v) = std::env::var("UPSAMPLE") { p.sift.upsample = v == "1"; }
    if let Ok(v) = std::env::var("DOWNSCALE") { p.downscale = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("REFINE") {
        p.ransac.refine_thresholds = v.split(',').filter(|s| !s.is_empty()).map(|s| s.parse().unwrap()).collect();
    }
    if let Ok(v) = std::env::var("SIGEXP") { p.sigma_exponent = v.parse().unwrap(); }
    if let Ok(v) = std::env::var("ROBUST") { p.ransac.robust_scale = v.parse().unwrap(); }
    let reps: usize = std::env::var("REPEAT").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    let mut best = f64::MAX;
    for _ in 1..reps {
        let t = Instant::now();
        let _ = rayon::join(|| frame_features(&a, &p, &[]), || frame_features(&b, &p, &[]));
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    let t0 = Instant::now();
    let (fa, fb) = rayon::join(|| frame_features(&a, &p, &[]), || frame_features(&b, &p, &[]));
    let t1 = Instant::now();
    if reps > 1 { println!("min detect {:.1} ms over {reps}", best.min((t1 - t0).as_secs_f64() * 1e3)); }
    let r = estimate_pair(&fa, &fb, &p);
    let t2 = Instant::now();
    println!("kp {} {} matches {} inliers {} ok {} detect {:.1} ms pair {:.1} ms", fa.len(), fb.len(), r.matches, r.inliers, r.ok,
        (t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3);
    if let Some(x) = args.get(3) {
        let s = std::fs::read_to_string(x).unwrap();
        let d = &s[s.find("<data>").unwrap() + 6..s.find("</data>").unwrap()];
        let v: Vec<f64> = d.split_whitespace().map(|t| t.parse().unwrap()).collect();
        let gt = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
        // r.h maps B into A; the ground truth maps A into B: compare on A's corners.
        let est = if std::env::var("REV").is_ok() { r.h } else { homography::invert(&r.h).unwrap() };
        if std::env::var("DIAG").is_ok() {
            let gti = homography::invert(&gt).unwrap();
            let m = match_features(&fb, &fa, 0.7, false);
            let mut e: Vec<(f64, f64)> = m.iter().map(|mm| {
                let s = [fb.keypoints[mm.query].x as f64, fb.keypoints[mm.query].y as f64];
                let d = [fa.keypoints[mm.train].x as f64, fa.keypoints[mm.train].y as f64];
                let g = homography::apply(&gti, s).unwrap();
                let q = homography::apply(&r.h, s).unwrap();
                (((g[0]-d[0]).powi(2)+(g[1]-d[1]).powi(2)).sqrt(), ((q[0]-d[0]).powi(2)+(q[1]-d[1]).powi(2)).sqrt())
            }).collect();
            for t in [1.0f64, 1.5, 2.0, 4.0] {
                let c = |k: usize| e.iter().map(|x| if k == 0 { x.0 } else { x.1 }).map(|v| (v * v).min(t * t)).sum::<f64>();
                println!("msac t={t}: gt {:.1} est {:.1}", c(0), c(1));
            }
            e.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
            for t in [0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 8.0] {
                println!("gt<{t}: {}  est<{t}: {}", e.iter().filter(|x| x.0 < t).count(), e.iter().filter(|x| x.1 < t).count());
            }
            // Mean signed residual under GT of the GT inliers < 2 px (a systematic offset shows here).
            let (mut sx, mut sy, mut c) = (0.0, 0.0, 0);
            for mm in &m {
                let s = [fb.keypoints[mm.query].x as f64, fb.keypoints[mm.query].y as f64];
                let d = [fa.keypoints[mm.train].x as f64, fa.keypoints[mm.train].y as f64];
                let g = homography::apply(&gti, s).unwrap();
                if ((g[0]-d[0]).powi(2)+(g[1]-d[1]).powi(2)).sqrt() < 2.0 { sx += d[0]-g[0]; sy += d[1]-g[1]; c += 1; }
            }
            let mut by: std::collections::BTreeMap<i32, (f64, usize, usize)> = Default::default();
            for mm in &m {
                let s = [fb.keypoints[mm.query].x as f64, fb.keypoints[mm.query].y as f64];
                let d = [fa.keypoints[mm.train].x as f64, fa.keypoints[mm.train].y as f64];
                let g = homography::apply(&gti, s).unwrap();
                let e = ((g[0]-d[0]).powi(2)+(g[1]-d[1]).powi(2)).sqrt();
                let o = fa.keypoints[mm.train].octave;
                let ent = by.entry(o).or_default();
                if e < 4.0 { ent.0 += e; ent.1 += 1; } else { ent.2 += 1; }
            }
            for (o, (s, c, out)) in by { println!("octave {o}: mean gt err of <4px {:.2} ({c}), outliers {out}", s / c.max(1) as f64); }
            println!("mean offset of gt inliers: {:.3} {:.3} ({c})", sx / c as f64, sy / c as f64);
        }
        println!("corner error {:.3} px", homography::mean_corner_error(&est, &gt, a.width() as f64, a.height() as f64));
    }
}
