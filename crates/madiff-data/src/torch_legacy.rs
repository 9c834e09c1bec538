//! Legacy `torch.save` files (the format before PyTorch 1.6's zip archives), as older releases
//! and torchvision's ImageNet weights ship them.
//!
//! Layout: five pickles and then raw bytes, one after another — a magic number, the protocol
//! version (1001), a dict of system facts (`little_endian`, type sizes), the saved object itself
//! with every storage left as a persistent id `('storage', torch.<Type>Storage, key, location,
//! element count, view)`, and the list of storage keys; then, for each key in that order, the
//! element count (little-endian i64) and the elements. Tensors in the object are
//! `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, …)` calls, which the pickle
//! reader keeps as [`Value::TorchTensor`]; [`LegacyCheckpoint::tensor`] materialises one.

use crate::error::{read_bytes, DataError};
use crate::npy::{decode_raw, NdArray};
use crate::pickle::{from_prefix, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One storage's element type: its numpy type string (what [`crate::npy`] decodes) and size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Element {
    descr: &'static str,
    size: usize,
}

impl Element {
    fn from_class(class: &str) -> Option<Self> {
        let (descr, size) = match class.rsplit('.').next()? {
            "FloatStorage" => ("<f4", 4),
            "DoubleStorage" => ("<f8", 8),
            "HalfStorage" => ("<f2", 2),
            "LongStorage" => ("<i8", 8),
            "IntStorage" => ("<i4", 4),
            "ShortStorage" => ("<i2", 2),
            "CharStorage" => ("|i1", 1),
            "ByteStorage" => ("|u1", 1),
            "BoolStorage" => ("|b1", 1),
            _ => return None,
        };
        Some(Element { descr, size })
    }
}

/// A torch checkpoint read into memory: the saved object and its storages (of a legacy file, or
/// of a zip archive's parts through [`LegacyCheckpoint::from_parts`]).
pub struct LegacyCheckpoint {
    path: PathBuf,
    /// The saved object (a state dict, or a dict holding one), tensors as [`Value::TorchTensor`].
    pub object: Value,
    storages: HashMap<String, (Element, Vec<u8>)>,
}

fn invalid(path: &Path, msg: impl Into<String>) -> DataError {
    DataError::Invalid { path: path.to_path_buf(), msg: msg.into() }
}

/// Reads a legacy `torch.save` file. A zip-format file (PyTorch ≥ 1.6) is an error that says so.
pub fn read_legacy(path: &Path) -> Result<LegacyCheckpoint, DataError> {
    from_bytes(path, &read_bytes(path)?)
}

/// Parses the bytes of a legacy `torch.save` file; `path` names it in errors.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<LegacyCheckpoint, DataError> {
    if bytes.starts_with(b"PK\x03\x04") {
        return Err(invalid(path, "a zip-format torch checkpoint (PyTorch ≥ 1.6), not the legacy format"));
    }
    let mut at = 0usize;
    let mut next = |what: &str| -> Result<Value, DataError> {
        let (v, used) = from_prefix(&bytes[at..]).map_err(|e| invalid(path, format!("{what}: {e}")))?;
        at += used;
        Ok(v)
    };
    next("magic number")?;
    match next("protocol version")? {
        Value::Int(1001) => {}
        v => {
            return Err(invalid(
                path,
                format!("protocol version {v:?}, expected 1001: not a legacy torch file"),
            ))
        }
    }
    let info = next("system info")?;
    if info.get("little_endian").and_then(Value::as_bool) == Some(false) {
        return Err(invalid(path, "saved on a big-endian machine, which is not supported"));
    }
    let object = next("saved object")?;
    let keys = next("storage keys")?;
    let keys: Vec<String> = keys
        .as_list()
        .ok_or_else(|| invalid(path, "storage keys are not a list"))?
        .iter()
        .map(|k| k.as_str().map(str::to_string).ok_or_else(|| invalid(path, "a storage key is not a string")))
        .collect::<Result<_, _>>()?;
    let mut types = HashMap::new();
    collect_storages(&object, &mut types);
    let mut storages = HashMap::new();
    for key in keys {
        let elem = *types
            .get(&key)
            .ok_or_else(|| invalid(path, format!("storage {key} is listed but no tensor uses it")))?;
        let head = bytes
            .get(at..at + 8)
            .ok_or_else(|| invalid(path, format!("storage {key}: file ends before its size (truncated?)")))?;
        let n = i64::from_le_bytes(head.try_into().unwrap_or([0; 8]));
        at += 8;
        // The element count is believed only as far as the file holds the bytes.
        let left = bytes.len() - at;
        let len = usize::try_from(n)
            .ok()
            .and_then(|n| n.checked_mul(elem.size))
            .ok_or_else(|| invalid(path, format!("storage {key}: bad element count {n}")))?;
        if len > left {
            return Err(invalid(
                path,
                format!("storage {key}: file ends inside its {len} bytes ({left} left; truncated?)"),
            ));
        }
        storages.insert(key, (elem, bytes[at..at + len].to_vec()));
        at += len;
    }
    Ok(LegacyCheckpoint { path: path.to_path_buf(), object, storages })
}

/// The storage keys of every persistent id below `v` (tensors' storages), in first-use order.
pub fn storage_keys(v: &Value) -> Vec<String> {
    let mut types = HashMap::new();
    collect_storages(v, &mut types);
    let mut keys: Vec<String> = types.into_keys().collect();
    keys.sort();
    keys
}

