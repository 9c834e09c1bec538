//! The extension module `madiff._madiff`: NumPy arrays and Python values in, the plain Rust
//! layer of this crate called with the GIL released, NumPy arrays and exceptions out. The
//! public Python API (argument defaults, single clip or batch, docstrings) is the pure-Python
//! package `madiff` around it.

use crate::error::{guarded, BindError, ErrorKind};
use crate::forecaster::{ClipBatch, Forecaster, Visual};
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

// The CLI's allocator: freed tensor buffers are kept for the next forecast instead of being
// handed back to the kernel and faulted in again.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's option index of `purge_delay` (mimalloc.h, `mi_option_e`).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

pyo3::create_exception!(_madiff, MadiffError, PyException, "Every error madiff raises.");
pyo3::create_exception!(
    _madiff,
    InvalidInputError,
    MadiffError,
    "Bad input: shape, dtype, value, name or file contents."
);
pyo3::create_exception!(_madiff, ConfigError, InvalidInputError, "An invalid experiment configuration.");
pyo3::create_exception!(_madiff, MadiffIOError, MadiffError, "A file that cannot be read or written.");
pyo3::create_exception!(_madiff, ModelError, MadiffError, "The network or a checkpoint failed.");
pyo3::create_exception!(_madiff, TrainingError, MadiffError, "Training diverged.");
pyo3::create_exception!(
    _madiff,
    AssetError,
    MadiffError,
    "A downloaded asset (ONNX Runtime, hand models, ffmpeg) is missing."
);
pyo3::create_exception!(
    _madiff,
    InternalError,
    MadiffError,
    "A bug in madiff (a Rust panic caught at the boundary)."
);

fn to_py(e: BindError) -> PyErr {
    match e.kind {
        ErrorKind::InvalidInput => InvalidInputError::new_err(e.message),
        ErrorKind::Config => ConfigError::new_err(e.message),
        ErrorKind::Io => MadiffIOError::new_err(e.message),
        ErrorKind::Model => ModelError::new_err(e.message),
        ErrorKind::Training => TrainingError::new_err(e.message),
        ErrorKind::Asset => AssetError::new_err(e.message),
        ErrorKind::Internal => InternalError::new_err(e.message),
    }
}

/// Runs `f` without the GIL, panics caught, errors as exceptions.
fn run<T: Send>(py: Python<'_>, what: &str, f: impl FnOnce() -> crate::Result<T> + Send) -> PyResult<T> {
    py.detach(|| guarded(what, f)).map_err(to_py)
}

fn slice<'a, T: numpy::Element>(field: &str, a: &'a PyReadonlyArrayDyn<'_, T>) -> PyResult<&'a [T]> {
    a.as_slice().map_err(|e| InvalidInputError::new_err(format!("{field}: {e} (give a C-contiguous array)")))
}

fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data).map_err(|e| InternalError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

fn dims(field: &str, shape: &[usize], n: usize, layout: &str) -> PyResult<()> {
    if shape.len() == n {
        Ok(())
    } else {
        Err(InvalidInputError::new_err(format!("{field}: shape {shape:?}, expected {layout}")))
    }
}

/// A loaded model (see `madiff.Forecaster`).
#[pyclass(module = "madiff._madiff", name = "Forecaster", frozen)]
struct PyForecaster {
    inner: Forecaster,
}

#[pymethods]
impl PyForecaster {
    /// Loads a run folder, a checkpoint of `madiff train` or an official `.pth.tar`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf, device: String) -> PyResult<Self> {
        run(py, "Forecaster.load", || Forecaster::load(&path, &device)).map(|inner| Self { inner })
    }

    /// A freshly initialised model of an experiment file.
    #[staticmethod]
    fn from_config(py: Python<'_>, path: PathBuf, device: String) -> PyResult<Self> {
        run(py, "Forecaster.from_config", || Forecaster::from_config(&path, &device))
            .map(|inner| Self { inner })
    }

    /// Observed waypoints the model takes.
    #[getter]
    fn observed(&self) -> usize {
        self.inner.observed()
    }

    /// `none`, `maps` or `images`.
    #[getter]
    fn visual_input(&self) -> &'static str {
        self.inner.visual_input()
    }

    /// Channels of the feature maps.
    #[getter]
    fn map_channels(&self) -> usize {
        self.inner.exp.cfg.model.visual_channels
    }

    /// The experiment configuration as JSON text.
    #[getter]
    fn config_json(&self) -> String {
        self.inner.config_json()
    }

    /// The weights' file, or `None`.
    #[getter]
    fn source(&self) -> Option<String> {
        self.inner.source.as_ref().map(|p| p.display().to_string())
    }

    /// Forecasts a batch: (B, K, F, 2) samples, (B, F, 2) mean, (B, 32, 32) hotspot.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (waypoints, homographies, maps, images, samples, seed, frame_size))]
    fn forecast<'py>(
        &self,
        py: Python<'py>,
        waypoints: PyReadonlyArrayDyn<'py, f32>,
        homographies: Option<PyReadonlyArrayDyn<'py, f64>>,
        maps: Option<PyReadonlyArrayDyn<'py, f32>>,
        images: Option<PyReadonlyArrayDyn<'py, u8>>,
        samples: usize,
        seed: u64,
        frame_size: (u32, u32),
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let ws = waypoints.shape().to_vec();
        dims("waypoints", &ws, 3, "(B, T, 2)")?;
        let (b, t) = (ws[0], ws[1]);
        if ws[2] != 2 {
            return Err(InvalidInputError::new_err(format!("waypoints: shape {ws:?}, expected (B, T, 2)")));
        }
        if let Some(h) = &homographies {
            let hs = h.shape();
            if hs != [b, t, 3, 3] {
                return Err(InvalidInputError::new_err(format!(
                    "homographies: shape {hs:?}, expected ({b}, {t}, 3, 3) to match waypoints"
                )));
            }
        }
        let visual = match (&maps, &images) {
            (Some(m), _) => {
                let s = m.shape();
                if s.len() != 5 || s[0] != b || s[1] != t || s[3] != 7 || s[4] != 12 {
                    return Err(InvalidInputError::new_err(format!(
                        "features: shape {s:?}, expected ({b}, {t}, C, 7, 12) feature maps"
                    )));
                }
                Visual::Maps { data: slice("features", m)?, channels: s[2] }
            }
            (None, Some(i)) => {
                let s = i.shape();
                if s.len() != 4 || s[0] != b || s[3] != 3 {
                    return Err(InvalidInputError::new_err(format!(
                        "features: shape {s:?}, expected ({b}, H, W, 3) uint8 images"
                    )));
                }
                Visual::Images { data: slice("features", i)?, height: s[1], width: s[2] }
            }
            (None, None) => Visual::None,
        };
        let clips = ClipBatch {
            waypoints: slice("waypoints", &waypoints)?,
            batch: b,
            len: t,
            homographies: homographies.as_ref().map(|h| slice("homographies", h)).transpose()?,
            frame_size,
            visual,
        };
        let inner = &self.inner;
        let f = run(py, "Forecaster.forecast", || inner.forecast(&clips, samples, seed))?;
        let (k, fut) = (f.samples, f.future);
        Ok((
            array(py, f.trajectories, &[b, k, fut, 2])?,
            array(py, f.mean, &[b, fut, 2])?,
            array(py, f.hotspot, &[b, 32, 32])?,
        ))
    }
}

/// ADE, FDE, WDE of `madiff eval` on (N, K, F, 2) predictions and (N, F, 2) truths.
#[pyfunction]
#[pyo3(signature = (pred, truth, valid, protocol, reduction, compat))]
fn displacement<'py>(
    py: Python<'py>,
    pred: PyReadonlyArrayDyn<'py, f32>,
    truth: PyReadonlyArrayDyn<'py, f32>,
    valid: Option<PyReadonlyArrayDyn<'py, bool>>,
    protocol: String,
    reduction: String,
    compat: Vec<String>,
) -> PyResult<(f64, f64, Option<f64>)> {
    let (ps, ts) = (pred.shape().to_vec(), truth.shape().to_vec());
    let (p, t) = (slice("pred", &pred)?, slice("truth", &truth)?);
    let v = valid.as_ref().map(|v| slice("valid", v)).transpose()?;
    let o = crate::metrics::DisplacementOptions { protocol, reduction, compat };
    let d = run(py, "metrics", || crate::metrics::displacement(p, &ps, t, &ts, v, &o))?;
    Ok((d.ade, d.fde, d.wde))
}

/// SIM, AUC-Judd, NSS of a predicted hotspot (map or points) against the truth (map or points).
#[pyfunction]
#[pyo3(signature = (pred, truth, jitter_seed))]
fn hotspot<'py>(
    py: Python<'py>,
    pred: PyReadonlyArrayDyn<'py, f32>,
    truth: PyReadonlyArrayDyn<'py, f32>,
    jitter_seed: Option<u64>,
) -> PyResult<(f64, f64, f64)> {
    let p =
        crate::metrics::HeatInput::from_array("pred", slice("pred", &pred)?, pred.shape()).map_err(to_py)?;
    let g = crate::metrics::HeatInput::from_array("truth", slice("truth", &truth)?, truth.shape())
        .map_err(to_py)?;
    let s = run(py, "metrics", || Ok(crate::metrics::hotspot(&p, &g, jitter_seed)))?;
    Ok((s.sim, s.auc_j, s.nss))
}

