//! Per-stage speed at the benchmarks' frame sizes (960x540 EgoPAT3D-DT, 456x256 EPIC-KITCHENS)
//! on a procedural textured scene and a warped copy (no assets needed):
//! `cargo bench -p madiff-geometry`. The OpenCV comparison in the same run is
//! `scripts/opencv_yardstick.py` (it needs the setup script's venv).

use criterion::{criterion_group, criterion_main, Criterion};
use madiff_geometry::homography::Homography;
use madiff_geometry::synthetic::{self, BlobScene};
use madiff_geometry::{
    detect, estimate_pair, frame_features, match_features, GreyImage, PairParams, SiftParams,
};
use std::hint::black_box;

fn scene(w: usize, h: usize) -> GreyImage {
    BlobScene {
        blobs: w * h / 700,
        r_min: 1.5,
        r_span: 7.0,
        amplitude: 80.0,
        base: 110.0,
        ramp: 0.0,
        seed: 0x9e37_79b9,
    }
    .render(w, h)
}

fn warp(a: &GreyImage, g: &Homography) -> GreyImage {
    synthetic::warp(a, g).unwrap()
}

fn bench(c: &mut Criterion) {
    let g: Homography = [[0.99, -0.03, 6.0], [0.03, 0.99, -3.0], [1e-5, 0.0, 1.0]];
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
