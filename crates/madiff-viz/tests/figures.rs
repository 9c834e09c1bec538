//! The figures are valid PNGs of the documented sizes with the drawn colours where expected.

use image::{Rgb, RgbImage};
use madiff_viz::colormap::turbo;
use madiff_viz::*;
use std::path::Path;

fn open(p: &Path) -> RgbImage {
    image::open(p).unwrap_or_else(|e| panic!("{}: not a PNG: {e}", p.display())).to_rgb8()
}

fn near(a: Rgb<u8>, b: [u8; 3], tol: i32) -> bool {
    (0..3).all(|i| (a.0[i] as i32 - b[i] as i32).abs() <= tol)
}

/// Whether a pixel close to `b` exists within `r` pixels of `(x, y)`.
fn colour_near(img: &RgbImage, x: i32, y: i32, r: i32, b: [u8; 3], tol: i32) -> bool {
    (-r..=r).any(|dy| {
        (-r..=r).any(|dx| {
            let (px, py) = (x + dx, y + dy);
            px >= 0
                && py >= 0
                && (px as u32) < img.width()
                && (py as u32) < img.height()
                && near(*img.get_pixel(px as u32, py as u32), b, tol)
        })
    })
}

fn only_file(dir: &Path) {
    let names: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(names.iter().all(|n| !n.to_string_lossy().contains(".tmp")), "temporary left: {names:?}");
}

#[test]
fn loss_curves_draw_each_series() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("loss.png");
    let train: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, 1.0 / (1.0 + i as f64 * 0.1))).collect();
    let val: Vec<(f64, f64)> = (0..10).map(|i| (i as f64 * 10.0, 1.2 / (1.0 + i as f64))).collect();
    loss_curves(&p, "training loss", &[("train", &train), ("val", &val)]).unwrap();
    let img = open(&p);
    assert_eq!(img.dimensions(), (800, 500));
    let count = |c: [u8; 3]| img.pixels().filter(|px| near(**px, c, 10)).count();
    assert!(count([31, 119, 180]) > 200, "first series colour missing");
    assert!(count([255, 127, 14]) > 100, "second series colour missing");
    // Text is rendered (dark pixels beyond the axes' lines).
    assert!(img.pixels().filter(|px| px.0[0] < 80 && px.0[1] < 80 && px.0[2] < 80).count() > 500);
    let q = dir.path().join("loss-log.png");
    let plot = LossPlot { log_y: true, ..LossPlot::default() };
    let with_nan = [(0.0, 1.0), (1.0, f64::NAN), (2.0, 0.01)];
    loss_curves_with(&q, "log", &[("x", &with_nan)], &plot).unwrap();
    assert_eq!(open(&q).dimensions(), (800, 500));
    only_file(dir.path());
}

#[test]
fn loss_curves_reject_nothing_to_draw() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.png");
    let e = loss_curves(&p, "t", &[("a", &[(0.0, f64::NAN)])]).unwrap_err();
    assert!(e.to_string().contains("x.png"), "{e}");
    assert!(!p.exists());
}

#[test]
fn overlay_draws_past_red_truth_blue_mean_white_over_heatmap() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("overlay.png");
    let frame = RgbImage::from_pixel(64, 48, Rgb([60, 60, 60]));
    let past = [[0.1f32, 0.8], [0.2, 0.7], [0.3, 0.6]];
    let truth = [[0.5f32, 0.3], [0.6, 0.2]];
    let mean = [[0.5f32, 0.5], [0.7, 0.45]];
    let samples = vec![vec![[0.45f32, 0.55], [0.65, 0.5]], vec![[0.55, 0.45], [0.75, 0.4]]];
    let mut heat = [[0.0f32; 32]; 32];
    heat[28][28] = 1.0;
    trajectory_overlay(&p, &frame, &past, &samples, &mean, Some(&truth), Some(&heat)).unwrap();
    let img = open(&p);
    assert_eq!(img.dimensions(), overlay_size(64, 48));
    assert_eq!(img.dimensions(), (512, 384));
    let at = |q: [f32; 2]| ((q[0] * 512.0) as i32, (q[1] * 384.0) as i32);
    for q in past {
        let (x, y) = at(q);
        assert!(colour_near(&img, x, y, 1, [235, 30, 30], 5), "no red at past {q:?}");
    }
    for q in truth {
        let (x, y) = at(q);
        assert!(colour_near(&img, x, y, 1, [30, 110, 255], 5), "no blue at truth {q:?}");
    }
    for q in mean {
        let (x, y) = at(q);
        assert!(colour_near(&img, x, y, 1, [255, 255, 255], 3), "no white at mean {q:?}");
    }
    // The heatmap's hot cell (row 28, col 28) is tinted towards the map's top colour.
    let hot = *img.get_pixel(456, 342);
    assert!(hot.0[0] > 100 && hot.0[2] < 60, "heatmap not blended: {hot:?}");
    // Far from everything the frame shows through unchanged.
    assert!(near(*img.get_pixel(500, 200), [60, 60, 60], 2));
    only_file(dir.path());
}

#[test]
fn overlay_rejects_non_finite_points() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.png");
    let frame = RgbImage::new(8, 8);
    let e = trajectory_overlay(&p, &frame, &[[f32::NAN, 0.0]], &[], &[], None, None).unwrap_err();
    assert!(e.to_string().contains("past"), "{e}");
    assert!(!p.exists());
}

#[test]
fn hotspot_map_colours_cells() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("hot.png");
    let mut heat = [[0.0f32; 32]; 32];
    heat[3][20] = 1.0;
    heat[10][5] = 0.5;
    hotspot_map(&p, &heat).unwrap();
    let img = open(&p);
    assert_eq!(img.dimensions(), hotspot_size());
    assert_eq!(img.get_pixel(20 * 16 + 8, 3 * 16 + 8).0, turbo(1.0));
    assert_eq!(img.get_pixel(5 * 16 + 8, 10 * 16 + 8).0, turbo(0.5));
    assert_eq!(img.get_pixel(100, 400).0, turbo(0.0));
}

#[test]
fn contact_sheet_tiles_frames_and_draws_tracks() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("sheet.png");
    let frames: Vec<RgbImage> =
        (0..5).map(|i| RgbImage::from_pixel(128, 64, Rgb([40 * i as u8, 40, 40]))).collect();
    let track: Vec<Option<[f32; 2]>> =
        vec![Some([0.2, 0.5]), Some([0.4, 0.5]), None, Some([0.6, 0.5]), Some([0.8, 0.5])];
    track_over_frames(&p, &frames, &[&track]).unwrap();
    let img = open(&p);
    let (w, h) = sheet_size(5, 128, 64);
    assert_eq!(img.dimensions(), (w, h));
    // 3 columns of 256-wide tiles, tiles 128 high.
    assert_eq!((w, h), (3 * 256 + 4 * 4, 2 * 128 + 3 * 4));
    // Tile 4 (row 1, col 1): dot at x = 0.8.
    let (x0, y0) = (4 + 260, 4 + 132);
    assert!(colour_near(&img, x0 + (0.8 * 256.0) as i32, y0 + 64, 1, [31, 119, 180], 5));
    // Tile 2 has no point of its own but shows the trail.
    assert!(colour_near(&img, 4 + 2 * 260 + (0.3 * 256.0) as i32, 4 + 64, 2, [31, 119, 180], 5));
    let e = track_over_frames(&p, &frames, &[&track[..3]]).unwrap_err();
    assert!(e.to_string().contains("track 0"), "{e}");
}
