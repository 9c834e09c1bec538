//! The demo's knobs, with the embedded default as `Default`.

use candle_core::Device;
use std::path::PathBuf;

/// Knobs of the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Seed of the training world and of the first training run; the test world uses seed + 1
    /// and the other training runs seed + 1, seed + 2, …
    pub seed: u64,
    /// Training seeds: every method trains and is scored once per seed (initialisation, batch
    /// order, diffusion noise and sampling), on the same worlds with the same goal detector.
    pub seeds: usize,
    /// The synthetic world: egocentric (look-alike candidates, gaze-led head motion, hands
    /// entering and occluded, two hands, varied speeds and retargeting) or the classic table.
    pub world: madiff_synth::WorldPreset,
    /// Clips of the training world (train and val splits).
    pub train_clips: usize,
    /// Clips of the held-out world (seen and unseen test scenes).
    pub test_clips: usize,
    /// Frame size.
    pub size: (u32, u32),
    /// Frames per clip.
    pub frames: usize,
    /// Epochs per method (`None`: the base config's).
    pub epochs: Option<usize>,
    /// Methods to run (names of [`crate::methods::METHODS`]; empty = the default ones,
    /// [`crate::methods::DEFAULT_METHODS`], or all of them with `all_methods`). CVH always runs.
    pub methods: Vec<String>,
    /// Every method of [`crate::methods::METHODS`] when `methods` is empty.
    pub all_methods: bool,
    /// MADiff variants of the user's own, trained and reported beside the methods.
    pub variants: Vec<crate::methods::Variant>,
    /// Samples per clip at evaluation.
    pub samples: usize,
    /// Use the true homographies instead of estimating them (faster; for tests).
    pub true_homographies: bool,
    /// Detect keypoints on frames shrunk by this factor (speed against accuracy; the report
    /// gives the corner error it costs).
    pub homography_downscale: f64,
    /// A folder of photos used as extra table textures (a richer, different world); `None`:
    /// procedural textures only, the embedded default.
    pub photos: Option<PathBuf>,
    /// Where the models train and sample.
    pub device: Device,
    /// Progress bars.
    pub progress: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            out: PathBuf::from("madiff-demo"),
            seed: 1,
            seeds: 3,
            world: madiff_synth::WorldPreset::Egocentric,
            train_clips: 400,
            test_clips: 320,
            size: (320, 180),
            frames: 24,
            epochs: None,
            methods: Vec::new(),
            all_methods: false,
            variants: Vec::new(),
            samples: 10,
            true_homographies: false,
            homography_downscale: 2.0,
            photos: None,
            device: Device::Cpu,
            progress: true,
        }
    }
}
