//! Render a few clips and tile some of their frames into one PNG, with the ground-truth palm
//! point marked (a cross: green where visible, red where the world records it hidden), to look
//! at the world by eye:
//! `cargo run -p madiff-synth --example contact_sheet -- OUT.png [CLIPS] [SEED] [--no-marks] [--unseen] [--world egocentric]`
//! (`--unseen`: only test_unseen clips, the other scene family; `--world egocentric`: the
//! egocentric world at the size of `docs/synth/egocentric_contact_sheet.png`, 200×112 and
//! 45 frames, colours quantised to keep the file under 290 KB).

use image::{ImageEncoder, Rgb, RgbImage};
use madiff_synth::{generate, SplitMix, SynthClip, SynthConfig, WorldPreset};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().map(String::as_str).unwrap_or("synth_sheet.png"));
    let clips: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(6);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let marks = !args.iter().any(|a| a == "--no-marks");
    let egocentric = args.windows(2).any(|w| w[0] == "--world" && w[1] == "egocentric");
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut cfg = match egocentric {
        true => SynthConfig { clips, seed, width: 200, height: 112, frames: 45, ..Default::default() }
            .with_world(WorldPreset::Egocentric),
        false => {
            SynthConfig { clips, seed, photo_dir: Some(repo.join(".assets/skimage")), ..Default::default() }
        }
    };
    if args.iter().any(|a| a == "--unseen") {
        cfg.split_mix = SplitMix { train: 0.0, val: 0.0, test: 0.0, test_unseen: 1.0 };
    }
    let set = generate(&cfg)?;
    let picks = match egocentric {
        true => vec![0, 15, 28, 44],
        false => vec![0, cfg.frames * 3 / 10, cfg.frames * 6 / 10, cfg.frames * 8 / 10, cfg.frames - 1],
    };
    for (r, clip) in set.iter().enumerate() {
        println!(
            "{r}: {} {} {} {:?} {:?}",
            clip.id,
            clip.split.label(),
            clip.verb.label(),
            clip.hand,
            clip.head_speed
        );
        if let Some(e) = &clip.ego {
            println!(
                "   hidden frames {}, entered {}, occluder {}, second hand {}, switch {}, glance {}",
                e.occluded.iter().filter(|&&o| o).count(),
                e.entered,
                e.occluder.is_some(),
                e.second_hand,
                e.first_target.is_some(),
                e.glance.is_some()
            );
        }
    }
    let bytes = match egocentric {
        // The coarsest colour step that keeps the file under 290 KB, from none dropped to 6 bits.
        true => [0xF8u8, 0xF0, 0xE0, 0xC0]
            .iter()
            .map(|&m| png(&sheet(&set, &picks, (cfg.width, cfg.height), marks, m)))
            .find(|b| b.len() < 290_000)
            .ok_or("no colour step keeps the sheet under 290 KB")?,
        false => png(&sheet(&set, &picks, (cfg.width, cfg.height), marks, 0xFF)),
    };
    std::fs::write(&out, &bytes)?;
    println!("wrote {} ({} bytes)", out.display(), bytes.len());
    Ok(())
}

/// Frames `picks` of every clip, one row per clip, each channel masked by `mask`, with the
/// ground-truth palm point as a cross where `marks`.
fn sheet(set: &[SynthClip], picks: &[usize], (w, h): (u32, u32), marks: bool, mask: u8) -> RgbImage {
    let mut sheet = RgbImage::new(w * picks.len() as u32, h * set.len() as u32);
    for (r, clip) in set.iter().enumerate() {
        for (c, &f) in picks.iter().enumerate() {
            for (x, y, p) in clip.frames[f].enumerate_pixels() {
                sheet.put_pixel(c as u32 * w + x, r as u32 * h + y, Rgb(p.0.map(|v| v & mask)));
            }
            if !marks {
                continue;
            }
            let hidden = clip.visible.as_ref().is_some_and(|v| !v[f]);
            let colour = Rgb(if hidden { [255, 0, 0] } else { [0, 255, 0] });
            let q = clip.hands_local[f];
            for d in -3i64..=3 {
                for (dx, dy) in [(d, 0), (0, d)] {
                    let (x, y) = (q[0].round() as i64 + dx, q[1].round() as i64 + dy);
                    if x >= 0 && y >= 0 && x < w as i64 && y < h as i64 {
                        sheet.put_pixel(c as u32 * w + x as u32, r as u32 * h + y as u32, colour);
                    }
                }
            }
        }
    }
    sheet
}

/// `img` as PNG bytes at the encoder's best compression.
fn png(img: &RgbImage) -> Vec<u8> {
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Best,
        image::codecs::png::FilterType::Adaptive,
    )
    .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
    .expect("PNG encoding into memory");
    bytes
}
