//! The fused kernels against the plain tensor-op oracle: values and gradients, both scan
//! directions, channel counts that do and do not fill a parallel chunk.

use candle_core::{Device, Tensor, Var};
use madiff_model::ops::{self, reference, ScanArith};

fn randn(shape: &[usize], seed: u64, scale: f32) -> Tensor {
    let mut noise = madiff_model::diffusion::SeededNoise::new(seed);
    use madiff_model::diffusion::NoiseSource;
    (noise.draw(shape, &Device::Cpu).unwrap() * scale as f64).unwrap()
}

fn max_rel(a: &Tensor, b: &Tensor) -> f32 {
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), b.len());
    a.iter().zip(&b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max)
}

fn rel_l2(a: &Tensor, b: &Tensor) -> f32 {
    let num = (a - b).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap().sqrt();
    let den = b.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap().sqrt();
    num / den.max(1e-30)
}

/// Runs `f` on fused and reference kernels over the same variables and compares the outputs
/// and the gradients of a random projection of the output with respect to every input.
fn check<F, G>(inputs: Vec<Tensor>, fused: F, oracle: G, what: &str)
where
    F: Fn(&[Tensor]) -> Tensor,
    G: Fn(&[Tensor]) -> Tensor,
{
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let (yf, yr) = (fused(&ts), oracle(&ts));
    assert!(max_rel(&yf, &yr) < 2e-5, "{what}: outputs differ by {}", max_rel(&yf, &yr));
    let probe = randn(yf.dims(), 99, 1.0);
    let gf = yf.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
    let gr = yr.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
    for (i, v) in vars.iter().enumerate() {
        let a = gf.get(v.as_tensor()).unwrap_or_else(|| panic!("{what}: input {i} got no fused gradient"));
        let b = gr.get(v.as_tensor()).unwrap_or_else(|| panic!("{what}: input {i} got no oracle gradient"));
        let e = rel_l2(a, b);
        assert!(e < 1e-4, "{what}: gradient of input {i} differs, relative L2 {e}");
    }
}

fn scan_inputs(b: usize, l: usize, d: usize, n: usize, seed: u64) -> Vec<Tensor> {
    let xc = randn(&[b, l, d], seed, 1.0);
    let dtbc = randn(&[b, l, d + 2 * n], seed + 1, 0.7);
    let a_log = randn(&[d, n], seed + 2, 0.5);
    let dskip = randn(&[d, 1], seed + 3, 1.0);
    let dt_bias = (randn(&[d, 1], seed + 4, 0.5) - 2.0).unwrap();
    let params = Tensor::cat(&[&a_log, &dskip, &dt_bias], 1).unwrap();
    vec![xc, dtbc, params]
}

#[test]
fn selective_scan_matches_the_oracle() {
    for &(b, l, d, n, rev) in
        &[(2, 7, 16, 16, false), (3, 12, 70, 16, false), (2, 9, 130, 5, true), (1, 1, 3, 4, false)]
    {
        check(
            scan_inputs(b, l, d, n, 10 + d as u64),
            |t| ops::selective_scan(&t[0], &t[1], &t[2], rev).unwrap(),
            |t| reference::selective_scan(&t[0], &t[1], &t[2], rev).unwrap(),
            &format!("scan b{b} l{l} d{d} n{n} rev{rev}"),
        );
    }
}

#[test]
fn causal_conv_matches_the_oracle() {
    for &(l, d, k, rev) in &[(10, 8, 4, false), (5, 70, 2, false), (6, 9, 4, true), (2, 3, 4, false)] {
        let xz = randn(&[2, l, 2 * d], 1, 1.0);
        let w = randn(&[d, 1, k], 2, 0.5);
        let bias = randn(&[d], 3, 0.5);
        check(
            vec![xz, w, bias],
            |t| ops::causal_conv1d_silu(&t[0], &t[1], &t[2], rev).unwrap(),
            |t| reference::causal_conv1d_silu(&t[0], &t[1], &t[2], rev).unwrap(),
            &format!("conv l{l} d{d} k{k} rev{rev}"),
        );
    }
}

