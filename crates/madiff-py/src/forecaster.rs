//! `madiff.Forecaster`: a trained run (or an official `.pth.tar`, or a fresh model from an
//! experiment file) forecasting clips given as arrays, through the code `madiff predict` runs:
//! the clip gets its future slots (`prepare::with_future_slots`), is prepared for the
//! experiment, and `predictions::predict_prepared` samples it.

use crate::arrays::{expect, finite_f32, finite_f64, matrices, points};
use crate::error::{BindError, ErrorKind, Result};
use candle_core::Device;
use madiff_data::{Canvas, Clip, FrameSource};
use madiff_experiment::config::{FeatureKind, Preset};
use madiff_experiment::predictions::predict_prepared;
use madiff_experiment::prepare::{prepare_clips, with_future_slots};
use madiff_experiment::{Experiment, TrainConfig};
use std::path::{Path, PathBuf};

/// Cells of a hotspot map's side (madiff-eval's 32×32 grid).
pub const HOTSPOT_GRID: usize = 32;

/// Cells of one visual feature map (the official 7×12 GLIP layout).
const MAP_CELLS: usize = 84;

/// A model ready to forecast.
pub struct Forecaster {
    /// The experiment: network, feature source, schedule, sampler settings.
    pub exp: Experiment,
    /// The file the weights came from (`None` for a freshly initialised model).
    pub source: Option<PathBuf>,
}

/// What the model sees besides waypoints and egomotion, one entry per clip of the batch.
#[derive(Debug, Clone, Copy)]
pub enum Visual<'a> {
    /// Nothing (runs with `features.source = "none"`).
    None,
    /// `(B, T, C, 7, 12)` feature maps, one per observed frame (runs on precomputed maps and
    /// official checkpoints).
    Maps {
        /// The values.
        data: &'a [f32],
        /// C.
        channels: usize,
    },
    /// `(B, H, W, 3)` RGB images of each clip's last observed frame (runs whose feature source
    /// reads frames: the backbone, MobileNetV2, hand features, ONNX maps).
    Images {
        /// The bytes.
        data: &'a [u8],
        /// H.
        height: usize,
        /// W.
        width: usize,
    },
}

/// A batch of observed clips as arrays.
#[derive(Debug, Clone, Copy)]
pub struct ClipBatch<'a> {
    /// `(B, T, 2)` observed waypoints, normalised `[0, 1]` coordinates of each clip's first frame.
    pub waypoints: &'a [f32],
    /// B.
    pub batch: usize,
    /// T.
    pub len: usize,
    /// `(B, T, 3, 3)` homographies of each frame into the clip's first frame (pixels); `None`:
    /// identities (a still camera).
    pub homographies: Option<&'a [f64]>,
    /// Frame size `(w, h)` in pixels (the units of the homographies).
    pub frame_size: (u32, u32),
    /// Visual input.
    pub visual: Visual<'a>,
}

/// Forecasts of a batch: K samples of F future waypoints per clip.
#[derive(Debug, Clone, PartialEq)]
pub struct Forecast {
    /// B.
    pub batch: usize,
    /// K (1 for deterministic methods).
    pub samples: usize,
    /// F.
    pub future: usize,
    /// `(B, K, F, 2)` sampled waypoints (normalised, in each clip's first frame).
    pub trajectories: Vec<f32>,
    /// `(B, F, 2)` their waypoint-wise mean.
    pub mean: Vec<f32>,
    /// `(B, 32, 32)` hotspot of each clip's samples' end points.
    pub hotspot: Vec<f32>,
}

/// Whether `path` is an official PyTorch checkpoint (a `torch.save` zip archive).
pub fn is_official(path: &Path) -> bool {
    let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    if name.ends_with(".pth.tar") || name.ends_with(".pth") || name.ends_with(".pt") {
        return true;
    }
    let mut magic = [0u8; 2];
    path.is_file()
        && std::fs::File::open(path).and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic)).is_ok()
        && &magic == b"PK"
}

impl Forecaster {
    /// Loads a run folder (`best.safetensors`, else `last.safetensors`), a checkpoint file of
    /// `madiff train`, or an official MADiff `.pth.tar` (its configuration inferred from its
    /// shapes, on precomputed feature maps, the official preset's sampler) onto `device`.
    pub fn load(path: &Path, device: &str) -> Result<Self> {
        let device = madiff_model::parse_device(device)?;
        if path.is_file() && is_official(path) {
            return Self::load_official(path, &device);
        }
        let file = madiff_experiment::runs::resolve_checkpoint(path)?;
        let (exp, _) = Experiment::load(&file, &device, false)?;
        Ok(Self { exp, source: Some(file) })
    }

