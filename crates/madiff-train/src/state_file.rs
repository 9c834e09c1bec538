//! A flat safetensors file of named f32 vectors plus string metadata (optimiser state),
//! written atomically.

use crate::error::{Result, TrainError};
use std::collections::HashMap;
use std::path::Path;

/// Writes `tensors` (1-D f32) and `meta` to `path` via a temporary file and a rename.
pub fn write(path: &Path, tensors: &[(String, &[f32])], meta: &[(&str, String)]) -> Result<()> {
    struct View(Vec<u8>, usize);
    impl safetensors::View for &View {
        fn dtype(&self) -> safetensors::Dtype {
            safetensors::Dtype::F32
        }
        fn shape(&self) -> &[usize] {
            std::slice::from_ref(&self.1)
        }
        fn data(&self) -> std::borrow::Cow<'_, [u8]> {
            std::borrow::Cow::Borrowed(&self.0)
        }
        fn data_len(&self) -> usize {
            self.0.len()
        }
    }
    let views: Vec<(String, View)> = tensors
        .iter()
        .map(|(n, v)| (n.clone(), View(v.iter().flat_map(|x| x.to_le_bytes()).collect(), v.len())))
        .collect();
    let metadata: HashMap<String, String> = meta.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    let bytes = safetensors::serialize(views.iter().map(|(n, v)| (n.as_str(), v)), Some(metadata))
        .map_err(|e| TrainError::input(path, "safetensors", e.to_string()))?;
    crate::atomic::write(path, &bytes)
}

/// Named vectors and metadata read back from [`write()`]'s format.
pub type StateFile = (Vec<(String, Vec<f32>)>, HashMap<String, String>);

/// Reads a file written by [`write()`].
pub fn read(path: &Path) -> Result<StateFile> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let bad = |e: safetensors::SafeTensorError| {
        TrainError::input(path, "safetensors", format!("not a complete safetensors file: {e}"))
    };
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(bad)?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(bad)?;
    let mut out = Vec::with_capacity(st.len());
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(TrainError::input(path, &name, "expected f32"));
        }
        let v = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        out.push((name, v));
    }
    Ok((out, header.metadata().clone().unwrap_or_default()))
}
