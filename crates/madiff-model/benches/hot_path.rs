//! Criterion benches of the hot path: the fused selective scan (forward and backward) against
//! the tensor-op oracle in the same run, and one official-size Mamba block.

use candle_core::{Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion};
use madiff_model::diffusion::{NoiseSource, SeededNoise};
use madiff_model::mamba::MambaBlock;
use madiff_model::ops::{self, reference};
use madiff_model::{ModelConfig, ParamStore};

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn scan_inputs(b: usize, l: usize, d: usize, n: usize) -> [Tensor; 3] {
    let dev = Device::Cpu;
    let mut r = SeededNoise::new(1);
    let xc = r.draw(&[b, l, d], &dev).unwrap();
    let dtbc = (r.draw(&[b, l, d + 2 * n], &dev).unwrap() * 0.5).unwrap();
    let a = (r.draw(&[d, n], &dev).unwrap() * 0.5).unwrap();
    let rest = (r.draw(&[d, 2], &dev).unwrap() * 0.5).unwrap();
    let params = Tensor::cat(&[&a, &rest], 1).unwrap();
    [xc, dtbc, params]
}

fn scan(c: &mut Criterion) {
    // Official mixer width (d_inner 2048, N 16), 8 clips of 40 frames.
    let [x, dbc, p] = scan_inputs(8, 40, 2048, 16);
    let mut g = c.benchmark_group("selective_scan_b8_l40_d2048");
    g.sample_size(10);
    g.bench_function("fused_forward", |b| b.iter(|| ops::selective_scan(&x, &dbc, &p, false).unwrap()));
    g.bench_function("reference_forward", |b| {
        b.iter(|| reference::selective_scan(&x, &dbc, &p, false).unwrap())
    });
    let vars: Vec<Var> = [&x, &dbc, &p].iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let probe = x.clone();
    g.bench_function("fused_forward_backward", |b| {
        b.iter(|| {
            let y = ops::selective_scan(&vars[0], &vars[1], &vars[2], false).unwrap();
            y.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.bench_function("reference_forward_backward", |b| {
        b.iter(|| {
            let y = reference::selective_scan(&vars[0], &vars[1], &vars[2], false).unwrap();
            y.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

fn block(c: &mut Criterion) {
    let cfg = ModelConfig::official();
    let store = ParamStore::new(&Device::Cpu, 1, false);
    let blk = MambaBlock::new(&cfg, &store.root().pp("layer")).unwrap();
    let u = SeededNoise::new(2).draw(&[8, 40, cfg.d_model()], &Device::Cpu).unwrap();
    let w = Tensor::randn(0f32, 1.0, (cfg.d_model(), cfg.d_model()), &Device::Cpu).unwrap();
    let flat = u.reshape((320, cfg.d_model())).unwrap();
    let mut g = c.benchmark_group("official_block_b8_l40");
    g.sample_size(10);
    g.bench_function("mamba_block_forward", |b| b.iter(|| blk.forward(&u).unwrap()));
    // Yardstick in the same run: one d_model × d_model product over the same rows.
    g.bench_function("sgemm_320x1024x1024", |b| b.iter(|| flat.matmul(&w).unwrap()));
    g.finish();
}

criterion_group!(benches, scan, block);
criterion_main!(benches);