    fn load_official(path: &Path, device: &Device) -> Result<Self> {
        let tensors = madiff_model::checkpoint::read_official(path)?;
        let model = madiff_model::checkpoint::infer_config(&tensors, path)?;
        let mut cfg = TrainConfig::from_preset(Preset::Official);
        cfg.model = model;
        cfg.features.source = FeatureKind::Npy;
        cfg.run.max_len = cfg.run.max_len.min(cfg.model.max_positions);
        cfg.validate(path).map_err(madiff_experiment::TrainError::from)?;
        let exp = Experiment::new(&cfg, device, false)?;
        madiff_model::checkpoint::check_against(&exp.store.expected(), &tensors, path)?;
        exp.store.load(&tensors.into_iter().collect(), path)?;
        Ok(Self { exp, source: Some(path.to_path_buf()) })
    }

    /// A freshly initialised (untrained) model of the experiment file `config` on `device`.
    pub fn from_config(config: &Path, device: &str) -> Result<Self> {
        let device = madiff_model::parse_device(device)?;
        let cfg = TrainConfig::load(config).map_err(madiff_experiment::TrainError::from)?;
        Ok(Self { exp: Experiment::new(&cfg, &device, false)?, source: None })
    }

    /// The observed waypoints the model takes: a longer past keeps its last this many.
    pub fn observed(&self) -> usize {
        madiff_experiment::prepare::observed_length(self.exp.cfg.run.max_len)
    }

    /// The visual input this model needs: `none`, `maps` or `images`.
    pub fn visual_input(&self) -> &'static str {
        match self.exp.cfg.features.source {
            FeatureKind::None => "none",
            FeatureKind::Npy => "maps",
            _ => "images",
        }
    }

    /// The experiment configuration as JSON.
    pub fn config_json(&self) -> String {
        serde_json::to_string(&self.exp.cfg).unwrap_or_else(|_| "{}".into())
    }

    /// Forecasts every clip of `clips` with `k` samples and sampling seed `seed` (the seed
    /// `madiff predict --seed` takes: the same clip and seed give the same samples).
    pub fn forecast(&self, clips: &ClipBatch<'_>, k: usize, seed: u64) -> Result<Forecast> {
        let (b, t) = (clips.batch, clips.len);
        check(self, clips, k)?;
        // Frames for a feature source that reads images: one PNG per clip, in a folder removed
        // when the forecast is done.
        let scratch = match clips.visual {
            Visual::Images { .. } => Some(Scratch::new()?),
            _ => None,
        };
        let mut built = Vec::with_capacity(b);
        for i in 0..b {
            let frames = match (&clips.visual, &scratch) {
                (Visual::Images { data, height, width }, Some(dir)) => {
                    let n = height * width * 3;
                    let img = image::RgbImage::from_raw(
                        *width as u32,
                        *height as u32,
                        data[i * n..(i + 1) * n].to_vec(),
                    )
                    .ok_or_else(|| BindError::input("features", "image buffer of the wrong size"))?;
                    let path = dir.0.join(format!("clip{i}.png"));
                    img.save(&path)
                        .map_err(|e| BindError::new(ErrorKind::Io, format!("{}: {e}", path.display())))?;
                    Some(FrameSource::Files(vec![path; t]))
                }
                _ => None,
            };
            let clip = Clip {
                id: format!("clip{i}"),
                hand: None,
                frame_size: clips.frame_size,
                points: points(&clips.waypoints[i * t * 2..(i + 1) * t * 2]),
                point_valid: vec![true; t],
                n_obs: t,
                frame_ids: (0..t as u32).collect(),
                canvas: Canvas::First,
                homographies: clips.homographies.map(|h| matrices(&h[i * t * 9..(i + 1) * t * 9])),
                features: None,
                frames,
                affordance: Vec::new(),
                verb: None,
            };
            built.push(with_future_slots(&clip, self.exp.cfg.run.max_len));
        }
        let mut popts = self.exp.prepare_options();
        let npy = popts.npy_channels.take();
        let mut prepared = prepare_clips(&built, &popts)?;
        if let (Some(c), Visual::Maps { data, .. }) = (npy, clips.visual) {
            for (i, p) in prepared.iter_mut().enumerate() {
                let per = c * MAP_CELLS;
                let clip_maps = &data[i * t * per..(i + 1) * t * per];
                // The maps of the waypoints kept (the last `n_obs` of the T observed).
                let kept = &clip_maps[(t - p.n_obs) * per..];
                p.visual = Some(window_maps(kept, per, p.n_valid, self.exp.cfg.run.max_len));
            }
        }
        let preds = predict_prepared(&self.exp, &built, &prepared, k, seed, false)?;
        drop(scratch);
        let k_out = preds.first().map_or(0, |p| p.samples.len());
        let future = preds.first().and_then(|p| p.samples.first()).map_or(0, Vec::len);
        let mut out = Forecast {
            batch: b,
            samples: k_out,
            future,
            trajectories: Vec::with_capacity(b * k_out * future * 2),
            mean: Vec::with_capacity(b * future * 2),
            hotspot: Vec::with_capacity(b * HOTSPOT_GRID * HOTSPOT_GRID),
        };
        for p in &preds {
            out.trajectories.extend(p.samples.iter().flatten().flatten());
            out.mean.extend(p.mean().iter().flatten());
            let map = madiff_experiment::figures::sample_hotspot(&p.samples, &[]);
            out.hotspot.extend(map.iter().flatten());
        }
        Ok(out)
    }
}

