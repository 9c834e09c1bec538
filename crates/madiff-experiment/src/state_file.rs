//! A flat safetensors file of named f32 tensors plus string metadata (training state, the goal
//! detector's weights), written atomically.

use crate::error::{Result, TrainError};
use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::path::Path;

struct View {
    bytes: Vec<u8>,
    shape: Vec<usize>,
}

impl safetensors::View for &View {
    fn dtype(&self) -> safetensors::Dtype {
        safetensors::Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

fn write_views(path: &Path, views: Vec<(String, View)>, meta: &[(&str, String)]) -> Result<()> {
    let metadata: HashMap<String, String> = meta.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    let bytes = safetensors::serialize(views.iter().map(|(n, v)| (n.as_str(), v)), Some(metadata))
        .map_err(|e| TrainError::input_from(path, "safetensors", "cannot be serialised", e))?;
    Ok(madiff_files::write_atomic(path, &bytes)?)
}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `tensors` (1-D f32) and `meta` to `path` via a temporary file and a rename.
pub fn write(path: &Path, tensors: &[(String, &[f32])], meta: &[(&str, String)]) -> Result<()> {
    let views =
        tensors.iter().map(|(n, v)| (n.clone(), View { bytes: le_bytes(v), shape: vec![v.len()] })).collect();
    write_views(path, views, meta)
}

/// Writes `tensors` with their shapes (as f32) and `meta` to `path`, atomically.
pub fn write_tensors(path: &Path, tensors: &[(String, Tensor)], meta: &[(&str, String)]) -> Result<()> {
    let views = tensors
        .iter()
        .map(|(n, t)| {
            let v = t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            Ok((n.clone(), View { bytes: le_bytes(&v), shape: t.dims().to_vec() }))
        })
        .collect::<Result<Vec<_>>>()?;
    write_views(path, views, meta)
}

/// Named vectors and metadata read back from [`write()`]'s format.
pub type StateFile = (Vec<(String, Vec<f32>)>, HashMap<String, String>);

/// Reads every tensor of `path` as (name, shape, values), and the metadata.
fn read_raw(path: &Path) -> Result<(Vec<(String, Vec<usize>, Vec<f32>)>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let bad = |e: safetensors::SafeTensorError| {
        TrainError::input_from(path, "safetensors", "not a complete safetensors file", e)
    };
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(bad)?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(bad)?;
    let mut out = Vec::with_capacity(st.len());
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(TrainError::input(path, &name, "expected f32"));
        }
        let v = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        out.push((name, view.shape().to_vec(), v));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok((out, header.metadata().clone().unwrap_or_default()))
}

/// Reads a file written by [`write()`] (tensors flattened, sorted by name).
pub fn read(path: &Path) -> Result<StateFile> {
    let (raw, meta) = read_raw(path)?;
    Ok((raw.into_iter().map(|(n, _, v)| (n, v)).collect(), meta))
}

/// Reads a file written by [`write_tensors`] onto `device` (sorted by name).
pub fn read_tensors(
    path: &Path,
    device: &Device,
) -> Result<(Vec<(String, Tensor)>, HashMap<String, String>)> {
    let (raw, meta) = read_raw(path)?;
    let tensors = raw
        .into_iter()
        .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape, device)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok((tensors, meta))
}
