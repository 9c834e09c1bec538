//! Recomputes every tensor of a golden file (the layout of the repository's `golden/README.md`)
//! with this crate and compares it within that README's tolerances.

use crate::config::ModelConfig;
use crate::diffusion::{GivenNoise, NoiseSchedule, SampleOptions, SamplingPipeline};
use crate::error::{Error, Result};
use crate::madiff::{Batch, Madiff, Masks};
use crate::params::{Kernels, ParamStore};
use candle_core::{DType, Device, Tensor, Var};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Output tolerance: max |Δ| ≤ OUT_TOL·(1 + |ref|) element-wise.
pub const OUT_TOL: f64 = 1e-4;
/// Gradient tolerance: ‖Δ‖₂ / ‖ref‖₂ ≤ GRAD_TOL.
pub const GRAD_TOL: f64 = 1e-3;

/// How one recomputed tensor compares with its reference.
#[derive(Debug, Clone, Serialize)]
pub struct TensorCheck {
    /// Largest absolute difference.
    pub max_abs: f64,
    /// L2 norm of the difference over the L2 norm of the reference.
    pub rel_l2: f64,
    /// Whether the tensor is within its tolerance.
    pub ok: bool,
}

/// The comparison of a whole golden file.
#[derive(Debug, Clone, Serialize)]
pub struct GoldenReport {
    /// One entry per reference tensor, by name.
    pub tensors: BTreeMap<String, TensorCheck>,
    /// True when every tensor is within tolerance.
    pub ok: bool,
}

/// Compares `got` with `want` (both flattened to f64).
pub fn compare(got: &[f64], want: &[f64], gradient: bool) -> TensorCheck {
    let (mut max_abs, mut num, mut den, mut elem_ok) = (0f64, 0f64, 0f64, true);
    for (g, w) in got.iter().zip(want) {
        let d = (g - w).abs();
        max_abs = max_abs.max(d);
        num += d * d;
        den += w * w;
        elem_ok &= d <= OUT_TOL * (1.0 + w.abs());
    }
    let rel_l2 = if den > 0.0 { (num / den).sqrt() } else { num.sqrt() };
    let ok = got.len() == want.len() && if gradient { rel_l2 <= GRAD_TOL } else { elem_ok };
    TensorCheck { max_abs, rel_l2, ok }
}

fn flat(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
}

fn meta_usize(meta: &HashMap<String, String>, key: &str, path: &Path) -> Result<usize> {
    let v = meta.get(key).ok_or_else(|| Error::format(path, format!("metadata.{key}"), "missing"))?;
    v.trim()
        .parse()
        .map_err(|_| Error::format(path, format!("metadata.{key}"), format!("not an integer: {v}")))
}

/// The model configuration recorded in a golden file's metadata.
pub fn config_from_metadata(
    meta: &HashMap<String, String>,
    tensors: &HashMap<String, Tensor>,
    path: &Path,
) -> Result<ModelConfig> {
    let g = |k| meta_usize(meta, k, path);
    let mut cfg = ModelConfig {
        hidden: g("hidden")?,
        n_layers: g("n_layers")?,
        expand: g("expand")?,
        d_conv: g("d_conv")?,
        d_state: g("d_state")?,
        visual_channels: g("glip_channels")?,
        visual_h: g("glip_h")?,
        visual_w: g("glip_w")?,
        loc_mid: g("loc_mid")?,
        post_h1: g("post_h1")?,
        post_h2: g("post_h2")?,
        ..ModelConfig::official()
    };
    let rank = match meta.get("dt_rank") {
        Some(_) => g("dt_rank")?,
        None => match tensors.get("model_denoise.mamba_encoder.layers.0.mixer.dt_proj.weight") {
            Some(t) => t.dim(1)?,
            None => cfg.dt_rank(),
        },
    };
    if rank != cfg.dt_rank() {
        cfg.dt_rank = Some(rank);
    }
    if let Some(t) = tensors.get("model_denoise.position_embeddings.weight") {
        cfg.max_positions = t.dim(0)?;
    }
    cfg.validate().map_err(|e| Error::format(path, "metadata", e))?;
    Ok(cfg)
}

struct Golden<'a> {
    tensors: HashMap<String, Tensor>,
    path: &'a Path,
}

impl Golden<'_> {
    fn get(&self, name: &str) -> Result<&Tensor> {
        self.tensors.get(name).ok_or_else(|| Error::format(self.path, name, "reference tensor missing"))
    }
    fn values(&self, name: &str) -> Result<Vec<f32>> {
        Ok(self.get(name)?.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
    }
}

/// Loads `path`, recomputes every reference tensor with `kernels` on the CPU and compares.
pub fn run(path: &Path, kernels: Kernels) -> Result<GoldenReport> {
    run_on(path, kernels, &Device::Cpu)
}