#[test]
fn gate_and_norms_match_the_oracle() {
    let y = randn(&[3, 5, 24], 4, 1.0);
    let xz = randn(&[3, 5, 48], 5, 2.0);
    check(
        vec![y, xz],
        |t| ops::silu_gate(&t[0], &t[1]).unwrap(),
        |t| reference::silu_gate(&t[0], &t[1]).unwrap(),
        "gate",
    );
    // More rows than one backward task (256) to exercise the partial weight gradients.
    let x = randn(&[3, 100, 40], 6, 3.0);
    let w = (randn(&[40], 7, 0.3) + 1.0).unwrap();
    let b = randn(&[40], 8, 0.3);
    check(
        vec![x.clone(), w.clone()],
        |t| ops::rms_norm(&t[0], &t[1], 1e-5).unwrap(),
        |t| reference::rms_norm(&t[0], &t[1], 1e-5).unwrap(),
        "rms",
    );
    check(
        vec![x, w, b],
        |t| ops::layer_norm(&t[0], &t[1], &t[2], 1e-5).unwrap(),
        |t| reference::layer_norm(&t[0], &t[1], &t[2], 1e-5).unwrap(),
        "layer_norm",
    );
}

#[test]
fn scan_is_causal_and_reverse_is_anticausal() {
    let t = scan_inputs(1, 8, 20, 16, 3);
    let y = ops::selective_scan(&t[0], &t[1], &t[2], false).unwrap();
    let yr = ops::selective_scan(&t[0], &t[1], &t[2], true).unwrap();
    // Perturb the input at position 5 only.
    let mut x = t[0].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    for v in &mut x[5 * 20..6 * 20] {
        *v += 1.0;
    }
    let x2 = Tensor::from_vec(x, (1, 8, 20), &Device::Cpu).unwrap();
    let y2 = ops::selective_scan(&x2, &t[1], &t[2], false).unwrap();
    let yr2 = ops::selective_scan(&x2, &t[1], &t[2], true).unwrap();
    let diff =
        |a: &Tensor, b: &Tensor, p: usize| max_rel(&a.narrow(1, p, 1).unwrap(), &b.narrow(1, p, 1).unwrap());
    for p in 0..5 {
        assert_eq!(diff(&y, &y2, p), 0.0, "forward scan at {p} saw the future");
        assert!(diff(&yr, &yr2, p) > 0.0, "reverse scan at {p} must see position 5");
    }
    for p in 6..8 {
        assert_eq!(diff(&yr, &yr2, p), 0.0, "reverse scan at {p} saw the past");
        assert!(diff(&y, &y2, p) > 0.0);
    }
}

#[test]
fn scan_carried_over_a_split_equals_one_scan() {
    // d = 80 spans a full and a partial channel chunk.
    let (b, l, d, n, p) = (2, 9, 80, 4, 4);
    let [xc, dtbc, params]: [Tensor; 3] = scan_inputs(b, l, d, n, 21).try_into().unwrap();
    let whole = ops::selective_scan(&xc, &dtbc, &params, false).unwrap();
    let (y0, s0) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Exact).unwrap();
    assert_eq!(max_rel(&y0, &whole), 0.0);
    assert_eq!(s0.dims(), [b, n, d]);
    let part = |t: &Tensor, a: usize, len: usize| t.narrow(1, a, len).unwrap().contiguous().unwrap();
    let (ya, sa) =
        ops::selective_scan_carry(&part(&xc, 0, p), &part(&dtbc, 0, p), &params, None, ScanArith::Exact)
            .unwrap();
    let (yb, sb) = ops::selective_scan_carry(
        &part(&xc, p, l - p),
        &part(&dtbc, p, l - p),
        &params,
        Some(&sa),
        ScanArith::Exact,
    )
    .unwrap();
    assert_eq!(max_rel(&Tensor::cat(&[&ya, &yb], 1).unwrap(), &whole), 0.0);
    assert_eq!(max_rel(&sb, &s0), 0.0);
    // Three sample-major copies of the rest start from their clip's state.
    let tile = |t: &Tensor| Tensor::cat(&[t, t, t], 0).unwrap();
    let (yt, _) = ops::selective_scan_carry(
        &tile(&part(&xc, p, l - p)),
        &tile(&part(&dtbc, p, l - p)),
        &params,
        Some(&sa),
        ScanArith::Exact,
    )
    .unwrap();
    assert_eq!(max_rel(&yt, &tile(&yb)), 0.0);
    // Start states that do not tile the batch are an error.
    let three = Tensor::cat(&[&sa, &sa.narrow(0, 0, 1).unwrap()], 0).unwrap();
    assert!(ops::selective_scan_carry(
        &part(&xc, p, l - p),
        &part(&dtbc, p, l - p),
        &params,
        Some(&three),
        ScanArith::Exact
    )
    .is_err());
}

