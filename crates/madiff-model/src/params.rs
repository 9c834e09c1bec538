//! Named parameters: a deterministic, seeded store of candle `Var`s addressed by the official
//! PyTorch state-dict names (`model_denoise.mamba_encoder.layers.0.mixer.in_proj.weight`, …).

use crate::error::{Error, Result};
use candle_core::{DType, Device, Tensor, Var};
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::{Arc, Mutex};

/// How a parameter is initialised (the official PyTorch initialisations).
#[derive(Debug, Clone)]
pub enum Init {
    /// Every element equal to the value.
    Const(f32),
    /// U(−a, a): PyTorch's kaiming-uniform(a = √5) default for Linear/Conv is a = 1/√fan_in.
    Uniform(f32),
    /// N(0, σ²) (nn.Embedding's default is σ = 1).
    Normal(f32),
    /// Explicit values in row-major order.
    Values(Vec<f32>),
}

/// Which kernels the network's forward pass uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// The fused CPU kernels of [`crate::ops`] (default), a Mamba block with concatenated
    /// egomotion as one graph node ([`crate::ops::concat_block`]).
    Fused,
    /// The same kernels, one graph node each (the whole-block node's oracle).
    PerOp,
    /// The plain tensor-op oracle of [`crate::ops::reference`].
    Reference,
}

struct Inner {
    vars: BTreeMap<String, Var>,
    rng: StdRng,
}

/// A shared store of named, trainable parameters.
#[derive(Clone)]
pub struct ParamStore {
    inner: Arc<Mutex<Inner>>,
    device: Device,
    trainable: bool,
    kernels: Kernels,
}

impl ParamStore {
    /// An empty store whose initialisations are drawn from `seed`. With `trainable` false the
    /// modules hold detached tensors (no autograd graph is recorded: inference only).
    pub fn new(device: &Device, seed: u64, trainable: bool) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner { vars: BTreeMap::new(), rng: StdRng::seed_from_u64(seed) })),
            device: device.clone(),
            trainable,
            kernels: Kernels::Fused,
        }
    }

    /// The same store, but modules built from it use `kernels`.
    pub fn with_kernels(mut self, kernels: Kernels) -> Self {
        self.kernels = kernels;
        self
    }

    /// The root scope (no prefix).
    pub fn root(&self) -> Scope {
        Scope { store: self.clone(), prefix: String::new() }
    }

    /// The device parameters live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// All parameters, sorted by name.
    pub fn vars(&self) -> Vec<(String, Var)> {
        self.lock().vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }

    /// The parameter called `name`, if any.
    pub fn get(&self, name: &str) -> Option<Var> {
        self.lock().vars.get(name).cloned()
    }

    /// Names and shapes of every parameter (what a checkpoint for this model must hold).
    pub fn expected(&self) -> Vec<(String, Vec<usize>)> {
        self.lock().vars.iter().map(|(k, v)| (k.clone(), v.dims().to_vec())).collect()
    }

    /// Total number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.lock().vars.values().map(|v| v.elem_count()).sum()
    }

    /// Copies `tensors` into the parameters of the same names. Every parameter must be present
    /// with its exact shape; tensors under other names are ignored. Errors name `path` and the
    /// tensor at fault.
    pub fn load(&self, tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
        self.load_prefix(tensors, "", path)
    }

    /// [`Self::load`] for the parameters whose names start with `prefix` only.
    pub fn load_prefix(&self, tensors: &HashMap<String, Tensor>, prefix: &str, path: &Path) -> Result<()> {
        let inner = self.lock();
        for (name, var) in inner.vars.iter().filter(|(n, _)| n.starts_with(prefix)) {
            let t = tensors
                .get(name)
                .ok_or_else(|| Error::format(path, name, "tensor missing from the checkpoint"))?;
            if t.dims() != var.dims() {
                return Err(Error::format(
                    path,
                    name,
                    format!("shape {:?} in the file, the model expects {:?}", t.dims(), var.dims()),
                ));
            }
            let t = t.to_dtype(DType::F32)?.to_device(&self.device)?;
            let finite = t.flatten_all()?.to_vec1::<f32>()?.iter().all(|v| v.is_finite());
            if !finite {
                return Err(Error::format(path, name, "holds NaN or infinite values"));
            }
            var.set(&t)?;
        }
        Ok(())
    }

    /// Current values of every parameter, sorted by name (for saving).
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        self.lock().vars.iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect()
    }

    fn create(&self, name: String, shape: &[usize], init: &Init) -> Result<Tensor> {
        let mut inner = self.lock();
        if let Some(v) = inner.vars.get(&name) {
            if v.dims() != shape {
                return Err(Error::Config(format!("parameter {name} requested twice with different shapes")));
            }
            return Ok(self.expose(v));
        }
        let n: usize = shape.iter().product();
        let values: Vec<f32> = match init {
            Init::Const(c) => vec![*c; n],
            Init::Uniform(a) => (0..n).map(|_| inner.rng.random_range(-*a..=*a)).collect(),
            Init::Normal(s) => (0..n).map(|_| s * standard_normal(&mut inner.rng)).collect(),
            Init::Values(v) if v.len() == n => v.clone(),
            Init::Values(v) => {
                return Err(Error::Config(format!(
                    "parameter {name}: {} initial values for {n} elements",
                    v.len()
                )))
            }
        };
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, &self.device)?)?;
        let t = self.expose(&var);
        inner.vars.insert(name, var);
        Ok(t)
    }

    fn expose(&self, v: &Var) -> Tensor {
        if self.trainable {
            v.as_tensor().clone()
        } else {
            v.as_tensor().detach()
        }
    }

    /// Draws one value from the store's generator (for initialisations computed by a module).
    pub fn with_rng<R>(&self, f: impl FnOnce(&mut StdRng) -> R) -> R {
        f(&mut self.lock().rng)
    }
}