/// The 32×32 heatmap of (M, 2) points with σ (0: OpenCV's default).
#[pyfunction]
fn heatmap<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f32>,
    sigma: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let s = points.shape().to_vec();
    if s.len() != 2 || s[1] != 2 {
        return Err(InvalidInputError::new_err(format!("points: shape {s:?}, expected (M, 2)")));
    }
    let v = slice("points", &points)?;
    crate::arrays::finite_f32("points", v).map_err(to_py)?;
    let pts = crate::arrays::points(v);
    let map = run(py, "metrics.heatmap", || Ok(crate::metrics::heatmap(&pts, sigma)))?;
    array(py, map, &[32, 32])
}

/// A split of a dataset, clips converted to dicts on access.
#[pyclass(module = "madiff._madiff", name = "ClipList", frozen, sequence)]
struct ClipList {
    clips: Vec<madiff_data::Clip>,
}

#[pymethods]
impl ClipList {
    fn __len__(&self) -> usize {
        self.clips.len()
    }

    fn __getitem__<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyDict>> {
        let n = self.clips.len() as isize;
        let i = if index < 0 { index + n } else { index };
        if i < 0 || i >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!("clip {index} of {n}")));
        }
        clip_dict(py, &self.clips[i as usize])
    }
}

fn clip_dict<'py>(py: Python<'py>, c: &madiff_data::Clip) -> PyResult<Bound<'py, PyDict>> {
    use crate::datasets::{canvas_name, frames, hand_name, homographies, Frames};
    let d = PyDict::new(py);
    let n = c.points.len();
    let flat = |p: &[[f32; 2]]| p.iter().flatten().copied().collect::<Vec<f32>>();
    d.set_item("id", &c.id)?;
    d.set_item("points", array(py, flat(&c.points), &[n, 2])?)?;
    d.set_item("point_valid", array(py, c.point_valid.clone(), &[n])?)?;
    d.set_item("n_obs", c.n_obs)?;
    d.set_item("past", array(py, flat(c.past()), &[c.past().len(), 2])?)?;
    d.set_item("future", array(py, flat(c.future()), &[c.future().len(), 2])?)?;
    d.set_item("future_valid", array(py, c.future_valid().to_vec(), &[c.future_valid().len()])?)?;
    d.set_item("frame_ids", array(py, c.frame_ids.clone(), &[c.frame_ids.len()])?)?;
    match homographies(c) {
        Some(h) => {
            d.set_item("homographies", array(py, h, &[c.homographies.as_ref().map_or(0, Vec::len), 3, 3])?)?
        }
        None => d.set_item("homographies", py.None())?,
    }
    d.set_item("frame_size", (c.frame_size.0, c.frame_size.1))?;
    d.set_item("canvas", canvas_name(c.canvas))?;
    d.set_item("hand", hand_name(c.hand))?;
    d.set_item("affordance", array(py, flat(&c.affordance), &[c.affordance.len(), 2])?)?;
    d.set_item("verb", c.verb.as_deref())?;
    match frames(c) {
        Frames::None => d.set_item("frames", py.None())?,
        Frames::Files(f) => d.set_item("frames", PyList::new(py, f)?)?,
        Frames::Video { path, frames } => {
            let v = PyDict::new(py);
            v.set_item("video", path)?;
            v.set_item("frames", frames)?;
            d.set_item("frames", v)?
        }
    }
    match &c.features {
        Some(f) => {
            let v = PyDict::new(py);
            v.set_item("path", f.path.display().to_string())?;
            v.set_item("rows", (f.frames.start, f.frames.end))?;
            d.set_item("features", v)?
        }
        None => d.set_item("features", py.None())?,
    }
    Ok(d)
}

/// The clips of one split.
#[pyfunction]
fn load_split(py: Python<'_>, format: String, root: PathBuf, split: String) -> PyResult<ClipList> {
    run(py, "datasets.load", || crate::datasets::load(&format, &root, &split)).map(|clips| ClipList { clips })
}

fn grey_image(field: &str, a: &PyReadonlyArrayDyn<'_, f32>) -> PyResult<madiff_geometry::GreyImage> {
    crate::geometry::grey(field, crate::geometry::Pixels::F32(slice(field, a)?), a.shape()).map_err(to_py)
}

