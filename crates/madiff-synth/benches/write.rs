//! Speed of the full write path (render, JPEG, ground truth, manifest) at the default frame
//! size: `cargo bench -p madiff-synth`. Reported per batch of 20 clips of 40 frames at
//! 320×180 on every thread rayon has; the clips/s figure is 20 over the time shown.

use criterion::{criterion_group, criterion_main, Criterion};
use madiff_synth::{write_dataset, SynthConfig};

fn write_20_clips(c: &mut Criterion) {
    let cfg = SynthConfig { clips: 20, seed: 1, ..Default::default() };
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);
    g.bench_function("write 20 clips 40x320x180", |b| {
        b.iter(|| {
            let dir = tempfile::tempdir().unwrap();
            write_dataset(dir.path(), &cfg).unwrap();
        })
    });
    g.finish();
}

criterion_group!(benches, write_20_clips);
criterion_main!(benches);