/// A strided sample of `per_tensor` of every tensor's values (and its last value), as bits: what tells weights
/// overwritten in place apart from the ones a computation was made from.
pub(crate) fn value_sample(tensors: &[&Tensor], per_tensor: usize) -> candle_core::Result<Vec<u32>> {
    let mut sample = Vec::with_capacity(tensors.len() * (per_tensor + 1));
    for t in tensors {
        crate::ops::with_data(t, "weight sample", |v| {
            let step = v.len().div_ceil(per_tensor).max(1);
            sample.extend(v.iter().step_by(step).map(|x| x.to_bits()));
            sample.extend(v.last().map(|x| x.to_bits()));
            Ok(())
        })?;
    }
    Ok(sample)
}

/// Values per weight tensor a [`WeightCache`] samples.
const CACHE_SAMPLES: usize = 64;

/// Values computed from a module's weights and kept for later calls (for up to `capacity` keys,
/// oldest dropped first) while the weights hold the values they were computed from: a strided
/// [`value_sample`] of them, which also catches weights loaded in place. Where a weight is a
/// trainable variable nothing is kept. Clones share the kept values.
#[derive(Debug, Clone)]
pub(crate) struct WeightCache<K, V> {
    kept: Arc<Mutex<Kept<K, V>>>,
    capacity: usize,
}

#[derive(Debug)]
struct Kept<K, V> {
    /// The sample of the weights the entries were computed from.
    sample: Vec<u32>,
    /// (key, value), oldest first.
    entries: Vec<(K, V)>,
}

impl<K: PartialEq, V: Clone> WeightCache<K, V> {
    /// A cache keeping the values of up to `capacity` keys.
    pub(crate) fn new(capacity: usize) -> Self {
        Self { kept: Arc::new(Mutex::new(Kept { sample: Vec::new(), entries: Vec::new() })), capacity }
    }

    /// The value kept for `key` from `weights` as they are now, or `compute()` (kept for the
    /// next call unless a weight is trainable).
    pub(crate) fn get_or(
        &self,
        weights: &[&Tensor],
        key: K,
        compute: impl FnOnce() -> candle_core::Result<V>,
    ) -> candle_core::Result<V> {
        if weights.iter().any(|w| w.is_variable()) {
            return compute();
        }
        let sample = value_sample(weights, CACHE_SAMPLES)?;
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        if kept.sample != sample {
            *kept = Kept { sample, entries: Vec::new() };
        }
        if let Some((_, v)) = kept.entries.iter().find(|(k, _)| *k == key) {
            return Ok(v.clone());
        }
        let v = compute()?;
        if kept.entries.len() >= self.capacity.max(1) {
            kept.entries.remove(0);
        }
        kept.entries.push((key, v.clone()));
        Ok(v)
    }
}

/// A standard normal draw (Box-Muller).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// A name prefix inside a [`ParamStore`], like candle's `VarBuilder::pp`.
#[derive(Clone)]
pub struct Scope {
    store: ParamStore,
    prefix: String,
}

impl Scope {
    /// The sub-scope `prefix.name`.
    pub fn pp(&self, name: impl AsRef<str>) -> Scope {
        Scope { store: self.store.clone(), prefix: self.path(name.as_ref()) }
    }

    fn path(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// The parameter `prefix.name`, created with `init` on first use.
    pub fn param(&self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        self.store.create(self.path(name), shape, &init)
    }

    /// The store behind this scope.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// Which kernels modules built from this scope use.
    pub fn kernels(&self) -> Kernels {
        self.store.kernels
    }
}
