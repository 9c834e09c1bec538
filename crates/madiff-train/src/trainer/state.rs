//! The training state beside the parameters (`state.safetensors`): one typed struct, saved
//! and loaded as a whole.

use madiff_experiment::error::{Result, TrainError};
use madiff_model::diffusion::LossAwareSampler;
use madiff_model::optim::AdamWState;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Metadata key of the state's scalar part inside `state.safetensors`.
const STATE_KEY: &str = "train_state";

/// A saved moving average of the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct EmaState {
    /// Updates so far.
    pub updates: u64,
    /// (name, values), sorted by name.
    pub shadow: Vec<(String, Vec<f32>)>,
}

/// Everything a resumed run needs besides the parameters.
#[derive(Debug, Clone)]
pub struct TrainState {
    /// Epochs completed.
    pub epoch: usize,
    /// The optimiser's step count and moments.
    pub optimizer: AdamWState,
    /// The loss-aware timestep sampler, with its history and generator state.
    pub sampler: LossAwareSampler,
    /// Best validation ADE so far and its epoch.
    pub best: Option<(f64, usize)>,
    /// The parameters' moving average, when `optim.ema_decay` is set.
    pub ema: Option<EmaState>,
}

/// The scalar part of [`TrainState`], stored as JSON in the file's metadata.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    epoch: usize,
    step: u64,
    sampler: LossAwareSampler,
    best: Option<(f64, usize)>,
    ema_updates: Option<u64>,
}

impl TrainState {
    /// Writes the state to `path` atomically: moments as `m.NAME` and `v.NAME`, the average as
    /// `ema.NAME`, the rest as JSON metadata.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors: Vec<(String, &[f32])> = Vec::with_capacity(self.optimizer.moments.len() * 3);
        for (name, m, v) in &self.optimizer.moments {
            tensors.push((format!("m.{name}"), m));
            tensors.push((format!("v.{name}"), v));
        }
        if let Some(e) = &self.ema {
            for (name, s) in &e.shadow {
                tensors.push((format!("ema.{name}"), s));
            }
        }
        let header = Header {
            epoch: self.epoch,
            step: self.optimizer.step,
            sampler: self.sampler.clone(),
            best: self.best,
            ema_updates: self.ema.as_ref().map(|e| e.updates),
        };
        let json = serde_json::to_string(&header)
            .map_err(|e| TrainError::input_from(path, STATE_KEY, "cannot be written", e))?;
        madiff_experiment::state_file::write(path, &tensors, &[(STATE_KEY, json)])
    }

    /// Reads a state written by [`TrainState::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let (tensors, meta) = madiff_experiment::state_file::read(path)?;
        let json =
            meta.get(STATE_KEY).ok_or_else(|| TrainError::input(path, STATE_KEY, "missing metadata"))?;
        let header: Header = serde_json::from_str(json)
            .map_err(|e| TrainError::input_from(path, STATE_KEY, "invalid training state", e))?;
        let mut moments: BTreeMap<String, (Option<Vec<f32>>, Option<Vec<f32>>)> = BTreeMap::new();
        let mut shadow: Vec<(String, Vec<f32>)> = Vec::new();
        for (name, values) in tensors {
            if let Some(n) = name.strip_prefix("ema.") {
                shadow.push((n.to_string(), values));
            } else if let Some(n) = name.strip_prefix("m.") {
                moments.entry(n.to_string()).or_default().0 = Some(values);
            } else if let Some(n) = name.strip_prefix("v.") {
                moments.entry(n.to_string()).or_default().1 = Some(values);
            } else {
                return Err(TrainError::input(path, &name, "not a tensor of the training state"));
            }
        }
        let moments = moments
            .into_iter()
            .map(|(n, (m, v))| match (m, v) {
                (Some(m), Some(v)) => Ok((n, m, v)),
                _ => Err(TrainError::input(path, &n, "first or second moment missing")),
            })
            .collect::<Result<Vec<_>>>()?;
        shadow.sort_by(|a, b| a.0.cmp(&b.0));
        let ema = match header.ema_updates {
            Some(updates) => Some(EmaState { updates, shadow }),
            None if shadow.is_empty() => None,
            None => return Err(TrainError::input(path, "ema", "averaged tensors without an update count")),
        };
        Ok(Self {
            epoch: header.epoch,
            optimizer: AdamWState { step: header.step, moments },
            sampler: header.sampler,
            best: header.best,
            ema,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_round_trips_as_a_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.safetensors");
        let mut sampler = LossAwareSampler::new(10, 3);
        let _ = sampler.sample(4);
        let state = TrainState {
            epoch: 3,
            optimizer: AdamWState {
                step: 12,
                moments: vec![
                    ("a".into(), vec![1.0, 2.0], vec![3.0, 4.0]),
                    ("b".into(), vec![5.0], vec![6.0]),
                ],
            },
            sampler,
            best: Some((0.25, 2)),
            ema: Some(EmaState {
                updates: 12,
                shadow: vec![("a".into(), vec![0.5, 0.5]), ("b".into(), vec![1.5])],
            }),
        };
        state.save(&path).unwrap();
        let back = TrainState::load(&path).unwrap();
        assert_eq!((back.epoch, back.best, &back.ema), (3, Some((0.25, 2)), &state.ema));
        assert_eq!((back.optimizer.step, &back.optimizer.moments), (12, &state.optimizer.moments));
        assert_eq!(
            serde_json::to_value(&back.sampler).unwrap(),
            serde_json::to_value(&state.sampler).unwrap()
        );
        let none = TrainState { ema: None, ..state };
        none.save(&path).unwrap();
        assert!(TrainState::load(&path).unwrap().ema.is_none());
    }
}