/// Storage key → element type of every persistent id below `v`.
fn collect_storages(v: &Value, out: &mut HashMap<String, Element>) {
    match v {
        Value::Persistent(id) => {
            if let Some(Value::Tuple(t)) = Some(id.as_ref()) {
                if let (Some(Value::Unknown(class)), Some(Value::Str(key))) = (t.get(1), t.get(2)) {
                    if let Some(e) = Element::from_class(class) {
                        out.insert(key.clone(), e);
                    }
                }
            }
        }
        Value::TorchTensor { storage, .. } => collect_storages(storage, out),
        Value::List(items) | Value::Tuple(items) => items.iter().for_each(|x| collect_storages(x, out)),
        Value::Dict(items) => items.iter().for_each(|(k, x)| {
            collect_storages(k, out);
            collect_storages(x, out);
        }),
        _ => {}
    }
}

impl LegacyCheckpoint {
    /// A checkpoint from a saved object and the raw bytes of its storages by key, as a
    /// zip-format `torch.save` archive holds them (`data.pkl` and `data/<key>`): each storage's
    /// element type comes from the persistent ids of `object`. A storage no tensor uses, or one
    /// whose length is not a whole number of elements, is an error naming it.
    pub fn from_parts(
        path: &Path,
        object: Value,
        storages: impl IntoIterator<Item = (String, Vec<u8>)>,
    ) -> Result<Self, DataError> {
        let mut types = HashMap::new();
        collect_storages(&object, &mut types);
        let mut out = HashMap::new();
        for (key, raw) in storages {
            let elem =
                *types.get(&key).ok_or_else(|| invalid(path, format!("storage {key}: no tensor uses it")))?;
            if raw.len() % elem.size != 0 {
                return Err(invalid(
                    path,
                    format!(
                        "storage {key}: {} bytes is not a whole number of {}-byte elements",
                        raw.len(),
                        elem.size
                    ),
                ));
            }
            out.insert(key, (elem, raw));
        }
        Ok(LegacyCheckpoint { path: path.to_path_buf(), object, storages: out })
    }

    /// The file it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Materialises a [`Value::TorchTensor`] of this file (any strides, row-major result).
    pub fn tensor(&self, v: &Value) -> Result<NdArray, DataError> {
        let Value::TorchTensor { storage, offset, size, stride } = v else {
            return Err(invalid(&self.path, format!("a {} where a tensor was expected", v.type_name())));
        };
        let key = match storage.as_ref() {
            Value::Persistent(id) => match id.as_ref() {
                Value::Tuple(t) => t.get(2).and_then(Value::as_str),
                _ => None,
            },
            _ => None,
        }
        .ok_or_else(|| invalid(&self.path, "a tensor's storage id has no key"))?;
        let (elem, raw) = self
            .storages
            .get(key)
            .ok_or_else(|| invalid(&self.path, format!("storage {key} is not in the file")))?;
        let (w, count) = (elem.size, raw.len() / elem.size);
        let past = || {
            invalid(
                &self.path,
                format!("a tensor of size {size:?} reads past storage {key} ({count} elements)"),
            )
        };
        if size.len() != stride.len() {
            return Err(invalid(
                &self.path,
                format!("a tensor's size {size:?} and stride {stride:?} differ in rank"),
            ));
        }
        // Checked before anything is allocated: the element count, and the last element the view
        // reaches (offset + Σ (size − 1) · stride), which must lie inside the storage. A view of
        // more elements than its storage holds (a broadcast) is refused, so that a tensor never
        // needs more memory than the file gave its storage.
        let n = size.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or_else(past)?;
        if n > 0 {
            let last = size
                .iter()
                .zip(stride)
                .try_fold(*offset, |a, (&d, &s)| (d - 1).checked_mul(s).and_then(|x| a.checked_add(x)))
                .ok_or_else(past)?;
            if last >= count || n > count {
                return Err(past());
            }
        }
        // The view's elements gathered in row-major order over `size`, then decoded as npy data.
        let mut gathered = Vec::with_capacity(n * w);
        let mut pos = vec![0usize; size.len()];
        for _ in 0..n {
            let i = offset + pos.iter().zip(stride).map(|(p, s)| p * s).sum::<usize>();
            gathered.extend_from_slice(&raw[i * w..(i + 1) * w]);
            for d in (0..pos.len()).rev() {
                pos[d] += 1;
                if pos[d] < size[d] {
                    break;
                }
                pos[d] = 0;
            }
        }
        decode_raw(elem.descr, size, false, &gathered).map_err(|m| invalid(&self.path, m))
    }

    /// Every tensor of the saved state dict, by name in file order: the object itself when it
    /// is a dict of tensors, else its `state_dict` or `model` entry.
    pub fn state_dict(&self) -> Result<Vec<(String, NdArray)>, DataError> {
        let dict = match &self.object {
            Value::Dict(d) if d.iter().any(|(_, v)| matches!(v, Value::TorchTensor { .. })) => d.as_slice(),
            v => {
                v.get("state_dict").or_else(|| v.get("model")).and_then(Value::as_dict).ok_or_else(|| {
                    invalid(
                        &self.path,
                        "no state dict (a dict of tensors, or one under `state_dict` / `model`)",
                    )
                })?
            }
        };
        let mut out = Vec::new();
        for (k, v) in dict {
            let name = k.as_str().ok_or_else(|| invalid(&self.path, "a state-dict key is not a string"))?;
            if matches!(v, Value::TorchTensor { .. }) {
                out.push((name.to_string(), self.tensor(v)?));
            }
        }
        Ok(out)
    }
}
