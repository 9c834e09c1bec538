//! AdamW with per-group weight decay, updating each parameter in place in one fused pass.
//!
//! candle's CPU AdamW chains a dozen tensor ops per parameter; this one reads the gradient and
//! writes the parameter and both moments in a single loop (decoupled decay as PyTorch).
//! With the `cuda` feature, a parameter on a CUDA device is updated by the same formula in
//! `kernels/adamw.cu`, its moments kept on the device (see [`AdamW::try_state`]).

use crate::error::{Error, Result};
use candle_core::backprop::GradStore;
use candle_core::{bail, CpuStorage, InplaceOp2, Layout, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

/// AdamW hyper-parameters (PyTorch defaults except the learning rate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamWConfig {
    /// Learning rate (official 1e-4).
    pub lr: f64,
    /// β1.
    pub beta1: f64,
    /// β2.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self { lr: 1e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// One optimised parameter with its moments.
struct Slot {
    name: String,
    var: Var,
    weight_decay: f64,
    m: Vec<f32>,
    v: Vec<f32>,
    /// The moments on the parameter's CUDA device, once it took a step there (`m`, `v` are
    /// then empty: the device copy is the authoritative one).
    #[cfg(feature = "cuda")]
    gpu: Option<GpuMoments>,
}

/// First and second moments of one parameter in device memory.
#[cfg(feature = "cuda")]
struct GpuMoments {
    m: candle_core::cuda_backend::cudarc::driver::CudaSlice<f32>,
    v: candle_core::cuda_backend::cudarc::driver::CudaSlice<f32>,
    dev: candle_core::CudaDevice,
}

/// The in-place update of a parameter on a CUDA device (`kernels/adamw.cu`).
#[cfg(feature = "cuda")]
struct GpuUpdate<'a> {
    m: Mutex<&'a mut candle_core::cuda_backend::cudarc::driver::CudaSlice<f32>>,
    v: Mutex<&'a mut candle_core::cuda_backend::cudarc::driver::CudaSlice<f32>>,
    hyper: Hyper,
}

#[cfg(feature = "cuda")]
impl InplaceOp2 for GpuUpdate<'_> {
    fn name(&self) -> &'static str {
        "madiff-adamw-cuda"
    }

    fn cpu_fwd(&self, _: &mut CpuStorage, _: &Layout, _: &CpuStorage, _: &Layout) -> candle_core::Result<()> {
        bail!("adamw: the device moments belong to a CUDA parameter, got a CPU tensor")
    }

    fn cuda_fwd(
        &self,
        dst: &mut candle_core::CudaStorage,
        dl: &Layout,
        src: &candle_core::CudaStorage,
        sl: &Layout,
    ) -> candle_core::Result<()> {
        let mut m = self.m.lock().unwrap_or_else(|e| e.into_inner());
        let mut v = self.v.lock().unwrap_or_else(|e| e.into_inner());
        crate::ops::cuda_adamw::step(dst, dl, src, sl, &mut m, &mut v, self.hyper)
    }
}

/// The optimizer: parameters, their decay and their first and second moments.
pub struct AdamW {
    cfg: AdamWConfig,
    slots: Vec<Slot>,
    step: u64,
}

/// The optimizer's state, for checkpoints.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AdamWState {
    /// Steps taken.
    pub step: u64,
    /// (name, m, v) per parameter.
    pub moments: Vec<(String, Vec<f32>, Vec<f32>)>,
}

/// The scalars of one parameter's update at step t, shared by the CPU and CUDA kernels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hyper {
    pub lr: f32,
    pub decay: f32,
    pub b1: f32,
    pub b2: f32,
    /// 1 − β1 and 1 − β2, formed in f64 as PyTorch does (1 − f32(0.999) is off by 1e-5).
    pub c1: f32,
    pub c2: f32,
    /// Bias corrections 1 − β1^t and 1 − β2^t.
    pub bc1: f32,
    pub bc2: f32,
    pub eps: f32,
}