#[test]
fn the_fused_scan_arithmetic_stays_within_f32_rounding_of_the_exact_kernel() {
    // d = 80: five 16-channel groups over a full and a partial task chunk; n = 16 states.
    let (b, l, d, n, p) = (3, 24, 80, 16, 9);
    let [xc, dtbc, params]: [Tensor; 3] = scan_inputs(b, l, d, n, 41).try_into().unwrap();
    let (ye, se) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Exact).unwrap();
    let (yf, sf) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Fused).unwrap();
    let (ey, es) = (max_rel(&yf, &ye), max_rel(&sf, &se));
    assert!(ey < 2e-5 && es < 2e-5, "fused scan: y {ey}, states {es}");
    // Carried over a split and tiled, as the shared sampling path runs it.
    let part = |t: &Tensor, a: usize, len: usize| t.narrow(1, a, len).unwrap().contiguous().unwrap();
    let fused = |x: &Tensor, d: &Tensor, s: Option<&Tensor>| {
        ops::selective_scan_carry(x, d, &params, s, ScanArith::Fused).unwrap()
    };
    let (ya, sa) = fused(&part(&xc, 0, p), &part(&dtbc, 0, p), None);
    let tile = |t: &Tensor| Tensor::cat(&[t, t], 0).unwrap();
    let (yb, sb) = fused(&tile(&part(&xc, p, l - p)), &tile(&part(&dtbc, p, l - p)), Some(&sa));
    assert_eq!(max_rel(&Tensor::cat(&[&ya, &yb.narrow(0, 0, b).unwrap()], 1).unwrap(), &yf), 0.0);
    assert_eq!(max_rel(&yb.narrow(0, b, b).unwrap(), &yb.narrow(0, 0, b).unwrap()), 0.0);
    assert_eq!(max_rel(&sb.narrow(0, 0, b).unwrap(), &sf), 0.0);
    // d = 48: one chunk of three groups.
    let [xc, dtbc, params]: [Tensor; 3] = scan_inputs(2, 7, 48, n, 42).try_into().unwrap();
    let (ye, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Exact).unwrap();
    let (yf, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Fused).unwrap();
    assert!(max_rel(&yf, &ye) < 2e-5);
    // Sizes the fused kernel does not take (n = 5, d = 70) run the exact one, bit for bit.
    for (d, n) in [(64, 5), (70, 16)] {
        let [xc, dtbc, params]: [Tensor; 3] = scan_inputs(2, 6, d, n, 43).try_into().unwrap();
        let (ye, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Exact).unwrap();
        let (yf, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Fused).unwrap();
        assert_eq!(max_rel(&yf, &ye), 0.0, "d {d}, n {n}");
    }
}

/// The fused arithmetic is its own kernel where the CPU has AVX-512 F and DQ (elsewhere the
/// fused scan runs the exact arithmetic, bit for bit, as the test above checks).
#[test]
#[cfg_attr(not(madiff_build_cpu_avx512), ignore = "needs a CPU with AVX-512 F and DQ")]
fn the_fused_scan_arithmetic_runs_its_own_kernel_on_avx512() {
    if !avx512() {
        // Run with --ignored on a CPU without AVX-512.
        println!("skipped: no AVX-512 on this CPU, the fused kernel did not run");
        return;
    }
    let [xc, dtbc, params]: [Tensor; 3] = scan_inputs(3, 24, 80, 16, 41).try_into().unwrap();
    let (ye, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Exact).unwrap();
    let (yf, _) = ops::selective_scan_carry(&xc, &dtbc, &params, None, ScanArith::Fused).unwrap();
    assert!(max_rel(&yf, &ye) > 0.0, "the fused kernel ran the exact arithmetic");
}

