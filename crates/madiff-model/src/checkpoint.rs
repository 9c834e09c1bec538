//! Checkpoints: official MADiff PyTorch `.pth.tar` files, inferring a [`ModelConfig`] from their
//! shapes, and this crate's own format (safetensors with the configuration in its metadata).
//!
//! Tensor names are the official state-dict names prefixed with the module they belong to and
//! without the DDP `module.` prefix, e.g. `model_denoise.mamba_encoder.layers.0.mixer.A_log` or
//! `glip_encoder.conv1x1.weight`: exactly the names of the golden file
//! `golden/madiff_small.safetensors` at the repository root.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use safetensors::tensor::{Dtype, SafeTensors, View};

use crate::config::{ModelConfig, MotionFusion, ScanDirection};
use crate::error::{Error, Result};

/// The six learned modules of an official checkpoint, in the order of the official checkpoint
/// dict. Module `m` is stored under the key `<m>_state_dict`, and its tensors are named
/// `<m>.<state-dict name>` by [`read_official`].
pub const OFFICIAL_MODULES: [&str; 6] =
    ["pre_encoder", "model_denoise", "post_encoder", "motion_encoder", "loc_encoder", "glip_encoder"];

/// Safetensors metadata key that holds the [`ModelConfig`] (as JSON) in this crate's checkpoints.
pub const CONFIG_KEY: &str = "madiff_config";

/// Non-parameter buffers of the official state dicts, dropped by [`read_official`].
const DROPPED_BUFFERS: [&str; 1] = ["model_denoise.position_ids"];

/// Reads the learned weights of an official MADiff checkpoint (`torch.save` zip format).
///
/// The file is the dict written by the official training script, with the keys `epoch`,
/// `<module>_state_dict` for each of the [`OFFICIAL_MODULES`] and `optimizer`. Every tensor of
/// the six state dicts is returned as f32 on the CPU, named `<module>.<name>` where `<name>` is
/// the state-dict name without a leading DDP `module.`; the int64 buffer
/// `model_denoise.position_ids` is dropped. The result is sorted by name. The epoch and the
/// optimizer state are ignored.
///
/// # Errors
/// [`Error::Io`] if the file cannot be opened; [`Error::Format`] naming the file and the key or
/// tensor at fault if it is not a readable PyTorch zip checkpoint (wrong format, truncated), if
/// a state-dict key is missing or holds no tensors, or if a tensor cannot be read.
pub fn read_official(path: &Path) -> Result<Vec<(String, Tensor)>> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    official_from_bytes(&bytes, path)
}

