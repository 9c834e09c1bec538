//! Render a few clips and tile some of their frames into one PNG, with the ground-truth palm
//! point marked (green cross), to look at the world by eye:
//! `cargo run -p madiff-synth --example contact_sheet -- OUT.png [CLIPS] [SEED] [--no-marks] [--unseen]`
//! (`--unseen`: only test_unseen clips, the other scene family).

use image::{Rgb, RgbImage};
use madiff_synth::{generate, SplitMix, SynthConfig};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().map(String::as_str).unwrap_or("synth_sheet.png"));
    let clips: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(6);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let marks = !args.iter().any(|a| a == "--no-marks");
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut cfg =
        SynthConfig { clips, seed, photo_dir: Some(repo.join(".assets/skimage")), ..Default::default() };
    if args.iter().any(|a| a == "--unseen") {
        cfg.split_mix = SplitMix { train: 0.0, val: 0.0, test: 0.0, test_unseen: 1.0 };
    }
    let set = generate(&cfg)?;
    let picks = [0, cfg.frames * 3 / 10, cfg.frames * 6 / 10, cfg.frames * 8 / 10, cfg.frames - 1];
    let (w, h) = (cfg.width, cfg.height);
    let mut sheet = RgbImage::from_pixel(w * picks.len() as u32, h * set.len() as u32, Rgb([0, 0, 0]));
    for (r, clip) in set.iter().enumerate() {
        println!(
            "{r}: {} {} {} {:?} {:?}",
            clip.id,
            clip.split.label(),
            clip.verb.label(),
            clip.hand,
            clip.head_speed
        );
        for (c, &f) in picks.iter().enumerate() {
            let img = &clip.frames[f];
            for (x, y, p) in img.enumerate_pixels() {
                sheet.put_pixel(c as u32 * w + x, r as u32 * h + y, *p);
            }
            if marks {
                let q = clip.hands_local[f];
                for d in -3i64..=3 {
                    for (dx, dy) in [(d, 0), (0, d)] {
                        let (x, y) = (q[0].round() as i64 + dx, q[1].round() as i64 + dy);
                        if x >= 0 && y >= 0 && x < w as i64 && y < h as i64 {
                            sheet.put_pixel(
                                c as u32 * w + x as u32,
                                r as u32 * h + y as u32,
                                Rgb([0, 255, 0]),
                            );
                        }
                    }
                }
            }
        }
    }
    sheet.save(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}
