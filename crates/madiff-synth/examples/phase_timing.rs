//! Time the phases of clip generation on one thread (world setup, rendering, JPEG encoding):
//! `cargo run -p madiff-synth --example phase_timing -- [CLIPS]`.

use image::codecs::jpeg::JpegEncoder;
use madiff_synth::{SynthConfig, World};
use std::time::Instant;

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(10);
    let cfg = SynthConfig { clips: n, seed: 1, ..Default::default() };
    let t0 = Instant::now();
    let world = World::new(&cfg).expect("valid config");
    let setup = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let clips: Vec<_> = world.slots().iter().map(|s| world.clip(s)).collect();
    let gen = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let mut bytes = 0;
    for c in &clips {
        for f in &c.frames {
            let mut out = Vec::new();
            JpegEncoder::new_with_quality(&mut out, 90).encode_image(f).expect("encode");
            bytes += out.len();
        }
    }
    let jpeg = t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    let mut bytes2 = 0;
    for c in &clips {
        for f in &c.frames {
            let mut out = Vec::new();
            jpeg_encoder::Encoder::new(&mut out, 90)
                .encode(f.as_raw(), f.width() as u16, f.height() as u16, jpeg_encoder::ColorType::Rgb)
                .expect("encode");
            bytes2 += out.len();
        }
    }
    let jpeg2 = t3.elapsed().as_secs_f64();
    println!(
        "jpeg-encoder: {:.1} ms/frame, {} KiB/frame",
        jpeg2 * 1e3 / (n * cfg.frames) as f64,
        bytes2 / 1024 / (n * cfg.frames)
    );
    println!("{n} clips: world setup {setup:.2} s, generate+render {gen:.2} s ({:.1} ms/frame), jpeg {jpeg:.2} s ({:.1} ms/frame, {} KiB/frame)",
        gen * 1e3 / (n * cfg.frames) as f64, jpeg * 1e3 / (n * cfg.frames) as f64, bytes / 1024 / (n * cfg.frames));
}