/// [`read_official`] on the bytes of a checkpoint; `path` names it in errors.
///
/// The archive is read by this crate: its `…/data.pkl` through `madiff_data`'s pickle machine
/// (which bounds nesting, values and lengths by the input) and the storages `…/data/<key>` the
/// six state dicts use, each tensor checked against its storage before it is materialised.
///
/// # Errors
/// As [`read_official`].
pub fn official_from_bytes(bytes: &[u8], path: &Path) -> Result<Vec<(String, Tensor)>> {
    let not_pth = |e: String| {
        Error::format(
            path,
            "archive",
            format!("not a readable PyTorch checkpoint (zip archive with a pickled dict): {e}"),
        )
    };
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| not_pth(e.to_string()))?;
    let names: Vec<String> = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| not_pth(e.to_string()))?;
    let pickle_name = names
        .into_iter()
        .find(|n| n.ends_with("data.pkl"))
        .ok_or_else(|| not_pth("no `data.pkl` in the archive".into()))?;
    let prefix = pickle_name.strip_suffix("data.pkl").unwrap_or_default().to_owned();
    let pickle = read_entry(&mut zip, &pickle_name, bytes.len()).map_err(not_pth)?;
    let object =
        madiff_data::pickle::from_bytes(&pickle).map_err(|e| not_pth(format!("{pickle_name}: {e}")))?;

    // The six state dicts in order, each with the storages it uses (not the optimizer's).
    let mut out: Vec<(String, Tensor)> = Vec::new();
    let mut seen: HashSet<String> = HashSet::new();
    for module in OFFICIAL_MODULES {
        let key = format!("{module}_state_dict");
        let dict = object.get(&key).ok_or_else(|| {
            Error::format(path, &key, "state dict missing or unreadable: key not in the checkpoint")
        })?;
        let items = dict.as_dict().ok_or_else(|| {
            Error::format(
                path,
                &key,
                format!("state dict missing or unreadable: a {}, not a dict", dict.type_name()),
            )
        })?;
        let mut tensors: Vec<(&str, &madiff_data::Value)> = items
            .iter()
            .filter(|(_, v)| matches!(v, madiff_data::Value::TorchTensor { .. }))
            .filter_map(|(k, v)| Some((k.as_str()?, v)))
            .collect();
        if tensors.is_empty() {
            return Err(Error::format(path, &key, "state dict holds no tensors"));
        }
        tensors.sort_by(|a, b| a.0.cmp(b.0));
        let mut storages = Vec::new();
        for k in madiff_data::torch_legacy::storage_keys(dict) {
            let name = format!("{prefix}data/{k}");
            let raw = read_entry(&mut zip, &name, bytes.len())
                .map_err(|e| Error::format(path, &key, format!("a tensor's storage: {e}")))?;
            storages.push((k, raw));
        }
        let ck = madiff_data::torch_legacy::LegacyCheckpoint::from_parts(path, dict.clone(), storages)
            .map_err(|e| Error::format(path, &key, e.to_string()))?;
        for (name, value) in tensors {
            let local = name.strip_prefix("module.").unwrap_or(name);
            let full = format!("{module}.{local}");
            if DROPPED_BUFFERS.contains(&full.as_str()) {
                continue;
            }
            if !seen.insert(full.clone()) {
                return Err(Error::format(
                    path,
                    &full,
                    format!("present twice in `{key}` (with and without the `module.` prefix)"),
                ));
            }
            let cannot = |e: String| {
                Error::format(path, &full, format!("cannot read tensor `{name}` of `{key}`: {e}"))
            };
            let array = ck.tensor(value).map_err(|e| cannot(e.to_string()))?;
            let tensor = Tensor::from_vec(array.to_f32(), array.shape.clone(), &Device::Cpu)
                .map_err(|e| cannot(e.to_string()))?;
            out.push((full, tensor));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// The bytes of one archive entry. `torch.save` stores its entries uncompressed, so an entry
/// never holds more bytes than the archive, whatever its header claims.
fn read_entry(
    zip: &mut zip::ZipArchive<std::io::Cursor<&[u8]>>,
    name: &str,
    limit: usize,
) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read;
    let limit = limit as u64;
    let mut entry = zip.by_name(name).map_err(|e| format!("entry `{name}`: {e}"))?;
    let mut out = Vec::new();
    entry.by_ref().take(limit + 1).read_to_end(&mut out).map_err(|e| format!("entry `{name}`: {e}"))?;
    if out.len() as u64 > limit {
        return Err(format!("entry `{name}` holds more bytes than the archive"));
    }
    Ok(out)
}

/// Shapes of a tensor list by name, for [`infer_config`].
struct Shapes<'a> {
    shapes: HashMap<&'a str, &'a [usize]>,
    path: &'a Path,
}

impl<'a> Shapes<'a> {
    fn new(tensors: &'a [(String, Tensor)], path: &'a Path) -> Self {
        let shapes = tensors.iter().map(|(n, t)| (n.as_str(), t.dims())).collect();
        Self { shapes, path }
    }

    /// Size of dimension `i` of tensor `name`; errors name the tensor.
    fn dim(&self, name: &str, i: usize) -> Result<usize> {
        let shape = self.shapes.get(name).ok_or_else(|| Error::format(self.path, name, "missing tensor"))?;
        shape
            .get(i)
            .copied()
            .ok_or_else(|| Error::format(self.path, name, format!("shape {shape:?} has no dimension {i}")))
    }

    fn error(&self, name: &str, msg: impl Into<String>) -> Error {
        Error::format(self.path, name, msg)
    }
}

