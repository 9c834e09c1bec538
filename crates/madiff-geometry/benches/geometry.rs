//! Per-stage speed at the benchmarks' frame sizes (960x540 EgoPAT3D-DT, 456x256 EPIC-KITCHENS)
//! on a procedural textured scene and a warped copy (no assets needed):
//! `cargo bench -p madiff-geometry`. The OpenCV comparison in the same run is
//! `scripts/opencv_yardstick.py` (it needs the setup script's venv).

use criterion::{criterion_group, criterion_main, Criterion};
use madiff_geometry::homography::{apply, invert, Mat3};
use madiff_geometry::{
    detect, estimate_pair, frame_features, match_features, GreyImage, PairParams, SiftParams,
};
use std::hint::black_box;

fn scene(w: usize, h: usize) -> GreyImage {
    let mut s = 0x9e37_79b9_u64;
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 33) as f32 / (1u64 << 31) as f32
    };
    let n = w * h / 700;
    let blobs: Vec<(f32, f32, f32, f32)> = (0..n)
        .map(|_| (next() * w as f32, next() * h as f32, 1.5 + next() * 7.0, next() * 160.0 - 80.0))
        .collect();
    let mut data = vec![110.0f32; w * h];
    for &(bx, by, r, a) in &blobs {
        let rad = (3.0 * r) as isize;
        for y in (by as isize - rad).max(0)..(by as isize + rad).min(h as isize) {
            for x in (bx as isize - rad).max(0)..(bx as isize + rad).min(w as isize) {
                let d2 = (x as f32 - bx).powi(2) + (y as f32 - by).powi(2);
                data[y as usize * w + x as usize] += a * (-d2 / (2.0 * r * r)).exp();
            }
        }
    }
    data.iter_mut().for_each(|v| *v = v.clamp(0.0, 255.0));
    GreyImage::new(w, h, data).unwrap()
}

fn warp(a: &GreyImage, g: &Mat3) -> GreyImage {
    let gi = invert(g).unwrap();
    let (w, h) = (a.width(), a.height());
    let data = (0..w * h)
        .map(|i| {
            let q = apply(&gi, [(i % w) as f64, (i / w) as f64]).unwrap();
            a.sample_bilinear(q[0] as f32, q[1] as f32)
        })
        .collect();
    GreyImage::new(w, h, data).unwrap()
}

fn bench(c: &mut Criterion) {
    let g: Mat3 = [[0.99, -0.03, 6.0], [0.03, 0.99, -3.0], [1e-5, 0.0, 1.0]];
    let p = PairParams::default();
    for (w, h) in [(960, 540), (456, 256)] {
        let a = scene(w, h);
        let b = warp(&a, &g);
        let (fa, fb) = (frame_features(&a, &p, &[]), frame_features(&b, &p, &[]));
        let mut group = c.benchmark_group(format!("{w}x{h}"));
        group.sample_size(10);
        group.bench_function("detect", |bch| bch.iter(|| detect(black_box(&a), &SiftParams::default())));
        group.bench_function("match", |bch| bch.iter(|| match_features(black_box(&fb), &fa, 0.7, false)));
        group.bench_function("estimate_pair (match + RANSAC + refine)", |bch| {
            bch.iter(|| estimate_pair(black_box(&fa), &fb, &p))
        });
        group.bench_function("pair (detect both + estimate)", |bch| {
            bch.iter(|| {
                let (x, y) = rayon::join(|| frame_features(&a, &p, &[]), || frame_features(&b, &p, &[]));
                estimate_pair(&x, &y, &p)
            })
        });
        group.bench_function("online (new frame + estimate)", |bch| {
            bch.iter(|| estimate_pair(&fa, &frame_features(black_box(&b), &p, &[]), &p))
        });
        let half = PairParams { downscale: 2.0, ..PairParams::default() };
        group.bench_function("online, downscale 2", |bch| {
            let fa2 = frame_features(&a, &half, &[]);
            bch.iter(|| estimate_pair(&fa2, &frame_features(black_box(&b), &half, &[]), &half))
        });
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
