//! Writes one of each figure into a folder, to look at: `cargo run -p madiff-viz --example
//! gallery -- OUT_DIR`.

use image::{Rgb, RgbImage};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "gallery".into()));
    std::fs::create_dir_all(&out)?;
    let train: Vec<(f64, f64)> = (0..300)
        .map(|i| (i as f64, 0.8 * (-(i as f64) / 80.0).exp() + 0.05 + 0.02 * ((i as f64) * 0.7).sin()))
        .collect();
    let val: Vec<(f64, f64)> =
        (0..=10).map(|i| (i as f64 * 30.0, 0.9 * (-(i as f64) * 30.0 / 90.0).exp() + 0.08)).collect();
    madiff_viz::loss_curves(
        &out.join("loss.png"),
        "MADiff training",
        &[("train", &train), ("validation", &val)],
    )?;
    let plot = madiff_viz::LossPlot { log_y: true, ..Default::default() };
    madiff_viz::loss_curves_with(
        &out.join("loss-log.png"),
        "MADiff training (log)",
        &[("train", &train), ("validation", &val)],
        &plot,
    )?;
    let frame = RgbImage::from_fn(456, 256, |x, y| Rgb([(90 + x / 8) as u8, (70 + y / 6) as u8, 60]));
    let past: Vec<[f32; 2]> = (0..10).map(|i| [0.15 + 0.03 * i as f32, 0.85 - 0.02 * i as f32]).collect();
    let truth: Vec<[f32; 2]> = (1..=4).map(|i| [0.42 + 0.05 * i as f32, 0.65 - 0.06 * i as f32]).collect();
    let samples: Vec<Vec<[f32; 2]>> = (0..10)
        .map(|k| {
            (1..=4)
                .map(|i| {
                    [
                        0.42 + 0.05 * i as f32 + 0.01 * (k as f32 - 4.5),
                        0.66 - 0.055 * i as f32 + 0.008 * ((k * 7 % 10) as f32 - 4.5),
                    ]
                })
                .collect()
        })
        .collect();
    let mean: Vec<[f32; 2]> = (0..4)
        .map(|t| {
            let s = samples.iter().fold([0.0f32; 2], |a, s| [a[0] + s[t][0], a[1] + s[t][1]]);
            [s[0] / 10.0, s[1] / 10.0]
        })
        .collect();
    let mut heat = [[0.0f32; 32]; 32];
    for (r, row) in heat.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            let (dx, dy) = (c as f32 - 20.5, r as f32 - 13.0);
            *v = (-(dx * dx + dy * dy) / 18.0).exp();
        }
    }
    madiff_viz::trajectory_overlay(
        &out.join("overlay.png"),
        &frame,
        &past,
        &samples,
        &mean,
        Some(&truth),
        Some(&heat),
    )?;
    madiff_viz::hotspot_map(&out.join("hotspot.png"), &heat)?;
    let frames: Vec<RgbImage> = (0..6)
        .map(|i| {
            RgbImage::from_fn(160, 90, move |x, y| Rgb([(40 + x / 2 + 10 * i) as u8, (50 + y) as u8, 80]))
        })
        .collect();
    let hand: Vec<Option<[f32; 2]>> = (0..6)
        .map(|i| if i == 2 { None } else { Some([0.2 + 0.12 * i as f32, 0.7 - 0.08 * i as f32]) })
        .collect();
    let other: Vec<Option<[f32; 2]>> =
        (0..6).map(|i| Some([0.8 - 0.05 * i as f32, 0.3 + 0.04 * i as f32])).collect();
    madiff_viz::track_over_frames(&out.join("sheet.png"), &frames, &[&hand, &other])?;
    println!("figures written to {}", out.display());
    Ok(())
}