/// The inputs' shapes and values against what the model takes.
fn check(f: &Forecaster, c: &ClipBatch<'_>, k: usize) -> Result<()> {
    let (b, t) = (c.batch, c.len);
    if b == 0 {
        return Err(BindError::input("waypoints", "an empty batch"));
    }
    if t == 0 {
        return Err(BindError::input("waypoints", "no observed waypoint"));
    }
    if k == 0 {
        return Err(BindError::input("samples", "must be at least 1"));
    }
    if c.frame_size.0 == 0 || c.frame_size.1 == 0 {
        return Err(BindError::input(
            "frame_size",
            format!("{:?}: both sides must be positive", c.frame_size),
        ));
    }
    expect("waypoints", &[c.waypoints.len()], &[Some(b * t * 2)], "(B, T, 2)")?;
    finite_f32("waypoints", c.waypoints)?;
    if let Some(h) = c.homographies {
        expect("homographies", &[h.len()], &[Some(b * t * 9)], "(B, T, 3, 3) matching waypoints")?;
        finite_f64("homographies", h)?;
    }
    let needs = f.visual_input();
    match (needs, c.visual) {
        ("none", Visual::None) => Ok(()),
        ("maps", Visual::Maps { data, channels }) => {
            let want = f.exp.cfg.model.visual_channels;
            if channels != want {
                return Err(BindError::input(
                    "features",
                    format!("{channels} channels; this model takes (B, T, {want}, 7, 12) maps"),
                ));
            }
            expect("features", &[data.len()], &[Some(b * t * want * MAP_CELLS)], "(B, T, C, 7, 12)")?;
            finite_f32("features", data)
        }
        ("images", Visual::Images { data, height, width }) => {
            if height == 0 || width == 0 {
                return Err(BindError::input("features", "an empty image"));
            }
            expect("features", &[data.len()], &[Some(b * height * width * 3)], "(B, H, W, 3)")
        }
        (needs, got) => {
            let what = match needs {
                "none" => "no features (features=None)".to_string(),
                "maps" => format!("(T, {}, 7, 12) feature maps per clip", f.exp.cfg.model.visual_channels),
                _ => "the last observed frame of each clip as an (H, W, 3) uint8 image".to_string(),
            };
            let given = match got {
                Visual::None => "none",
                Visual::Maps { .. } => "feature maps",
                Visual::Images { .. } => "images",
            };
            Err(BindError::input(
                "features",
                format!("this model ({:?} features) takes {what}; got {given}", f.exp.cfg.features.source),
            ))
        }
    }
}

/// The `(max_len, C, 7, 12)` maps of a clip of `slots` valid slots from the maps of its
/// observed waypoints (`per` values each, in order): the last observed map is held over the
/// future slots, as the egomotion is, and the padding after them is zero.
pub fn window_maps(observed: &[f32], per: usize, slots: usize, max_len: usize) -> Vec<f32> {
    let n = observed.len() / per;
    let mut values = vec![0f32; max_len * per];
    for (j, row) in values.chunks_exact_mut(per).take(slots).enumerate() {
        let src = j.min(n.saturating_sub(1));
        row.copy_from_slice(&observed[src * per..(src + 1) * per]);
    }
    values
}