impl Hyper {
    /// The scalars for step `t` of `cfg` with weight decay `decay`.
    fn new(cfg: &AdamWConfig, decay: f64, t: i32) -> Self {
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        Self {
            lr: cfg.lr as f32,
            decay: decay as f32,
            b1: b1 as f32,
            b2: b2 as f32,
            c1: (1.0 - b1) as f32,
            c2: (1.0 - b2) as f32,
            bc1: (1.0 - b1.powi(t)) as f32,
            bc2: (1.0 - b2.powi(t)) as f32,
            eps: cfg.eps as f32,
        }
    }
}

struct Update<'a> {
    m: Mutex<&'a mut [f32]>,
    v: Mutex<&'a mut [f32]>,
    h: Hyper,
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "madiff-adamw"
    }

    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dl: &Layout,
        src: &CpuStorage,
        sl: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (dst, src) else {
            bail!("adamw: f32 parameters only")
        };
        let (Some((p0, p1)), Some((g0, g1))) = (dl.contiguous_offsets(), sl.contiguous_offsets()) else {
            bail!("adamw: contiguous tensors only")
        };
        let (p, g) = (&mut p[p0..p1], &g[g0..g1]);
        let mut m = self.m.lock().unwrap_or_else(|e| e.into_inner());
        let mut v = self.v.lock().unwrap_or_else(|e| e.into_inner());
        const CH: usize = 4096;
        p.par_chunks_mut(CH)
            .zip(g.par_chunks(CH))
            .zip(m.par_chunks_mut(CH))
            .zip(v.par_chunks_mut(CH))
            .for_each(|(((p, g), m), v)| {
                let h = &self.h;
                for i in 0..p.len() {
                    p[i] -= h.lr * h.decay * p[i];
                    m[i] = h.b1 * m[i] + h.c1 * g[i];
                    v[i] = h.b2 * v[i] + h.c2 * g[i] * g[i];
                    let mh = m[i] / h.bc1;
                    let vh = v[i] / h.bc2;
                    p[i] -= h.lr * mh / (vh.sqrt() + h.eps);
                }
            });
        Ok(())
    }
}

impl AdamW {
    /// An optimizer over `(name, var, weight_decay)` triples.
    pub fn new(params: Vec<(String, Var, f64)>, cfg: AdamWConfig) -> Self {
        let slots = params
            .into_iter()
            .map(|(name, var, weight_decay)| {
                let n = var.elem_count();
                Slot {
                    name,
                    var,
                    weight_decay,
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                    #[cfg(feature = "cuda")]
                    gpu: None,
                }
            })
            .collect();
        Self { cfg, slots, step: 0 }
    }

    /// The official grouping: no decay for `model_denoise.*`, 0.01 for every other module.
    pub fn official(vars: Vec<(String, Var)>, cfg: AdamWConfig) -> Self {
        let params = vars
            .into_iter()
            .map(|(n, v)| {
                let wd = if n.starts_with("model_denoise.") { 0.0 } else { 0.01 };
                (n, v, wd)
            })
            .collect();
        Self::new(params, cfg)
    }

