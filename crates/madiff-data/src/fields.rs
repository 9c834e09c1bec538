//! Typed access to fields of a parsed pickle, with errors naming the file and the field path.

use crate::error::DataError;
use crate::npy::NdArray;
use crate::pickle::Value;
use std::path::Path;

/// A field of a dict, or an error naming it.
pub(crate) fn req<'a>(v: &'a Value, file: &Path, field: &str, key: &str) -> Result<&'a Value, DataError> {
    match v {
        Value::Dict(_) => v.get(key).ok_or_else(|| DataError::field(file, join(field, key), "missing")),
        other => Err(DataError::field(file, field_or_top(field), format!("expected a dict, found {other}"))),
    }
}

/// `parent.key` (or `key` at the top level).
pub(crate) fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_owned()
    } else {
        format!("{parent}.{key}")
    }
}

fn field_or_top(field: &str) -> &str {
    if field.is_empty() {
        "(top level)"
    } else {
        field
    }
}

/// The value as an array (a list of numbers or of equal-length number lists is accepted too,
/// since some producers store plain lists).
pub(crate) fn array(v: &Value, file: &Path, field: &str) -> Result<NdArray, DataError> {
    if let Value::Array(a) = v {
        return Ok(a.clone());
    }
    let bad = || DataError::field(file, field, format!("expected an array, found {v}"));
    let items = v.as_list().ok_or_else(bad)?;
    let mut data = Vec::new();
    let mut inner: Option<Vec<usize>> = None;
    for it in items {
        let a = match it {
            Value::Array(a) => a.clone(),
            Value::List(_) | Value::Tuple(_) => array(it, file, field)?,
            x => {
                NdArray { shape: vec![], data: crate::npy::ArrayData::F64(vec![x.as_f64().ok_or_else(bad)?]) }
            }
        };
        match &inner {
            None => inner = Some(a.shape.clone()),
            Some(s) if *s != a.shape => return Err(DataError::field(file, field, "ragged nested list")),
            _ => {}
        }
        data.extend(a.to_f64());
    }
    let mut shape = vec![items.len()];
    shape.extend(inner.unwrap_or_default());
    NdArray::from_f64(shape, data).map_err(|m| DataError::field(file, field, m))
}

/// Rows of an `(N, C)` numeric array; `C` must equal `cols`. NaN or infinite values are errors.
pub(crate) fn rows_f64(v: &Value, file: &Path, field: &str, cols: usize) -> Result<Vec<Vec<f64>>, DataError> {
    let a = array(v, file, field)?;
    if a.shape.len() != 2 || a.shape[1] != cols {
        return Err(DataError::field(
            file,
            field,
            format!("expected shape (N, {cols}), found {:?}", a.shape),
        ));
    }
    let d = a.to_f64();
    if let Some(i) = d.iter().position(|x| !x.is_finite()) {
        return Err(DataError::field(file, field, format!("non-finite value at row {}", i / cols)));
    }
    Ok(d.chunks(cols).map(|c| c.to_vec()).collect())
}

/// A stack of `(N, 3, 3)` or `(N, 4, 4)` matrices as row-major `[[f64; K]; K]`.
pub(crate) fn matrices<const K: usize>(
    a: &NdArray,
    file: &Path,
    field: &str,
) -> Result<Vec<[[f64; K]; K]>, DataError> {
    if a.shape.len() != 3 || a.shape[1] != K || a.shape[2] != K {
        return Err(DataError::field(
            file,
            field,
            format!("expected shape (N, {K}, {K}), found {:?}", a.shape),
        ));
    }
    let d = a.to_f64();
    if d.iter().any(|x| !x.is_finite()) {
        return Err(DataError::field(file, field, "non-finite value"));
    }
    Ok(d.chunks(K * K)
        .map(|c| {
            let mut m = [[0.0; K]; K];
            for (r, row) in m.iter_mut().enumerate() {
                row.copy_from_slice(&c[r * K..(r + 1) * K]);
            }
            m
        })
        .collect())
}

/// A non-negative integer field.
pub(crate) fn uint(v: &Value, file: &Path, field: &str) -> Result<u64, DataError> {
    match v.as_int() {
        Some(i) if i >= 0 => Ok(i as u64),
        _ => Err(DataError::field(file, field, format!("expected a non-negative int, found {v}"))),
    }
}

/// A finite float field.
pub(crate) fn float(v: &Value, file: &Path, field: &str) -> Result<f64, DataError> {
    match v.as_f64() {
        Some(f) if f.is_finite() => Ok(f),
        _ => Err(DataError::field(file, field, format!("expected a finite number, found {v}"))),
    }
}

/// A list of non-negative integers (a list of ints or an integer array).
pub(crate) fn uint_list(v: &Value, file: &Path, field: &str) -> Result<Vec<u64>, DataError> {
    if let Value::Array(a) = v {
        let ints = a.to_i64().ok_or_else(|| DataError::field(file, field, "expected integers"))?;
        return ints
            .into_iter()
            .map(|i| u64::try_from(i).map_err(|_| DataError::field(file, field, "negative value")))
            .collect();
    }
    let items =
        v.as_list().ok_or_else(|| DataError::field(file, field, format!("expected a list, found {v}")))?;
    items.iter().enumerate().map(|(i, x)| uint(x, file, &format!("{field}[{i}]"))).collect()
}