/// A scratch folder removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Self> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "madiff-py-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir)
            .map_err(|e| BindError::new(ErrorKind::Io, format!("{}: {e}", dir.display())))?;
        Ok(Self(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(dir: &Path, source: &str) -> Forecaster {
        let cfg = dir.join("tiny.toml");
        std::fs::write(
            &cfg,
            format!(
                "preset = \"small\"\n[model]\nhidden = 16\nn_layers = 1\nvisual_channels = 4\nloc_mid = 8\npost_h1 = 16\npost_h2 = 8\n[features]\nsource = \"{source}\"\n[run]\nmax_len = 12\n"
            ),
        )
        .unwrap();
        Forecaster::from_config(&cfg, "cpu").unwrap()
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("madiff-py-test-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn walk(b: usize, t: usize) -> Vec<f32> {
        (0..b * t).flat_map(|i| [0.3 + 0.01 * (i % t) as f32, 0.4]).collect()
    }

    #[test]
    fn forecasts_have_the_predict_shapes_and_repeat_with_the_seed() {
        let dir = scratch("shapes");
        let f = tiny(&dir, "none");
        assert_eq!(f.observed(), 7);
        let w = walk(2, 7);
        let clips = ClipBatch {
            waypoints: &w,
            batch: 2,
            len: 7,
            homographies: None,
            frame_size: (96, 54),
            visual: Visual::None,
        };
        let a = f.forecast(&clips, 3, 5).unwrap();
        // max_len 12, 7 observed: ⌈2/3·7⌉ = 5 future slots.
        assert_eq!((a.batch, a.samples, a.future), (2, 3, 5));
        assert_eq!(a.trajectories.len(), 2 * 3 * 5 * 2);
        assert_eq!(a.mean.len(), 2 * 5 * 2);
        assert_eq!(a.hotspot.len(), 2 * 32 * 32);
        assert!(a.trajectories.iter().all(|v| v.is_finite()));
        assert_eq!(a, f.forecast(&clips, 3, 5).unwrap());
        assert_ne!(a.trajectories, f.forecast(&clips, 3, 6).unwrap().trajectories);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn wrong_inputs_name_the_argument() {
        let dir = scratch("wrong");
        let f = tiny(&dir, "npy");
        let w = walk(1, 7);
        let mut clips = ClipBatch {
            waypoints: &w,
            batch: 1,
            len: 7,
            homographies: None,
            frame_size: (96, 54),
            visual: Visual::None,
        };
        let e = f.forecast(&clips, 2, 0).unwrap_err();
        assert!(e.message.contains("features") && e.message.contains("(T, 4, 7, 12)"), "{}", e.message);
        let maps = vec![0.1f32; 7 * 3 * 84];
        clips.visual = Visual::Maps { data: &maps, channels: 3 };
        assert!(f.forecast(&clips, 2, 0).unwrap_err().message.contains("3 channels"));
        let maps = vec![0.1f32; 7 * 4 * 84];
        clips.visual = Visual::Maps { data: &maps, channels: 4 };
        assert_eq!(f.forecast(&clips, 2, 0).unwrap().samples, 2);
        let mut bad = w.clone();
        bad[3] = f32::NAN;
        clips.waypoints = &bad;
        let e = f.forecast(&clips, 2, 0).unwrap_err();
        assert_eq!(e.kind, ErrorKind::InvalidInput);
        assert!(e.message.contains("waypoints") && e.message.contains("non-finite"), "{}", e.message);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn held_maps_fill_the_future_slots() {
        let maps: Vec<f32> = (0..3).flat_map(|i| vec![i as f32; 2]).collect();
        assert_eq!(window_maps(&maps, 2, 5, 6), vec![0., 0., 1., 1., 2., 2., 2., 2., 2., 2., 0., 0.]);
    }

    #[test]
    fn official_files_are_recognised_by_name_or_archive() {
        assert!(is_official(Path::new("x/madiff.pth.tar")));
        let fixture =
            concat!(env!("CARGO_MANIFEST_DIR"), "/../madiff-model/tests/fixtures/madiff_small.pth.tar");
        let f = Forecaster::load(Path::new(fixture), "cpu").unwrap();
        assert_eq!(f.visual_input(), "maps");
        assert_eq!(f.exp.cfg.model.visual_channels, 8);
        let e = Forecaster::load(Path::new("/nonexistent/run"), "cpu").err().expect("no run there");
        assert!(e.message.contains("/nonexistent/run"), "{}", e.message);
    }
}