/// Whether this CPU runs the AVX-512 scan kernels (F and DQ).
fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512dq");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Without AVX-512 the gated prefix scan declines (`None`), and the caller runs the separate
/// kernels; with it, it runs (every CPU).
#[test]
fn the_gated_prefix_scan_declines_exactly_without_avx512() {
    let (clips, prefix, copies, rest, d, n, r) = (2, 5, 3, 4, 48, 16, 3);
    let runs = ops::PrefixRuns { clips, prefix, items: copies * clips, rest };
    let rows = clips * prefix + copies * clips * rest;
    let xdbl = randn(&[rows, r + 2 * n], 53, 0.7);
    let params = scan_inputs(1, 1, d, n, 55).pop().unwrap();
    let got = ops::selective_scan_prefix_gated(
        &randn(&[rows, d], 51, 1.0),
        &randn(&[rows, d], 52, 0.7),
        &xdbl,
        &params,
        &randn(&[rows, 2 * d], 54, 1.0),
        runs,
    )
    .unwrap();
    assert_eq!(got.is_some(), avx512(), "the gated prefix scan ran: {}", got.is_some());
}

#[test]
#[cfg_attr(not(madiff_build_cpu_avx512), ignore = "needs a CPU with AVX-512 F and DQ")]
fn the_gated_prefix_scan_equals_the_separate_kernels_within_f32_rounding() {
    // Two clips' prefixes of 5 rows, then three copies of each clip's 4 further rows.
    let (clips, prefix, copies, rest, d, n, r) = (2, 5, 3, 4, 48, 16, 3);
    let runs = ops::PrefixRuns { clips, prefix, items: copies * clips, rest };
    let rows = clips * prefix + copies * clips * rest;
    let xc = randn(&[rows, d], 51, 1.0);
    let dt = randn(&[rows, d], 52, 0.7);
    let xdbl = randn(&[rows, r + 2 * n], 53, 0.7);
    let xz = randn(&[rows, 2 * d], 54, 1.0);
    let params = scan_inputs(1, 1, d, n, 55).pop().unwrap();
    let Some(got) = ops::selective_scan_prefix_gated(&xc, &dt, &xdbl, &params, &xz, runs).unwrap() else {
        // Run with --ignored on a CPU without AVX-512.
        assert!(!avx512(), "an AVX-512 CPU refused the fused scan");
        println!("skipped: no AVX-512 on this CPU, the gated prefix scan did not run");
        return;
    };
    // The same with the exact kernels: the prefixes, then every continuation from its clip's
    // state, then the gate.
    let dtbc = Tensor::cat(&[&dt, &xdbl.narrow(1, r, 2 * n).unwrap()], 1).unwrap();
    let seq = |t: &Tensor, first: usize, items: usize, len: usize| {
        t.narrow(0, first, items * len).unwrap().reshape((items, len, t.dim(1).unwrap())).unwrap()
    };
    let past = clips * prefix;
    let (yp, sp) = ops::selective_scan_carry(
        &seq(&xc, 0, clips, prefix),
        &seq(&dtbc, 0, clips, prefix),
        &params,
        None,
        ScanArith::Exact,
    )
    .unwrap();
    let (yr, _) = ops::selective_scan_carry(
        &seq(&xc, past, copies * clips, rest),
        &seq(&dtbc, past, copies * clips, rest),
        &params,
        Some(&sp),
        ScanArith::Exact,
    )
    .unwrap();
    let y =
        Tensor::cat(&[&yp.reshape((past, d)).unwrap(), &yr.reshape((rows - past, d)).unwrap()], 0).unwrap();
    let want =
        ops::silu_gate(&y.unsqueeze(0).unwrap(), &xz.unsqueeze(0).unwrap()).unwrap().squeeze(0).unwrap();
    let err = max_rel(&got, &want);
    assert!(err > 0.0 && err < 2e-5, "gated fused scan: max relative error {err}");
    // Without prefixes every continuation starts from zero states.
    let none = ops::PrefixRuns { clips, prefix: 0, items: rows / 2, rest: 2 };
    let got = ops::selective_scan_prefix_gated(&xc, &dt, &xdbl, &params, &xz, none).unwrap().unwrap();
    let (y, _) = ops::selective_scan_carry(
        &seq(&xc, 0, rows / 2, 2),
        &seq(&dtbc, 0, rows / 2, 2),
        &params,
        None,
        ScanArith::Exact,
    )
    .unwrap();
    let want = ops::silu_gate(&y.reshape((1, rows, d)).unwrap(), &xz.unsqueeze(0).unwrap())
        .unwrap()
        .squeeze(0)
        .unwrap();
    assert!(max_rel(&got, &want) < 2e-5);
    // Runs that do not cover the rows are an error.
    let short = ops::PrefixRuns { rest: rest - 1, ..runs };
    assert!(ops::selective_scan_prefix_gated(&xc, &dt, &xdbl, &params, &xz, short).is_err());
}

