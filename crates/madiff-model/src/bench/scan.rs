//! The fused selective scan alone: forward, forward + backward, and on the CPU the inference scan
//! in its two arithmetics.

use super::{case, device_name, merge, time, time_each, Timing};
use crate::diffusion::{NoiseSource, SeededNoise};
use crate::{ModelConfig, Result};
use candle_core::Device;
use serde_json::json;

/// Times the selective scan at the official widths on `batch` sequences of `len` steps, forward
/// and forward + backward (on the CPU also the inference scan in its two arithmetics), as JSON.
pub fn scan(batch: usize, len: usize, iters: usize, dev: &Device) -> Result<serde_json::Value> {
    let (d, n) = (ModelConfig::official().d_inner(), 16);
    let mut r = SeededNoise::new(1);
    let x = candle_core::Var::from_tensor(&r.draw(&[batch, len, d], dev)?)?;
    let dbc = candle_core::Var::from_tensor(&(r.draw(&[batch, len, d + 2 * n], dev)? * 0.5)?)?;
    let p = candle_core::Var::from_tensor(&(r.draw(&[d, n + 2], dev)? * 0.5)?)?;
    let fwd = time(dev, iters, || {
        crate::ops::selective_scan(
            &x.as_detached_tensor(),
            &dbc.as_detached_tensor(),
            &p.as_detached_tensor(),
            false,
        )?;
        Ok(())
    })?;
    let fwd_bwd = time(dev, iters, || {
        let y = crate::ops::selective_scan(&x, &dbc, &p, false)?;
        y.sum_all()?.backward()?;
        Ok(())
    })?;
    let updates = (batch * len * d * n) as f64;
    let figures = |pick: fn(&Timing) -> f64| {
        json!({
            "forward_ms": pick(&fwd) * 1e3, "forward_backward_ms": pick(&fwd_bwd) * 1e3,
            "ns_per_state_update_forward": pick(&fwd) * 1e9 / updates,
        })
    };
    let mut out = json!({
        "device": device_name(dev),
        "batch": batch, "len": len, "d_inner": d, "d_state": n,
        "iters": iters,
    });
    merge(&mut out, figures(Timing::best), figures(Timing::median));
    if dev.is_cpu() {
        // The inference scan (from given states, as sampling runs it) in its two arithmetics,
        // alternated in one run.
        use crate::ops::{selective_scan_carry, ScanArith};
        let (xt, dt, pt) = (x.as_detached_tensor(), dbc.as_detached_tensor(), p.as_detached_tensor());
        let run = |arith| selective_scan_carry(&xt, &dt, &pt, None, arith);
        let diff = ((&run(ScanArith::Fused)?.0 - &run(ScanArith::Exact)?.0)?.abs()?.max_all()?)
            .to_scalar::<f32>()?;
        let t = time_each(dev, iters, &mut [case(|| run(ScanArith::Exact)), case(|| run(ScanArith::Fused))])?;
        let fig = |e: f64, f: f64| {
            json!({"exact_ms": e * 1e3, "fused_ms": f * 1e3, "fused_speedup": e / f,
                   "fused_ns_per_state_update": f * 1e9 / updates})
        };
        let mut inf = json!({"fused_max_abs_difference": diff});
        merge(&mut inf, fig(t[0].best, t[1].best), fig(t[0].median, t[1].median));
        out.as_object_mut().expect("an object").insert("inference".into(), inf);
    }
    Ok(out)
}