/// Like [`run`], on `dev` (a CUDA device in a `cuda` build): the reference tensors and the
/// parameters are loaded there, the comparison reads the results back.
pub fn run_on(path: &Path, kernels: Kernels, dev: &Device) -> Result<GoldenReport> {
    let dev = dev.clone();
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.into(), source })?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| Error::format(path, "header", e.to_string()))?;
    let meta: HashMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load_buffer(&bytes, &dev)
        .map_err(|e| Error::format(path, "tensors", e.to_string()))?;
    let cfg = config_from_metadata(&meta, &tensors, path)?;
    let gold = Golden { tensors, path };
    let store = ParamStore::new(&dev, 0, true).with_kernels(kernels);
    let model = Madiff::new(&cfg, &store)?;
    store.load(&gold.tensors, path)?;

    let mut got: BTreeMap<String, (Tensor, bool)> = BTreeMap::new();
    // Schedule (f64).
    let sched = NoiseSchedule::sqrt(1000);
    for (name, v) in [
        ("betas", &sched.betas),
        ("alphas_cumprod", &sched.alphas_cumprod),
        ("posterior_variance", &sched.posterior_variance),
        ("coef1", &sched.coef1),
        ("coef2", &sched.coef2),
        ("model_log_variance", &sched.model_log_variance),
    ] {
        got.insert(format!("schedule.{name}"), (Tensor::from_vec(v.clone(), v.len(), &dev)?, false));
    }

    // Denoiser probe: output and gradients of sum(output · R).
    let x_t = Var::from_tensor(gold.get("denoise.x_t")?)?;
    let m = Var::from_tensor(gold.get("denoise.motion")?)?;
    let t = gold.values("denoise.t")?;
    let out = model.denoiser.forward(&x_t, &t, &m)?;
    let probe = out.mul(gold.get("denoise.probe")?)?.sum_all()?;
    let grads = crate::autograd::backward(&probe)?;
    got.insert("denoise.output".into(), (out.detach(), false));
    for (name, var) in store.vars() {
        if name.starts_with("model_denoise.") {
            let g = grads
                .get(var.as_tensor())
                .ok_or_else(|| Error::format(path, &name, "received no gradient"))?;
            got.insert(format!("denoise.grad.{name}"), (g.clone(), true));
        }
    }
    for (name, v) in [("x_t", &x_t), ("motion", &m)] {
        let g = grads.get(v.as_tensor()).ok_or_else(|| Error::format(path, name, "received no gradient"))?;
        got.insert(format!("denoise.grad.{name}"), (g.clone(), true));
    }

    // Encoders on the inputs (test-time motion).
    let n_valid: Vec<usize> = gold.values("input.n_valid")?.iter().map(|&v| v as usize).collect();
    let traj = gold.get("input.traj")?.clone();
    let len = traj.dim(1)?;
    let masks = Masks::new(&n_valid, len, &dev)?;
    got.insert("input.mask_obs".into(), (masks.obs.clone(), false));
    got.insert("input.mask_future".into(), (masks.future.clone(), false));
    let batch = Batch {
        traj,
        visual: gold.get("input.glip")?.clone(),
        motion: gold.get("input.motion_test")?.clone(),
        n_valid: n_valid.clone(),
    };
    let held = crate::madiff::hold_future_motion(gold.get("input.motion")?, &masks)?;
    got.insert("input.motion_test".into(), (held, false));
    let enc = model.encode(&batch, &masks)?;
    got.insert("encode.motion".into(), (enc.motion.clone(), false));
    got.insert("encode.glip".into(), (enc.visual.clone(), false));
    got.insert("encode.loc".into(), (enc.loc.clone(), false));
    got.insert("encode.latent".into(), (enc.latent.clone(), false));
    got.insert("encode.decoded_latent".into(), (model.decode(&enc.latent)?, false));

    // Sampling with the file's noise.
    let gap = meta.get("gap").map(|_| meta_usize(&meta, "gap", path)).transpose()?.unwrap_or(333);
    let steps = sched.skipped_timesteps(gap);
    let mut given = std::collections::VecDeque::new();
    given.push_back(gold.get("sample.start_noise")?.clone());
    for k in 0..steps.len() {
        given.push_back(gold.get(&format!("sample.z.{k}"))?.clone());
    }
    let opts = SampleOptions { gap, ..SampleOptions::official() };
    // The plain path: the reference tensors come from the unfactored computation.
    let pipe = SamplingPipeline { reuse: false, ..SamplingPipeline::from_options(&model, &sched, &opts) };
    let run = pipe.run(&enc, &masks, &mut GivenNoise(given))?;
    let steps_t: Vec<f32> = run.steps.iter().map(|&s| s as f32).collect();
    got.insert("sample.steps".into(), (Tensor::from_vec(steps_t.clone(), steps_t.len(), &dev)?, false));
    for (k, x) in run.states.iter().enumerate() {
        got.insert(format!("sample.x.{k}"), (x.clone(), false));
    }
    got.insert("sample.pred_traj".into(), (run.waypoints.clone(), false));

    let mut report = BTreeMap::new();
    for (name, (tensor, gradient)) in got {
        let Some(want) = gold.tensors.get(&name) else {
            continue;
        };
        let g = flat(&tensor)?;
        let w = flat(want)?;
        let mut check = compare(&g, &w, gradient);
        if tensor.dims() != want.dims() && tensor.elem_count() != want.elem_count() {
            check.ok = false;
        }
        report.insert(name, check);
    }
    // Every reference tensor must have been recomputed (weights and given inputs excepted).
    for name in gold.tensors.keys() {
        let given_input =
            name.starts_with("input.") || name.starts_with("sample.z.") || name == "sample.start_noise";
        let computed_from =
            name.starts_with("denoise.") && !name.starts_with("denoise.grad.") && name != "denoise.output";
        let weight = store.get(name).is_some();
        if !(given_input || computed_from || weight || report.contains_key(name)) {
            report.insert(name.clone(), TensorCheck { max_abs: f64::NAN, rel_l2: f64::NAN, ok: false });
        }
    }
    let ok = report.values().all(|c| c.ok);
    Ok(GoldenReport { tensors: report, ok })
}