fn pair_dict<'py>(py: Python<'py>, r: &madiff_geometry::PairResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("h", array(py, r.h.iter().flatten().copied().collect(), &[3, 3])?)?;
    d.set_item("inliers", r.inliers)?;
    d.set_item("matches", r.matches)?;
    d.set_item("ok", r.ok)?;
    d.set_item(
        "failure",
        r.failure.map(|f| serde_json::to_value(f).ok().and_then(|v| v.as_str().map(String::from))),
    )?;
    Ok(d)
}

/// The homography of image `b` into image `a`.
#[pyfunction]
fn homography_pair<'py>(
    py: Python<'py>,
    a: PyReadonlyArrayDyn<'py, f32>,
    b: PyReadonlyArrayDyn<'py, f32>,
    downscale: f64,
    threshold: f64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let (ia, ib) = (grey_image("a", &a)?, grey_image("b", &b)?);
    let p = crate::geometry::params(downscale, threshold, seed).map_err(to_py)?;
    let r = run(py, "homography.pair", || crate::geometry::pair(&ia, &ib, &p))?;
    pair_dict(py, &r)
}

type Stack = (Vec<[[f64; 3]; 3]>, Vec<madiff_geometry::PairReport>);

fn stack_out<'py>(
    py: Python<'py>,
    (stack, reports): Stack,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyList>)> {
    let n = stack.len();
    let h = array(py, stack.iter().flatten().flatten().copied().collect(), &[n, 3, 3])?;
    let list = PyList::empty(py);
    for r in &reports {
        let d = PyDict::new(py);
        d.set_item("frame", r.frame)?;
        d.set_item("keypoints", r.keypoints)?;
        d.set_item("matches", r.matches)?;
        d.set_item("inliers", r.inliers)?;
        d.set_item("ok", r.ok)?;
        d.set_item(
            "failure",
            r.failure.map(|f| serde_json::to_value(f).ok().and_then(|v| v.as_str().map(String::from))),
        )?;
        list.append(d)?;
    }
    Ok((h, list))
}

/// Each frame's homography into the canvas frame, from (N, H, W[, 3]) frames.
#[pyfunction]
fn homography_clip_frames<'py>(
    py: Python<'py>,
    frames: PyReadonlyArrayDyn<'py, f32>,
    canvas: String,
    downscale: f64,
    threshold: f64,
    seed: u64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyList>)> {
    let s = frames.shape().to_vec();
    if !(s.len() == 3 || (s.len() == 4 && s[3] == 3)) {
        return Err(InvalidInputError::new_err(format!(
            "video: shape {s:?}, expected (N, H, W) or (N, H, W, 3)"
        )));
    }
    let v = slice("video", &frames)?;
    let per: usize = s[1..].iter().product();
    let imgs = (0..s[0])
        .map(|i| {
            crate::geometry::grey(
                &format!("video[{i}]"),
                crate::geometry::Pixels::F32(&v[i * per..(i + 1) * per]),
                &s[1..],
            )
        })
        .collect::<crate::Result<Vec<_>>>()
        .map_err(to_py)?;
    let p = crate::geometry::params(downscale, threshold, seed).map_err(to_py)?;
    let c = crate::geometry::canvas(&canvas).map_err(to_py)?;
    let out = run(py, "homography.clip", || crate::geometry::clip(&imgs, c, &p))?;
    stack_out(py, out)
}

/// As `homography_clip_frames` on a video file, folder of frames or image.
#[pyfunction]
fn homography_clip_file<'py>(
    py: Python<'py>,
    path: PathBuf,
    canvas: String,
    downscale: f64,
    threshold: f64,
    seed: u64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyList>)> {
    let p = crate::geometry::params(downscale, threshold, seed).map_err(to_py)?;
    let c = crate::geometry::canvas(&canvas).map_err(to_py)?;
    let out = run(py, "homography.clip", || crate::geometry::clip_file(&path, c, &p))?;
    stack_out(py, out)
}

/// Hands over a video, folder or image (`hands.json` as JSON text).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn hands_track_file(
    py: Python<'_>,
    path: PathBuf,
    models: Option<PathBuf>,
    max_hands: usize,
    min_detection: f32,
    min_presence: f32,
    static_images: bool,
    device: String,
    threads: usize,
) -> PyResult<String> {
    let o = crate::hands::TrackOptions {
        models,
        max_hands,
        min_detection,
        min_presence,
        static_images,
        device,
        threads,
    };
    run(py, "hands.track", || {
        let f = crate::hands::track_file(&path, &o)?;
        serde_json::to_string(&f).map_err(|e| BindError::new(ErrorKind::Internal, e.to_string()))
    })
}