#[test]
fn the_conv_of_prefix_rows_equals_the_prefix_and_continuation_convs_bit_for_bit() {
    let (clips, copies, rest, d, k) = (2, 3, 4, 20, 4);
    let w = randn(&[d, 1, k], 37, 0.5);
    let bias = randn(&[d], 38, 0.2);
    // Prefixes shorter and longer than the d_conv − 1 taps, and none.
    for prefix in [0, 2, 5] {
        let runs = ops::PrefixRuns { clips, prefix, items: copies * clips, rest };
        let rows = runs.rows();
        let xz = randn(&[rows, 2 * d], 39 + prefix as u64, 1.0);
        let got = ops::causal_conv1d_silu_prefix_rows(&xz, &w, &bias, runs).unwrap();
        let past = clips * prefix;
        let cont = xz.narrow(0, past, rows - past).unwrap().reshape((copies * clips, rest, 2 * d)).unwrap();
        let want_rest = match prefix {
            0 => ops::causal_conv1d_silu(&cont, &w, &bias, false).unwrap(),
            p => {
                let pre = xz.narrow(0, 0, past).unwrap().reshape((clips, p, 2 * d)).unwrap();
                let taps = p.min(k - 1);
                let hist = pre.narrow(1, p - taps, taps).unwrap();
                ops::causal_conv1d_silu_after(&cont, &hist, &w, &bias).unwrap()
            }
        };
        let mut parts = Vec::new();
        if prefix > 0 {
            let pre = xz.narrow(0, 0, past).unwrap().reshape((clips, prefix, 2 * d)).unwrap();
            parts.push(ops::causal_conv1d_silu(&pre, &w, &bias, false).unwrap().reshape((past, d)).unwrap());
        }
        parts.push(want_rest.reshape((rows - past, d)).unwrap());
        let want = Tensor::cat(&parts, 0).unwrap();
        assert_eq!(max_rel(&got, &want), 0.0, "prefix of {prefix}");
        let short = ops::PrefixRuns { rest: rest + 1, ..runs };
        assert!(ops::causal_conv1d_silu_prefix_rows(&xz, &w, &bias, short).is_err());
    }
}

#[test]
fn conv_after_a_history_equals_the_joined_conv() {
    let (b, l, d, k) = (2, 6, 20, 4);
    let w = randn(&[d, 1, k], 31, 0.5);
    let bias = randn(&[d], 32, 0.2);
    for h in [1, 3, 5] {
        let hist = randn(&[b, h, 2 * d], 33, 1.0);
        let xz = randn(&[b, l, 2 * d], 34, 1.0);
        let joined = Tensor::cat(&[&hist, &xz], 1).unwrap();
        let want = ops::causal_conv1d_silu(&joined, &w, &bias, false).unwrap().narrow(1, h, l).unwrap();
        let got = ops::causal_conv1d_silu_after(&xz, &hist, &w, &bias).unwrap();
        assert_eq!(max_rel(&got, &want), 0.0, "history of {h}");
        // Three sample-major copies continue their clip's history.
        let tile = |t: &Tensor| Tensor::cat(&[t, t, t], 0).unwrap();
        let got = ops::causal_conv1d_silu_after(&tile(&xz), &hist, &w, &bias).unwrap();
        assert_eq!(max_rel(&got, &tile(&want)), 0.0, "tiled, history of {h}");
    }
    let odd = randn(&[3, 2, 2 * d], 35, 1.0);
    assert!(ops::causal_conv1d_silu_after(&randn(&[2, l, 2 * d], 36, 1.0), &odd, &w, &bias).is_err());
}
