//! An exponential moving average of the parameters (DDPM's and diffusers' `EMAModel` practice):
//! validation, the best checkpoint and therefore `madiff eval RUN` see the averaged weights,
//! while the optimiser keeps stepping the raw ones. Off unless `optim.ema_decay > 0`.

use candle_core::Tensor;
use madiff_experiment::error::Result;
use madiff_model::params::ParamStore;

/// The averaged copy of every parameter, updated after each optimiser step.
#[derive(Debug, Clone, PartialEq)]
pub struct Ema {
    decay: f64,
    /// Updates so far (sets the warm-up of the decay).
    updates: u64,
    /// (name, values) sorted by name, as [`ParamStore::tensors`] lists them.
    shadow: Vec<(String, Vec<f32>)>,
}

impl Ema {
    /// Starts the average at the store's current values.
    pub fn new(decay: f64, store: &ParamStore) -> Result<Self> {
        let shadow = store
            .tensors()
            .into_iter()
            .map(|(n, t)| Ok((n, t.flatten_all()?.to_vec1::<f32>()?)))
            .collect::<Result<_>>()?;
        Ok(Self { decay, updates: 0, shadow })
    }

    /// An average restored from a saved state (see [`Ema::parts`]).
    pub fn from_parts(decay: f64, updates: u64, shadow: Vec<(String, Vec<f32>)>) -> Self {
        Self { decay, updates, shadow }
    }

    /// (updates, shadow values) for saving.
    pub fn parts(&self) -> (u64, &[(String, Vec<f32>)]) {
        (self.updates, &self.shadow)
    }

    /// The decay of the next update: `min(decay, (1 + n) / (10 + n))`, so the first steps, whose
    /// weights are far from trained, fade out quickly.
    fn current_decay(&self) -> f32 {
        let n = self.updates as f64;
        self.decay.min((1.0 + n) / (10.0 + n)) as f32
    }

    /// shadow ← d·shadow + (1 − d)·params.
    pub fn update(&mut self, store: &ParamStore) -> Result<()> {
        let d = self.current_decay();
        for ((name, s), (pname, t)) in self.shadow.iter_mut().zip(store.tensors()) {
            debug_assert_eq!(name, &pname);
            let p = t.flatten_all()?.to_vec1::<f32>()?;
            for (s, p) in s.iter_mut().zip(&p) {
                *s = d * *s + (1.0 - d) * p;
            }
        }
        self.updates += 1;
        Ok(())
    }

    /// Runs `f` with the averaged weights in the store, then puts the raw weights back (also
    /// when `f` fails).
    pub fn with_averaged<R>(&self, store: &ParamStore, f: impl FnOnce() -> Result<R>) -> Result<R> {
        // Copies: the store's tensors share their variables' storage.
        let raw = store.tensors().into_iter().map(|(n, t)| Ok((n, t.copy()?))).collect::<Result<Vec<_>>>()?;
        for ((name, s), (_, t)) in self.shadow.iter().zip(&raw) {
            let var = store.get(name).expect("the shadow lists the store's parameters");
            var.set(&Tensor::from_slice(s, t.shape(), t.device())?)?;
        }
        let out = f();
        for (name, t) in &raw {
            store.get(name).expect("listed above").set(t)?;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use madiff_model::params::Init;

    #[test]
    fn the_average_follows_the_parameters_and_is_swapped_back() {
        let store = ParamStore::new(&Device::Cpu, 0, true);
        let p = store.root().param("w", &[2], Init::Const(1.0)).unwrap();
        let mut ema = Ema::new(0.5, &store).unwrap();
        let var = store.get("w").unwrap();
        var.set(&Tensor::new(&[3f32, 5.0], &Device::Cpu).unwrap()).unwrap();
        // First update: d = min(0.5, 1/10) = 0.1.
        ema.update(&store).unwrap();
        let (n, shadow) = ema.parts();
        assert_eq!(n, 1);
        assert!((shadow[0].1[0] - (0.1 + 0.9 * 3.0)).abs() < 1e-6);
        assert!((shadow[0].1[1] - (0.1 + 0.9 * 5.0)).abs() < 1e-6);
        let seen = ema.with_averaged(&store, || Ok(p.to_vec1::<f32>().unwrap())).unwrap();
        assert!((seen[0] - 2.8).abs() < 1e-6, "{seen:?}");
        assert_eq!(var.as_tensor().to_vec1::<f32>().unwrap(), vec![3.0, 5.0]);
    }
}
