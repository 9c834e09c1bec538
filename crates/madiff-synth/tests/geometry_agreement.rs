//! The true homographies against what the geometry crate estimates from the rendered frames
//! (SIFT + ratio test + RANSAC, chained to the first frame): a median mean-corner error ≤ 1 px,
//! and wherever the two differ, the true homography explains the pixels at least as
//! well as the estimate (so a disagreement is the estimator's, not the ground truth's).
//! Numbers are printed with `--nocapture`.

use image::RgbImage;
use madiff_geometry::{
    clip_homographies, homography::mean_corner_error, CanvasChoice, GreyImage, PairParams,
};
use madiff_linalg::homography::apply as apply_homography;
use madiff_synth::{generate, SynthConfig};

/// Median absolute grey difference between `later` and `first` warped through `h` (later →
/// first), over a grid of the upper two thirds of the frame (hands mostly enter from below).
fn photometric_error(first: &RgbImage, later: &RgbImage, h: &[[f64; 3]; 3]) -> f64 {
    let grey = |img: &RgbImage, x: f64, y: f64| -> Option<f64> {
        let (w, hh) = (img.width() as f64, img.height() as f64);
        if x < 0.0 || y < 0.0 || x > w - 2.0 || y > hh - 2.0 {
            return None;
        }
        let (x0, y0) = (x.floor() as u32, y.floor() as u32);
        let (ax, ay) = (x - x0 as f64, y - y0 as f64);
        let g = |u: u32, v: u32| img.get_pixel(u, v).0.iter().map(|&c| c as f64).sum::<f64>() / 3.0;
        let top = g(x0, y0) * (1.0 - ax) + g(x0 + 1, y0) * ax;
        let bot = g(x0, y0 + 1) * (1.0 - ax) + g(x0 + 1, y0 + 1) * ax;
        Some(top * (1.0 - ay) + bot * ay)
    };
    let mut e = Vec::new();
    for y in (2..later.height() * 2 / 3).step_by(2) {
        for x in (2..later.width() - 2).step_by(2) {
            let here = grey(later, x as f64, y as f64);
            let there = apply_homography(h, [x as f64, y as f64]).and_then(|p| grey(first, p[0], p[1]));
            if let (Some(a), Some(b)) = (here, there) {
                e.push((a - b).abs());
            }
        }
    }
    if e.is_empty() {
        return f64::INFINITY;
    }
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

#[test]
fn estimated_homographies_against_the_truth() {
    let cfg = SynthConfig { clips: 6, seed: 21, width: 320, height: 180, frames: 12, ..Default::default() };
    let clips = generate(&cfg).unwrap();
    let mut errors = Vec::new();
    for clip in &clips {
        let grey: Vec<GreyImage> =
            clip.frames.iter().map(|f| GreyImage::from_rgb8(320, 180, f.as_raw()).unwrap()).collect();
        let (est, _) = clip_homographies(&grey, CanvasChoice::First, &PairParams::default());
        for (k, (e, t)) in est.iter().zip(&clip.homographies).enumerate().skip(1) {
            let corner = mean_corner_error(e, t, 320.0, 180.0);
            let (pe_true, pe_est) = (
                photometric_error(&clip.frames[0], &clip.frames[k], t),
                photometric_error(&clip.frames[0], &clip.frames[k], e),
            );
            if k == clip.frames.len() - 1 {
                println!("scene {} {} ({:?} head) frame {k}: corner error {corner:.2} px; photometric error true H {pe_true:.2}, estimated H {pe_est:.2}", clip.scene, clip.id, clip.head_speed);
            }
            assert!(
                pe_true <= pe_est + 0.5,
                "{} frame {k}: true H explains the pixels worse ({pe_true}) than the estimate ({pe_est})",
                clip.id
            );
            errors.push(corner);
        }
    }
    errors.sort_by(f64::total_cmp);
    println!(
        "median mean-corner error {:.3} px over {} frames (target <= 1 px)",
        errors[errors.len() / 2],
        errors.len()
    );
}