    /// Sets the learning rate (for schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update from `grads`. Parameters without a gradient are left as they are (PyTorch
    /// skips them too). Returns the names of those parameters.
    pub fn step(&mut self, grads: &GradStore) -> Result<Vec<String>> {
        self.step += 1;
        let t = self.step as i32;
        let mut missing = Vec::new();
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                missing.push(s.name.clone());
                continue;
            };
            let g = g.contiguous()?;
            let hyper = Hyper::new(&self.cfg, s.weight_decay, t);
            #[cfg(feature = "cuda")]
            if let candle_core::Device::Cuda(dev) = s.var.device() {
                let gpu = match &mut s.gpu {
                    Some(gpu) => gpu,
                    none => {
                        // First step on the device: upload the (zero or restored) moments once.
                        let (m, v) = (dev.clone_htod(&s.m)?, dev.clone_htod(&s.v)?);
                        s.m = Vec::new();
                        s.v = Vec::new();
                        none.insert(GpuMoments { m, v, dev: dev.clone() })
                    }
                };
                let op = GpuUpdate { m: Mutex::new(&mut gpu.m), v: Mutex::new(&mut gpu.v), hyper };
                s.var.as_tensor().inplace_op2(&g, &op)?;
                continue;
            }
            let op = Update { m: Mutex::new(&mut s.m), v: Mutex::new(&mut s.v), h: hyper };
            s.var.as_tensor().inplace_op2(&g, &op)?;
        }
        Ok(missing)
    }

    /// The moments and step count.
    ///
    /// With the `cuda` feature, moments kept on a GPU are copied back to the host; should that
    /// copy fail, those parameters get empty moments (which [`AdamW::load_state`] rejects by
    /// size). Use [`AdamW::try_state`] to get the error instead.
    pub fn state(&self) -> AdamWState {
        #[cfg(feature = "cuda")]
        if let Ok(st) = self.try_state() {
            return st;
        }
        AdamWState {
            step: self.step,
            moments: self.slots.iter().map(|s| (s.name.clone(), s.m.clone(), s.v.clone())).collect(),
        }
    }

    /// The moments and step count, copying moments kept on a GPU back to the host.
    pub fn try_state(&self) -> Result<AdamWState> {
        let mut moments = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            #[cfg(feature = "cuda")]
            if let Some(gpu) = &s.gpu {
                moments.push((s.name.clone(), gpu.dev.clone_dtoh(&gpu.m)?, gpu.dev.clone_dtoh(&gpu.v)?));
                continue;
            }
            moments.push((s.name.clone(), s.m.clone(), s.v.clone()));
        }
        Ok(AdamWState { step: self.step, moments })
    }

    /// Restores moments saved by [`AdamW::state`]; names and sizes must match.
    pub fn load_state(&mut self, st: AdamWState) -> Result<()> {
        if st.moments.len() != self.slots.len() {
            return Err(Error::Config(format!(
                "optimizer state has {} parameters, model {}",
                st.moments.len(),
                self.slots.len()
            )));
        }
        for (s, (name, m, v)) in self.slots.iter_mut().zip(st.moments) {
            let n = s.var.elem_count();
            if s.name != name || m.len() != n || v.len() != n {
                return Err(Error::Config(format!(
                    "optimizer state for {name} does not fit parameter {}",
                    s.name
                )));
            }
            s.m = m;
            s.v = v;
            #[cfg(feature = "cuda")]
            {
                s.gpu = None; // re-uploaded from m, v at the next step
            }
        }
        self.step = st.step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    /// The fused update equals PyTorch's AdamW formula evaluated by hand in f64.
    #[test]
    fn matches_the_adamw_formula() {
        let dev = Device::Cpu;
        let p0 = [0.5f32, -1.0, 2.0];
        let var = Var::from_tensor(&Tensor::new(&p0, &dev).unwrap()).unwrap();
        let cfg = AdamWConfig { lr: 0.1, ..Default::default() };
        let mut opt = AdamW::new(vec![("w".into(), var.clone(), 0.01)], cfg);
        let (mut p, mut m, mut v) = (p0.map(|x| x as f64), [0f64; 3], [0f64; 3]);
        for step in 1..=3 {
            let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            assert!(opt.step(&grads).unwrap().is_empty());
            for i in 0..3 {
                let g = 2.0 * p[i];
                p[i] -= 0.1 * 0.01 * p[i];
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let mh = m[i] / (1.0 - 0.9f64.powi(step));
                let vh = v[i] / (1.0 - 0.999f64.powi(step));
                p[i] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
        }
        let got = var.as_tensor().to_vec1::<f32>().unwrap();
        for i in 0..3 {
            assert!((got[i] as f64 - p[i]).abs() < 1e-6, "{got:?} vs {p:?}");
        }
    }
}
