//! Named seed streams: every random draw of a run comes from a seed derived from the run's
//! seed and the stream's name, so that streams are independent of each other and adding one
//! never shifts another.
//!
//! | stream | draws |
//! |---|---|
//! | `init` | the model's (and backbone's) initial parameters |
//! | `shuffle` | the order of the training clips, per epoch |
//! | `timesteps` | the loss-aware timestep sampler |
//! | `noise` | the diffusion noise, per step |
//! | `augment` | the augmentation draws, per step |
//! | `validate` | the sampler's draws during validation |
//! | `goal.init`, `goal.candidate`, `goal.shuffle` | the goal detector's initialisations and order |
//! | `sample` | the sampler's draws at evaluation and prediction, per batch |

/// The seed streams of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Seeds {
    run: u64,
}

impl Seeds {
    /// The streams of a run seeded with `run`.
    pub fn new(run: u64) -> Self {
        Self { run }
    }

    /// The seed of stream `name`.
    pub fn stream(&self, name: &str) -> u64 {
        mix(mix(self.run) ^ name_hash(name))
    }

    /// The `index`-th seed of stream `name` (an epoch, a step, a batch).
    pub fn indexed(&self, name: &str, index: u64) -> u64 {
        mix(self.stream(name) ^ mix(index.wrapping_add(1)))
    }
}

/// 64-bit FNV-1a of the name's bytes.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// SplitMix64's finaliser: a bijection of u64 that spreads every input bit over the output.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_distinct_and_reproducible() {
        let s = Seeds::new(1);
        let names = ["init", "shuffle", "timesteps", "noise", "augment", "validate", "goal.init"];
        let mut seen: Vec<u64> = names.iter().map(|n| s.stream(n)).collect();
        seen.extend((0..100).map(|i| s.indexed("noise", i)));
        let mut sorted = seen.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), seen.len());
        assert_eq!(Seeds::new(1).stream("init"), s.stream("init"));
        assert_ne!(Seeds::new(2).stream("init"), s.stream("init"));
        assert_ne!(Seeds::new(2).indexed("noise", 0), s.indexed("noise", 0));
    }
}