/// Infers every [`ModelConfig`] field from the shapes of a checkpoint's tensors (named as
/// [`read_official`] names them); `path` is only used in error messages.
///
/// * `hidden` = length of `model_denoise.LayerNorm.weight`; `n_layers` = number of
///   `model_denoise.mamba_encoder.layers.<i>.norm.weight` (indices must be 0…n−1);
///   `d_model` = length of layer 0's `norm.weight`.
/// * `motion_fusion`: `Concat` if d_model = 2·hidden; if d_model = hidden, `Sum` when a
///   motion encoder is present and `None` (ablation v1, which has no motion encoder) otherwise.
/// * From layer 0's mixer: `expand` = (rows of `in_proj.weight` / 2) / d_model, `d_conv` =
///   dim 2 of `conv1d.weight`, `d_state` = dim 1 of `A_log`, `dt_rank` = dim 1 of
///   `dt_proj.weight` (kept as `Some` only when it differs from ceil(d_model/16)).
/// * `visual_channels` = dim 1 of `glip_encoder.conv1x1.weight`; the cell count c = dim 1 of
///   `glip_encoder.feat_embed.0.weight` gives `visual_h` = 7, `visual_w` = c/7 when 7 divides c,
///   else 1 × c.
/// * `loc_mid` = rows of `loc_encoder.fc1.weight`; `post_h1`, `post_h2` = rows of
///   `post_encoder.feat_embed.0.weight` and `.1.weight`; `max_positions` = rows of
///   `model_denoise.position_embeddings.weight`.
/// * `scan` = `Bidirectional` if any tensor name ends in `mixer.A_b_log`, else `Forward`;
///   `rms_eps` = `ln_eps` = 1e-5 (not stored in checkpoints).
///
/// This reads only the shapes it needs; use [`check_against`] to verify a whole tensor list.
///
/// # Errors
/// [`Error::Format`] naming the file and the tensor that is missing or has an inconsistent
/// shape, or the field `config` if the inferred configuration is unusable.
pub fn infer_config(tensors: &[(String, Tensor)], path: &Path) -> Result<ModelConfig> {
    let s = Shapes::new(tensors, path);
    let ln = "model_denoise.LayerNorm.weight";
    let hidden = s.dim(ln, 0)?;
    if hidden == 0 {
        return Err(s.error(ln, "empty tensor (hidden width 0)"));
    }

    let layer_prefix = "model_denoise.mamba_encoder.layers.";
    let mut layers: Vec<usize> = tensors
        .iter()
        .filter_map(|(n, _)| n.strip_prefix(layer_prefix)?.strip_suffix(".norm.weight")?.parse().ok())
        .collect();
    layers.sort_unstable();
    layers.dedup();
    if let Some(missing) = (0..layers.len()).find(|&i| layers[i] != i) {
        return Err(s.error(
            &format!("{layer_prefix}{missing}.norm.weight"),
            format!("missing tensor (layers present: {layers:?})"),
        ));
    }
    let n_layers = layers.len();
    let l0 = format!("{layer_prefix}0.");
    let norm = format!("{l0}norm.weight");
    let d_model = s.dim(&norm, 0)?;

    let motion_fusion = if d_model == 2 * hidden {
        MotionFusion::Concat
    } else if d_model == hidden {
        if tensors.iter().any(|(n, _)| n.starts_with("motion_encoder.")) {
            MotionFusion::Sum
        } else {
            MotionFusion::None
        }
    } else {
        return Err(
            s.error(&norm, format!("width {d_model} is neither the hidden width {hidden} nor twice it"))
        );
    };

    let in_proj = format!("{l0}mixer.in_proj.weight");
    let in_rows = s.dim(&in_proj, 0)?;
    if in_rows == 0 || in_rows % 2 != 0 || (in_rows / 2) % d_model != 0 {
        return Err(
            s.error(&in_proj, format!("{in_rows} rows is not 2·expand·d_model for d_model {d_model}"))
        );
    }
    let expand = in_rows / 2 / d_model;
    let d_conv = s.dim(&format!("{l0}mixer.conv1d.weight"), 2)?;
    let d_state = s.dim(&format!("{l0}mixer.A_log"), 1)?;
    let rank = s.dim(&format!("{l0}mixer.dt_proj.weight"), 1)?;
    let dt_rank = (rank != d_model.div_ceil(16)).then_some(rank);

    let visual_channels = s.dim("glip_encoder.conv1x1.weight", 1)?;
    let cells = s.dim("glip_encoder.feat_embed.0.weight", 1)?;
    let (visual_h, visual_w) = if cells % 7 == 0 { (7, cells / 7) } else { (1, cells) };
    let loc_mid = s.dim("loc_encoder.fc1.weight", 0)?;
    let post_h1 = s.dim("post_encoder.feat_embed.0.weight", 0)?;
    let post_h2 = s.dim("post_encoder.feat_embed.1.weight", 0)?;
    let max_positions = s.dim("model_denoise.position_embeddings.weight", 0)?;
    let scan = if tensors.iter().any(|(n, _)| n.ends_with("mixer.A_b_log")) {
        ScanDirection::Bidirectional
    } else {
        ScanDirection::Forward
    };

    let config = ModelConfig {
        hidden,
        n_layers,
        expand,
        d_conv,
        d_state,
        dt_rank,
        visual_channels,
        visual_h,
        visual_w,
        loc_mid,
        post_h1,
        post_h2,
        max_positions,
        scan,
        motion_fusion,
        rms_eps: 1e-5,
        ln_eps: 1e-5,
        ..ModelConfig::official() // official files: Mamba denoiser, visual input
    };
    config.validate().map_err(|msg| Error::format(path, "config", msg))?;
    Ok(config)
}