/// Hands over (N, H, W, 3) uint8 frames (`hands.json` as JSON text).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn hands_track_frames<'py>(
    py: Python<'py>,
    frames: PyReadonlyArrayDyn<'py, u8>,
    models: Option<PathBuf>,
    max_hands: usize,
    min_detection: f32,
    min_presence: f32,
    static_images: bool,
    device: String,
    threads: usize,
) -> PyResult<String> {
    let s = frames.shape().to_vec();
    if s.len() != 4 || s[3] != 3 {
        return Err(InvalidInputError::new_err(format!("frames: shape {s:?}, expected (N, H, W, 3) uint8")));
    }
    let v = slice("frames", &frames)?;
    let o = crate::hands::TrackOptions {
        models,
        max_hands,
        min_detection,
        min_presence,
        static_images,
        device,
        threads,
    };
    run(py, "hands.track", || {
        let f = crate::hands::track_frames(v, s[0], s[1], s[2], &o)?;
        serde_json::to_string(&f).map_err(|e| BindError::new(ErrorKind::Internal, e.to_string()))
    })
}

/// `madiff train` (the summary as JSON text).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn train(
    py: Python<'_>,
    config: PathBuf,
    data: PathBuf,
    out: PathBuf,
    format: String,
    resume: bool,
    progress: bool,
    device: String,
) -> PyResult<String> {
    run(py, "train", || crate::commands::train(&config, &data, &format, &out, resume, progress, &device))
}

/// `madiff eval` (the report as JSON text).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn evaluate(
    py: Python<'_>,
    checkpoint: PathBuf,
    data: PathBuf,
    split: String,
    format: String,
    samples: usize,
    best_of_k: bool,
    compat: Vec<String>,
    seed: u64,
    sampler: Option<String>,
    gap: Option<usize>,
    temperature: Option<f64>,
    device: String,
    progress: bool,
) -> PyResult<String> {
    let a = crate::commands::EvalArgs {
        split,
        format,
        samples,
        best_of_k,
        compat,
        seed,
        sampler,
        gap,
        temperature,
        device,
        progress,
    };
    run(py, "evaluate", || crate::commands::evaluate(&checkpoint, &data, &a))
}

/// `madiff synth` (the number of clips written).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn synth(
    py: Python<'_>,
    out: PathBuf,
    clips: usize,
    seed: u64,
    size: String,
    fps: f64,
    frames: usize,
    split_mix: String,
    photos: Option<PathBuf>,
) -> PyResult<usize> {
    run(py, "synth", || {
        let (width, height) = madiff_synth::parse_size(&size)?;
        let cfg = madiff_synth::SynthConfig {
            clips,
            seed,
            width,
            height,
            fps,
            frames,
            split_mix: madiff_synth::SplitMix::parse(&split_mix)?,
            photo_dir: photos,
            ..madiff_synth::SynthConfig::default()
        };
        crate::commands::synth(&out, cfg)
    })
}

/// Raises a Rust panic inside the boundary (for the tests of panic handling).
#[pyfunction]
fn _panic_for_tests(py: Python<'_>) -> PyResult<()> {
    run(py, "_panic_for_tests", || -> crate::Result<()> { panic!("deliberate panic") })
}

/// The extension module.
#[pymodule]
fn _madiff(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // SAFETY: sets one mimalloc option; called once at import, before any allocation depends on it.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MadiffError", py.get_type::<MadiffError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("MadiffIOError", py.get_type::<MadiffIOError>())?;
    m.add("ModelError", py.get_type::<ModelError>())?;
    m.add("TrainingError", py.get_type::<TrainingError>())?;
    m.add("AssetError", py.get_type::<AssetError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add_class::<PyForecaster>()?;
    m.add_class::<ClipList>()?;
    for f in [
        wrap_pyfunction!(displacement, m)?,
        wrap_pyfunction!(hotspot, m)?,
        wrap_pyfunction!(heatmap, m)?,
        wrap_pyfunction!(load_split, m)?,
        wrap_pyfunction!(homography_pair, m)?,
        wrap_pyfunction!(homography_clip_frames, m)?,
        wrap_pyfunction!(homography_clip_file, m)?,
        wrap_pyfunction!(hands_track_file, m)?,
        wrap_pyfunction!(hands_track_frames, m)?,
        wrap_pyfunction!(train, m)?,
        wrap_pyfunction!(evaluate, m)?,
        wrap_pyfunction!(synth, m)?,
        wrap_pyfunction!(_panic_for_tests, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}