/// An f32 tensor's little-endian bytes, as a safetensors view.
struct F32Bytes {
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for &F32Bytes {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Saves `tensors` and `config` in this crate's checkpoint format, atomically.
///
/// The file is a safetensors file with every tensor converted to f32, and metadata holding
/// `config` as JSON under [`CONFIG_KEY`] (`madiff_config`) plus every `extra` entry (free-form
/// strings such as the epoch or the source of the weights). It is written to a temporary file in
/// the same directory, flushed to disk and renamed over `path`, so that readers see either the
/// old file or the complete new one, and no temporary file is left behind on failure.
///
/// # Errors
/// [`Error::Config`] if `config` is invalid or `extra` uses the reserved key [`CONFIG_KEY`];
/// [`Error::Format`] naming a duplicate tensor name or a tensor that cannot be converted;
/// [`Error::Io`] if writing fails.
pub fn save(
    path: &Path,
    tensors: &[(String, Tensor)],
    config: &ModelConfig,
    extra: &BTreeMap<String, String>,
) -> Result<()> {
    config.validate().map_err(Error::Config)?;
    if extra.contains_key(CONFIG_KEY) {
        return Err(Error::Config(format!(
            "checkpoint metadata key `{CONFIG_KEY}` is reserved for the model configuration"
        )));
    }
    let mut metadata: HashMap<String, String> = extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let json = serde_json::to_string(config).map_err(|e| Error::Config(e.to_string()))?;
    metadata.insert(CONFIG_KEY.to_string(), json);

    let mut seen = HashSet::new();
    let mut data: Vec<(&str, F32Bytes)> = Vec::with_capacity(tensors.len());
    for (name, tensor) in tensors {
        if !seen.insert(name.as_str()) {
            return Err(Error::format(path, name, "duplicate tensor name"));
        }
        let cannot =
            |e: candle_core::Error| Error::format(path, name, format!("cannot convert tensor to f32: {e}"));
        let values: Vec<f32> =
            tensor.to_dtype(DType::F32).and_then(|t| t.flatten_all()?.to_vec1()).map_err(cannot)?;
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        data.push((name.as_str(), F32Bytes { shape: tensor.dims().to_vec(), bytes }));
    }

    let io = |source| Error::Io { path: path.to_path_buf(), source };
    let file = madiff_files::AtomicFile::new(path).map_err(io)?;
    let views = data.iter().map(|(n, b)| (*n, b));
    safetensors::serialize_to_file(views, Some(metadata), file.path()).map_err(|e| match e {
        safetensors::SafeTensorError::IoError(source) => Error::Io { path: path.to_path_buf(), source },
        other => Error::format(path, "safetensors", other.to_string()),
    })?;
    file.commit(true).map_err(io)?;
    // Make the rename itself durable (best effort: not every file system supports it).
    #[cfg(unix)]
    if let Some(dir) = path.parent() {
        let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// What [`load`] returns: the configuration, the tensors sorted by name, and the metadata
/// entries other than [`CONFIG_KEY`] (the `extra` given to [`save`]).
pub type Loaded = (ModelConfig, Vec<(String, Tensor)>, BTreeMap<String, String>);

/// Loads a checkpoint written by [`save`]: its configuration, its tensors (f32 on
/// [`Device::Cpu`], sorted by name) and the other metadata entries.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Format`] naming the file and the field:
/// `safetensors` for a truncated or malformed file, [`CONFIG_KEY`] for missing or invalid
/// configuration metadata, or the tensor's name for a tensor that is not f32.
pub fn load(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    load_bytes(&bytes, path)
}

/// [`load`] on the bytes of a checkpoint; `path` names it in errors.
///
/// # Errors
/// As [`load`], less the I/O error.
pub fn load_bytes(bytes: &[u8], path: &Path) -> Result<Loaded> {
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::format(path, "safetensors", format!("not a complete safetensors file: {e}")))?;
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| Error::format(path, "safetensors", format!("not a complete safetensors file: {e}")))?;

    let mut extra: BTreeMap<String, String> =
        header.metadata().clone().unwrap_or_default().into_iter().collect();
    let json = extra.remove(CONFIG_KEY).ok_or_else(|| {
        Error::format(path, CONFIG_KEY, "missing from the metadata (not a madiff-model checkpoint)")
    })?;
    let config: ModelConfig = serde_json::from_str(&json)
        .map_err(|e| Error::format(path, CONFIG_KEY, format!("invalid model configuration: {e}")))?;
    config.validate().map_err(|msg| Error::format(path, CONFIG_KEY, msg))?;

    let mut tensors = Vec::with_capacity(st.len());
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(Error::format(path, &name, format!("dtype {:?}, expected F32", view.dtype())));
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let tensor = Tensor::from_vec(values, view.shape(), &Device::Cpu)
            .map_err(|e| Error::format(path, &name, e.to_string()))?;
        tensors.push((name, tensor));
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    Ok((config, tensors, extra))
}

/// Checks that `found` holds exactly the `expected` tensors (name and shape); `path` is only
/// used in error messages.
///
/// # Errors
/// [`Error::Format`] naming, in this order of precedence: the first expected tensor (in the
/// order of `expected`) that is missing or has another shape (both shapes are given), or else
/// the first unexpected tensor of `found` (the message counts and lists the others).
pub fn check_against(
    expected: &[(String, Vec<usize>)],
    found: &[(String, Tensor)],
    path: &Path,
) -> Result<()> {
    let found_shapes: HashMap<&str, &[usize]> = found.iter().map(|(n, t)| (n.as_str(), t.dims())).collect();
    for (name, shape) in expected {
        match found_shapes.get(name.as_str()) {
            None => {
                return Err(Error::format(path, name, format!("missing tensor (expected shape {shape:?})")))
            }
            Some(&got) if got != shape.as_slice() => {
                return Err(Error::format(path, name, format!("shape {got:?}, expected {shape:?}")))
            }
            Some(_) => {}
        }
    }
    let expected_names: HashSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    let extras: Vec<&str> =
        found.iter().map(|(n, _)| n.as_str()).filter(|n| !expected_names.contains(n)).collect();
    if let Some(first) = extras.first() {
        let msg = if extras.len() == 1 {
            "unexpected tensor (not part of this model)".to_string()
        } else {
            let shown: Vec<&str> = extras.iter().take(8).copied().collect();
            format!(
                "unexpected tensor (not part of this model); {} unexpected in all: {}{}",
                extras.len(),
                shown.join(", "),
                if extras.len() > shown.len() { ", …" } else { "" }
            )
        };
        return Err(Error::format(path, *first, msg));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicU64, Ordering};

    const GOLDEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../golden/madiff_small.safetensors");
    const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/madiff_small.pth.tar");
    const FIXTURE_MISSING: &str =
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/madiff_small_missing_module.pth.tar");
    const FIXTURE_SHORT: &str =
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/madiff_small_short_storage.pth.tar");

    /// A directory removed when dropped.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            static N: AtomicU64 = AtomicU64::new(0);
            let n = N.fetch_add(1, Ordering::Relaxed);
            let dir =
                std::env::temp_dir().join(format!("madiff-checkpoint-{tag}-{}-{n}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }
        fn path(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }
        fn entries(&self) -> Vec<String> {
            let mut v: Vec<String> = std::fs::read_dir(&self.0)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// The golden file's module weights, sorted by name.
    fn golden_weights() -> Vec<(String, Tensor)> {
        let all = candle_core::safetensors::load(GOLDEN, &Device::Cpu).unwrap();
        let mut v: Vec<(String, Tensor)> = all
            .into_iter()
            .filter(|(n, _)| OFFICIAL_MODULES.iter().any(|m| n.starts_with(&format!("{m}."))))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
    }

    fn assert_same(a: &[(String, Tensor)], b: &[(String, Tensor)]) {
        let na: Vec<&str> = a.iter().map(|(n, _)| n.as_str()).collect();
        let nb: Vec<&str> = b.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(na, nb);
        for ((name, x), (_, y)) in a.iter().zip(b) {
            assert_eq!(x.dtype(), DType::F32, "{name}");
            assert_eq!(x.dims(), y.dims(), "{name}");
            assert!(bits(x) == bits(y), "{name}: values differ");
        }
    }

    fn shapes(tensors: &[(String, Tensor)]) -> Vec<(String, Vec<usize>)> {
        tensors.iter().map(|(n, t)| (n.clone(), t.dims().to_vec())).collect()
    }

    fn zeros(name: &str, shape: &[usize]) -> (String, Tensor) {
        (name.to_string(), Tensor::zeros(shape, DType::F32, &Device::Cpu).unwrap())
    }

    fn err_string<T: std::fmt::Debug>(r: Result<T>) -> String {
        r.unwrap_err().to_string()
    }

    #[test]
    fn official_fixture_matches_golden_bit_for_bit() {
        let read = read_official(Path::new(FIXTURE)).unwrap();
        let golden = golden_weights();
        assert_eq!(golden.len(), 39);
        assert_same(&read, &golden);
        let names: HashSet<&str> = read.iter().map(|(n, _)| n.as_str()).collect();
        for name in [
            "model_denoise.mamba_encoder.layers.0.mixer.in_proj.weight",
            "glip_encoder.conv1x1.weight",
            "loc_encoder.fc1.bias",
            "pre_encoder.feat_embed.0.weight",
            "post_encoder.feat_embed.2.weight",
            "motion_encoder.feat_embed.0.weight",
        ] {
            assert!(names.contains(name), "{name}");
        }
        assert!(!names.iter().any(|n| n.contains("position_ids") || n.contains("module.")));
        assert!(!names.iter().any(|n| n.contains("_metadata")));
    }

    #[test]
    fn infer_config_of_the_small_fixture() {
        let path = Path::new(FIXTURE);
        let c = infer_config(&read_official(path).unwrap(), path).unwrap();
        assert_eq!(c.hidden, 32);
        assert_eq!(c.n_layers, 2);
        assert_eq!((c.expand, c.d_conv, c.d_state), (2, 4, 16));
        assert_eq!(c.dt_rank, None);
        assert_eq!(c.dt_rank(), 4);
        assert_eq!((c.visual_channels, c.visual_h, c.visual_w), (8, 7, 12));
        assert_eq!((c.loc_mid, c.post_h1, c.post_h2), (16, 16, 8));
        assert_eq!(c.max_positions, 1000);
        assert_eq!(c.scan, ScanDirection::Forward);
        assert_eq!(c.motion_fusion, MotionFusion::Concat);
        assert_eq!(c, ModelConfig::small());
        // The golden file's own weights give the same configuration.
        assert_eq!(infer_config(&golden_weights(), Path::new(GOLDEN)).unwrap(), c);
    }

    #[test]
    fn infer_config_variants_and_errors() {
        let path = Path::new("variant.pth.tar");
        let base = golden_weights();

        // A custom Δ rank, a backward branch and no motion concatenation.
        let mut v: Vec<(String, Tensor)> = base
            .iter()
            .filter(|(n, _)| !n.contains("layers.1."))
            .map(|(n, t)| {
                if n.ends_with("layers.0.mixer.dt_proj.weight") {
                    zeros(n, &[128, 7])
                } else {
                    (n.clone(), t.clone())
                }
            })
            .collect();
        v.push(zeros("model_denoise.mamba_encoder.layers.0.mixer.A_b_log", &[128, 16]));
        let c = infer_config(&v, path).unwrap();
        assert_eq!((c.n_layers, c.dt_rank, c.scan), (1, Some(7), ScanDirection::Bidirectional));

        let narrow: Vec<(String, Tensor)> = base
            .iter()
            .map(|(n, t)| {
                if n.ends_with(".norm.weight") {
                    zeros(n, &[32])
                } else if n.ends_with("mixer.in_proj.weight") {
                    zeros(n, &[128, 32])
                } else {
                    (n.clone(), t.clone())
                }
            })
            .collect();
        let c = infer_config(&narrow, path).unwrap();
        assert_eq!((c.motion_fusion, c.expand, c.dt_rank), (MotionFusion::Sum, 2, Some(4)));
        let odd: Vec<_> =
            narrow
                .iter()
                .map(|(n, t)| {
                    if n.ends_with("layers.0.norm.weight") {
                        zeros(n, &[48])
                    } else {
                        (n.clone(), t.clone())
                    }
                })
                .collect();
        let e = err_string(infer_config(&odd, path));
        assert!(e.contains("layers.0.norm.weight") && e.contains("48"), "{e}");

        // Missing tensors are named.
        for missing in [
            "model_denoise.LayerNorm.weight",
            "model_denoise.mamba_encoder.layers.0.mixer.A_log",
            "glip_encoder.feat_embed.0.weight",
            "post_encoder.feat_embed.1.weight",
            "model_denoise.position_embeddings.weight",
            "model_denoise.mamba_encoder.layers.0.norm.weight",
        ] {
            let v: Vec<_> = base.iter().filter(|(n, _)| n != missing).cloned().collect();
            let e = err_string(infer_config(&v, path));
            assert!(e.contains(missing) && e.contains("variant.pth.tar"), "{missing}: {e}");
        }
        // A wrong-rank tensor is named too.
        let v: Vec<_> = base
            .iter()
            .map(|(n, t)| {
                if n.ends_with("layers.0.mixer.conv1d.weight") {
                    zeros(n, &[128, 4])
                } else {
                    (n.clone(), t.clone())
                }
            })
            .collect();
        let e = err_string(infer_config(&v, path));
        assert!(e.contains("layers.0.mixer.conv1d.weight"), "{e}");
    }

    #[test]
    fn save_load_roundtrip_is_exact_and_atomic() {
        let dir = TempDir::new("roundtrip");
        let path = dir.path("small.safetensors");
        let tensors = read_official(Path::new(FIXTURE)).unwrap();
        let config = ModelConfig::small();
        let mut extra = BTreeMap::new();
        extra.insert("epoch".to_string(), "100".to_string());
        extra.insert("source".to_string(), "madiff_small.pth.tar".to_string());

        save(&path, &tensors, &config, &extra).unwrap();
        assert_eq!(dir.entries(), vec!["small.safetensors".to_string()]);
        let (c, t, e) = load(&path).unwrap();
        assert_eq!(c, config);
        assert_eq!(e, extra);
        assert_same(&t, &tensors);
        assert!(t.iter().all(|(_, x)| matches!(x.device(), Device::Cpu)));

        // Overwriting works and still leaves no temporary file; non-f32 input is stored as f32.
        let mut other = config.clone();
        other.dt_rank = Some(5);
        let f64s = vec![("a.b".to_string(), Tensor::new(&[1.5f64, -2.0], &Device::Cpu).unwrap())];
        save(&path, &f64s, &other, &BTreeMap::new()).unwrap();
        assert_eq!(dir.entries(), vec!["small.safetensors".to_string()]);
        let (c, t, e) = load(&path).unwrap();
        assert_eq!((c, e.len()), (other, 0));
        assert_eq!(t[0].1.to_vec1::<f32>().unwrap(), vec![1.5, -2.0]);
    }

    #[test]
    fn failed_saves_leave_nothing_behind() {
        let dir = TempDir::new("failed");
        let path = dir.path("x.safetensors");
        let t = vec![zeros("w", &[2])];
        let mut extra = BTreeMap::new();
        extra.insert(CONFIG_KEY.to_string(), "{}".to_string());
        let e = err_string(save(&path, &t, &ModelConfig::small(), &extra));
        assert!(e.contains(CONFIG_KEY), "{e}");
        let dup = vec![zeros("w", &[2]), zeros("w", &[3])];
        let e = err_string(save(&path, &dup, &ModelConfig::small(), &BTreeMap::new()));
        assert!(e.contains("x.safetensors") && e.contains("duplicate"), "{e}");
        let bad = ModelConfig { hidden: 0, ..ModelConfig::small() };
        assert!(save(&path, &t, &bad, &BTreeMap::new()).is_err());
        assert!(dir.entries().is_empty(), "{:?}", dir.entries());

        let nowhere = dir.path("no/such/dir/x.safetensors");
        let e = err_string(save(&nowhere, &t, &ModelConfig::small(), &BTreeMap::new()));
        assert!(e.contains("no/such/dir/x.safetensors"), "{e}");
        assert!(dir.entries().is_empty(), "{:?}", dir.entries());
    }

    #[test]
    fn load_rejects_damaged_or_foreign_files() {
        let dir = TempDir::new("load");
        let good = dir.path("good.safetensors");
        let t = vec![zeros("w", &[4, 3]), zeros("b", &[3])];
        save(&good, &t, &ModelConfig::small(), &BTreeMap::new()).unwrap();
        let bytes = std::fs::read(&good).unwrap();

        for (i, keep) in [0, 5, 8, 40, bytes.len() / 2, bytes.len() - 1].into_iter().enumerate() {
            let p = dir.path(&format!("cut{i}.safetensors"));
            std::fs::write(&p, &bytes[..keep]).unwrap();
            let e = err_string(load(&p));
            assert!(e.contains(&format!("cut{i}.safetensors")), "{keep} bytes kept: {e}");
        }
        let p = dir.path("garbage.safetensors");
        std::fs::write(&p, b"this is not a safetensors file at all, just text").unwrap();
        assert!(err_string(load(&p)).contains("garbage.safetensors"));
        let e = err_string(load(&dir.path("absent.safetensors")));
        assert!(e.contains("absent.safetensors"), "{e}");

        // Plain safetensors without our metadata, with bad metadata, and with an f64 tensor.
        let data = [0u8; 8];
        let view = safetensors::tensor::TensorView::new(Dtype::F32, vec![2], &data).unwrap();
        let write = |name: &str, meta: Option<HashMap<String, String>>, dtype: Dtype| {
            let p = dir.path(name);
            let v = safetensors::tensor::TensorView::new(dtype, vec![64 / dtype.bitsize()], &data).unwrap();
            safetensors::serialize_to_file([("w", view.clone()), ("v", v)], meta, &p).unwrap();
            p
        };
        let p = write("plain.safetensors", None, Dtype::F32);
        let e = err_string(load(&p));
        assert!(e.contains("plain.safetensors") && e.contains(CONFIG_KEY), "{e}");
        let bad = HashMap::from([(CONFIG_KEY.to_string(), "{\"hidden\": 3}".to_string())]);
        let p = write("badmeta.safetensors", Some(bad), Dtype::F32);
        let e = err_string(load(&p));
        assert!(e.contains("badmeta.safetensors") && e.contains(CONFIG_KEY), "{e}");
        let json = serde_json::to_string(&ModelConfig::small()).unwrap();
        let ok = HashMap::from([(CONFIG_KEY.to_string(), json)]);
        let p = write("f64.safetensors", Some(ok), Dtype::F64);
        let e = err_string(load(&p));
        assert!(e.contains("f64.safetensors") && e.contains(": v:") && e.contains("F64"), "{e}");
    }

    #[test]
    fn read_official_rejects_damaged_files() {
        let dir = TempDir::new("pth");
        let bytes = std::fs::read(FIXTURE).unwrap();
        for (i, keep) in [0, 100, bytes.len() / 2, bytes.len() - 10].into_iter().enumerate() {
            let p = dir.path(&format!("cut{i}.pth.tar"));
            std::fs::write(&p, &bytes[..keep]).unwrap();
            let e = err_string(read_official(&p));
            assert!(e.contains(&format!("cut{i}.pth.tar")), "{keep} bytes kept: {e}");
        }
        let p = dir.path("garbage.pth.tar");
        std::fs::write(&p, vec![0x42u8; 4096]).unwrap();
        assert!(err_string(read_official(&p)).contains("garbage.pth.tar"));
        // Our own format is not an official checkpoint.
        let p = dir.path("ours.safetensors");
        save(&p, &[zeros("w", &[2])], &ModelConfig::small(), &BTreeMap::new()).unwrap();
        assert!(err_string(read_official(&p)).contains("ours.safetensors"));
        let e = err_string(read_official(&dir.path("absent.pth.tar")));
        assert!(e.contains("absent.pth.tar"), "{e}");

        let e = err_string(read_official(Path::new(FIXTURE_MISSING)));
        assert!(
            e.contains("madiff_small_missing_module.pth.tar") && e.contains("model_denoise_state_dict"),
            "{e}"
        );
        let e = err_string(read_official(Path::new(FIXTURE_SHORT)));
        assert!(
            e.contains("madiff_small_short_storage.pth.tar") && e.contains("pre_encoder.feat_embed.0.bias"),
            "{e}"
        );
    }

    #[test]
    fn check_against_catches_missing_extra_and_misshapen() {
        let path = Path::new("ckpt.safetensors");
        let found = golden_weights();
        let expected = shapes(&found);
        check_against(&expected, &found, path).unwrap();

        let missing: Vec<_> = found[1..].to_vec();
        let e = err_string(check_against(&expected, &missing, path));
        assert!(e.contains("ckpt.safetensors") && e.contains(&found[0].0) && e.contains("missing"), "{e}");

        let mut extra = found.clone();
        extra.push(zeros("model_denoise.bogus", &[3]));
        extra.push(zeros("model_denoise.bogus2", &[3]));
        let e = err_string(check_against(&expected, &extra, path));
        assert!(e.contains("model_denoise.bogus") && e.contains("unexpected") && e.contains("2"), "{e}");

        let name = "model_denoise.mamba_encoder.layers.1.mixer.A_log";
        let misshapen: Vec<_> = found
            .iter()
            .map(|(n, t)| if n == name { zeros(n, &[128, 8]) } else { (n.clone(), t.clone()) })
            .collect();
        let e = err_string(check_against(&expected, &misshapen, path));
        assert!(e.contains(name) && e.contains("[128, 8]") && e.contains("[128, 16]"), "{e}");
    }
}
