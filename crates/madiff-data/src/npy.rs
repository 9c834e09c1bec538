//! numpy arrays: the in-memory [`NdArray`] (shared with the pickle reader) and the `.npy` file
//! format, versions 1.0, 2.0 and 3.0 (numpy's `format.py` documentation: magic `\x93NUMPY`,
//! major, minor, a little-endian u16 (v1) or u32 (v2, v3) header length, then a Python dict
//! literal `{'descr': '<f4', 'fortran_order': False, 'shape': (40, 2), }` padded with spaces and
//! a final `\n`, then the raw data).

use crate::error::{read_bytes, DataError};
use madiff_files::atomic::write_atomic;
use std::path::Path;

/// The element data of an array, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub enum ArrayData {
    /// `float32` (also `float16`, widened).
    F32(Vec<f32>),
    /// `float64`.
    F64(Vec<f64>),
    /// `int64` (also `uint32`, and `uint64` values that fit).
    I64(Vec<i64>),
    /// `int32` (also `int8`, `int16`, `uint16`).
    I32(Vec<i32>),
    /// `uint8`.
    U8(Vec<u8>),
    /// `bool`.
    Bool(Vec<bool>),
}

impl ArrayData {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            ArrayData::F32(v) => v.len(),
            ArrayData::F64(v) => v.len(),
            ArrayData::I64(v) => v.len(),
            ArrayData::I32(v) => v.len(),
            ArrayData::U8(v) => v.len(),
            ArrayData::Bool(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// numpy's dtype name (`float32`, …).
    pub fn dtype_name(&self) -> &'static str {
        match self {
            ArrayData::F32(_) => "float32",
            ArrayData::F64(_) => "float64",
            ArrayData::I64(_) => "int64",
            ArrayData::I32(_) => "int32",
            ArrayData::U8(_) => "uint8",
            ArrayData::Bool(_) => "bool",
        }
    }

    /// The little-endian numpy descriptor (`<f4`, `|u1`, …) and element size.
    fn descr(&self) -> (&'static str, usize) {
        match self {
            ArrayData::F32(_) => ("<f4", 4),
            ArrayData::F64(_) => ("<f8", 8),
            ArrayData::I64(_) => ("<i8", 8),
            ArrayData::I32(_) => ("<i4", 4),
            ArrayData::U8(_) => ("|u1", 1),
            ArrayData::Bool(_) => ("|b1", 1),
        }
    }

    /// The elements as little-endian bytes.
    fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            ArrayData::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ArrayData::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ArrayData::I64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ArrayData::I32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ArrayData::U8(v) => v.clone(),
            ArrayData::Bool(v) => v.iter().map(|&b| b as u8).collect(),
        }
    }
}

/// An n-dimensional array: a shape and C-order element data (`data.len() == shape.product()`).
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Extent of every axis (empty for a 0-d array).
    pub shape: Vec<usize>,
    /// The elements, row-major.
    pub data: ArrayData,
}

impl NdArray {
    /// An array of `shape` from `data`, checking that the element count matches.
    pub fn new(shape: Vec<usize>, data: ArrayData) -> Result<Self, String> {
        let n = element_count(&shape).ok_or("shape overflows")?;
        if n != data.len() {
            return Err(format!("shape {shape:?} needs {n} elements, data has {}", data.len()));
        }
        Ok(NdArray { shape, data })
    }

    /// A float32 array.
    pub fn from_f32(shape: Vec<usize>, data: Vec<f32>) -> Result<Self, String> {
        Self::new(shape, ArrayData::F32(data))
    }

    /// A float64 array.
    pub fn from_f64(shape: Vec<usize>, data: Vec<f64>) -> Result<Self, String> {
        Self::new(shape, ArrayData::F64(data))
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The elements converted to `f32` (booleans as 0/1).
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            ArrayData::F32(v) => v.clone(),
            ArrayData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I64(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::I32(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::U8(v) => v.iter().map(|&x| x as f32).collect(),
            ArrayData::Bool(v) => v.iter().map(|&x| x as u8 as f32).collect(),
        }
    }

    /// The elements converted to `f64` (booleans as 0/1).
    pub fn to_f64(&self) -> Vec<f64> {
        match &self.data {
            ArrayData::F32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::F64(v) => v.clone(),
            ArrayData::I64(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::I32(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::U8(v) => v.iter().map(|&x| x as f64).collect(),
            ArrayData::Bool(v) => v.iter().map(|&x| x as u8 as f64).collect(),
        }
    }

    /// The elements as booleans (numbers: non-zero is true).
    pub fn to_bool(&self) -> Vec<bool> {
        match &self.data {
            ArrayData::Bool(v) => v.clone(),
            _ => self.to_f64().iter().map(|&x| x != 0.0).collect(),
        }
    }

    /// The elements as `i64` if the array has an integer or boolean dtype.
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        match &self.data {
            ArrayData::I64(v) => Some(v.clone()),
            ArrayData::I32(v) => Some(v.iter().map(|&x| x as i64).collect()),
            ArrayData::U8(v) => Some(v.iter().map(|&x| x as i64).collect()),
            ArrayData::Bool(v) => Some(v.iter().map(|&x| x as i64).collect()),
            _ => None,
        }
    }
}

fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// Decode raw element bytes of a numpy dtype into an [`NdArray`] (shared by `.npy` and pickle).
///
/// `descr` is a numpy type string (`<f4`, `>i8`, `|b1`, `f8`, `=u2`; no prefix means native
/// little-endian); `fortran` says the bytes are in column-major order.
pub(crate) fn decode_raw(descr: &str, shape: &[usize], fortran: bool, raw: &[u8]) -> Result<NdArray, String> {
    let (big, code) = match descr.as_bytes().first() {
        Some(b'<') | Some(b'=') | Some(b'|') => (false, &descr[1..]),
        Some(b'>') => (true, &descr[1..]),
        _ => (false, descr),
    };
    let n = element_count(shape).ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let size: usize = match code.get(1..).and_then(|s| s.parse().ok()) {
        Some(s) => s,
        None => return Err(format!("unsupported dtype `{descr}`")),
    };
    let need = n.checked_mul(size).ok_or_else(|| format!("shape {shape:?} overflows"))?;
    if raw.len() != need {
        return Err(format!(
            "dtype `{descr}` with shape {shape:?} needs {need} data bytes, found {}",
            raw.len()
        ));
    }
    /// Decode fixed-size words; the little-endian branch is a plain loop the compiler vectorises.
    fn words<const N: usize, T>(raw: &[u8], big: bool, f: impl Fn([u8; N]) -> T) -> Vec<T> {
        let chunk = |c: &[u8]| -> [u8; N] { c.try_into().unwrap_or([0; N]) };
        if big {
            raw.chunks_exact(N)
                .map(|c| {
                    let mut a = chunk(c);
                    a.reverse();
                    f(a)
                })
                .collect()
        } else {
            raw.chunks_exact(N).map(|c| f(chunk(c))).collect()
        }
    }
    let data = match code {
        "f4" => ArrayData::F32(words::<4, _>(raw, big, f32::from_le_bytes)),
        "f8" => ArrayData::F64(words::<8, _>(raw, big, f64::from_le_bytes)),
        "f2" => ArrayData::F32(words::<2, _>(raw, big, |w| f16_to_f32(u16::from_le_bytes(w)))),
        "i8" => ArrayData::I64(words::<8, _>(raw, big, i64::from_le_bytes)),
        "i4" => ArrayData::I32(words::<4, _>(raw, big, i32::from_le_bytes)),
        "i2" => ArrayData::I32(words::<2, _>(raw, big, |w| i16::from_le_bytes(w) as i32)),
        "i1" => ArrayData::I32(raw.iter().map(|&b| b as i8 as i32).collect()),
        "u1" => ArrayData::U8(raw.to_vec()),
        "u2" => ArrayData::I32(words::<2, _>(raw, big, |w| u16::from_le_bytes(w) as i32)),
        "u4" => ArrayData::I64(words::<4, _>(raw, big, |w| u32::from_le_bytes(w) as i64)),
        "u8" => {
            let v = words::<8, _>(raw, big, u64::from_le_bytes);
            if let Some(x) = v.iter().find(|&&x| i64::try_from(x).is_err()) {
                return Err(format!("uint64 value {x} does not fit int64"));
            }
            ArrayData::I64(v.into_iter().map(|x| x as i64).collect())
        }
        "b1" => ArrayData::Bool(raw.iter().map(|&b| b != 0).collect()),
        _ => return Err(format!("unsupported dtype `{descr}`")),
    };
    let mut arr = NdArray { shape: shape.to_vec(), data };
    if fortran && shape.len() > 1 {
        arr = fortran_to_c(arr);
    }
    Ok(arr)
}

/// Reorder column-major elements into row-major order.
fn fortran_to_c(arr: NdArray) -> NdArray {
    let shape = arr.shape.clone();
    let n = arr.len();
    // For each C-order index, the matching Fortran-order offset.
    let mut perm = Vec::with_capacity(n);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        let mut off = 0;
        let mut stride = 1;
        for (i, &d) in shape.iter().enumerate() {
            off += idx[i] * stride;
            stride *= d;
        }
        perm.push(off);
        for i in (0..shape.len()).rev() {
            idx[i] += 1;
            if idx[i] < shape[i] {
                break;
            }
            idx[i] = 0;
        }
    }
    fn gather<T: Copy>(v: &[T], perm: &[usize]) -> Vec<T> {
        perm.iter().map(|&p| v[p]).collect()
    }
    let data = match &arr.data {
        ArrayData::F32(v) => ArrayData::F32(gather(v, &perm)),
        ArrayData::F64(v) => ArrayData::F64(gather(v, &perm)),
        ArrayData::I64(v) => ArrayData::I64(gather(v, &perm)),
        ArrayData::I32(v) => ArrayData::I32(gather(v, &perm)),
        ArrayData::U8(v) => ArrayData::U8(gather(v, &perm)),
        ArrayData::Bool(v) => ArrayData::Bool(gather(v, &perm)),
    };
    NdArray { shape, data }
}

/// IEEE 754 half → single precision.
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: value = f · 2^-24.
            let v = f as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 112) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

/// The parsed `.npy` header dict.
struct Header {
    descr: String,
    fortran: bool,
    shape: Vec<usize>,
}

/// The header of an `.npy` file: where its data starts and what it holds.
fn header_of(bytes: &[u8]) -> Result<(Header, usize), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not an .npy file (magic `\\x93NUMPY` missing)".into());
    }
    let major = bytes[6];
    let (hlen, start): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header length".into());
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(format!("unsupported format version {v}.{}", bytes[7])),
    };
    let end = start.checked_add(hlen).filter(|&e| e <= bytes.len()).ok_or("truncated header")?;
    let text = std::str::from_utf8(&bytes[start..end]).map_err(|_| "header is not UTF-8")?;
    if major < 3 && !text.is_ascii() {
        return Err("header of a version 1/2 file is not ASCII".into());
    }
    Ok((parse_header(text)?, end))
}

/// Parse an `.npy` file's bytes.
pub fn from_bytes(bytes: &[u8]) -> Result<NdArray, String> {
    let (h, end) = header_of(bytes)?;
    decode_raw(&h.descr, &h.shape, h.fortran, &bytes[end..])
}

/// Shape and dtype descriptor of an `.npy` file, reading only its header (for large feature
/// files that are opened lazily). Checks that the file is long enough for the data.
pub fn read_shape(path: &Path) -> Result<(Vec<usize>, String), DataError> {
    use std::io::Read;
    let bad = |msg: String| DataError::Npy { path: path.to_path_buf(), msg };
    let mut f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut head = vec![0u8; 12];
    let n = f.read(&mut head).map_err(|e| DataError::io(path, e))?;
    head.truncate(n);
    let hlen = match head.get(6) {
        Some(1) if n >= 10 => u16::from_le_bytes([head[8], head[9]]) as usize + 10,
        Some(2 | 3) if n >= 12 => u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize + 12,
        _ => return Err(bad("not an .npy file or unsupported version".into())),
    };
    if hlen > 1 << 24 {
        return Err(bad(format!("header of {hlen} bytes is implausibly large")));
    }
    let mut rest = vec![0u8; hlen.saturating_sub(head.len())];
    f.read_exact(&mut rest).map_err(|_| bad("truncated header".into()))?;
    head.extend_from_slice(&rest);
    let (h, end) = header_of(&head).map_err(bad)?;
    let code = h.descr.trim_start_matches(['<', '>', '=', '|']);
    let size: usize = code
        .get(1..)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(format!("unsupported dtype `{}`", h.descr)))?;
    let need = element_count(&h.shape)
        .and_then(|c| c.checked_mul(size))
        .ok_or_else(|| bad("shape overflows".into()))?;
    let len = f.metadata().map_err(|e| DataError::io(path, e))?.len() as usize;
    if len < end + need {
        return Err(bad(format!("shape {:?} needs {need} data bytes, file has {}", h.shape, len - end)));
    }
    Ok((h.shape, h.descr))
}

/// Parse the header dict literal.
fn parse_header(text: &str) -> Result<Header, String> {
    let mut p = Lit { s: text.as_bytes(), i: 0 };
    p.ws();
    p.expect(b'{')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        p.ws();
        if p.eat(b'}') {
            break;
        }
        let key = p.string()?;
        p.ws();
        p.expect(b':')?;
        p.ws();
        match key.as_str() {
            "descr" => {
                if p.peek() != Some(b'\'') && p.peek() != Some(b'"') {
                    return Err("header field `descr`: structured dtypes are not supported".into());
                }
                descr = Some(p.string()?)
            }
            "fortran_order" => {
                fortran = Some(p.boolean().map_err(|e| format!("header field `fortran_order`: {e}"))?)
            }
            "shape" => shape = Some(p.int_tuple().map_err(|e| format!("header field `shape`: {e}"))?),
            k => return Err(format!("header: unknown key `{k}`")),
        }
        p.ws();
        if !p.eat(b',') {
            p.ws();
            p.expect(b'}')?;
            break;
        }
    }
    Ok(Header {
        descr: descr.ok_or("header field `descr` missing")?,
        fortran: fortran.ok_or("header field `fortran_order` missing")?,
        shape: shape.ok_or("header field `shape` missing")?,
    })
}

/// A cursor over a Python literal.
struct Lit<'a> {
    s: &'a [u8],
    i: usize,
}

impl Lit<'_> {
    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }
    fn ws(&mut self) {
        while matches!(self.peek(), Some(b' ' | b'\n' | b'\t' | b'\r')) {
            self.i += 1;
        }
    }
    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn expect(&mut self, c: u8) -> Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("header: expected `{}` at offset {}", c as char, self.i))
        }
    }
    fn string(&mut self) -> Result<String, String> {
        let q = self
            .peek()
            .filter(|&c| c == b'\'' || c == b'"')
            .ok_or_else(|| format!("header: expected a string at offset {}", self.i))?;
        self.i += 1;
        let start = self.i;
        while let Some(c) = self.peek() {
            if c == q {
                let s = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                return Ok(s);
            }
            self.i += 1;
        }
        Err("header: unterminated string".into())
    }
    fn boolean(&mut self) -> Result<bool, String> {
        if self.s[self.i..].starts_with(b"True") {
            self.i += 4;
            Ok(true)
        } else if self.s[self.i..].starts_with(b"False") {
            self.i += 5;
            Ok(false)
        } else {
            Err("expected True or False".into())
        }
    }
    fn int_tuple(&mut self) -> Result<Vec<usize>, String> {
        self.expect(b'(')?;
        let mut v = Vec::new();
        loop {
            self.ws();
            if self.eat(b')') {
                return Ok(v);
            }
            let start = self.i;
            while matches!(self.peek(), Some(b'0'..=b'9')) {
                self.i += 1;
            }
            let txt = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
            v.push(txt.parse().map_err(|_| format!("expected a non-negative integer at offset {start}"))?);
            self.ws();
            if self.eat(b'L') {
                self.ws();
            }
            if !self.eat(b',') {
                self.ws();
                self.expect(b')')?;
                return Ok(v);
            }
        }
    }
}

/// Serialise an array as a version 1.0 `.npy` file (version 2.0 if the header needs it),
/// little-endian, C order, header padded to a multiple of 64 bytes as numpy writes it.
pub fn to_bytes(arr: &NdArray) -> Vec<u8> {
    let (descr, _) = arr.data.descr();
    let shape = match arr.shape.len() {
        1 => format!("({},)", arr.shape[0]),
        _ => format!("({})", arr.shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let v1 = header.len() + 11 < 65_536;
    let prefix = if v1 { 10 } else { 12 };
    let total = (prefix + header.len() + 1).div_ceil(64) * 64;
    header.push_str(&" ".repeat(total - prefix - header.len() - 1));
    header.push('\n');
    let mut out = Vec::with_capacity(total + arr.len() * 8);
    out.extend_from_slice(b"\x93NUMPY");
    if v1 {
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&[2, 0]);
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&arr.data.to_le_bytes());
    out
}

/// Read an `.npy` file.
pub fn read(path: &Path) -> Result<NdArray, DataError> {
    let bytes = read_bytes(path)?;
    from_bytes(&bytes).map_err(|msg| DataError::Npy { path: path.to_path_buf(), msg })
}

/// Write an `.npy` file atomically (temporary file + rename).
pub fn write(path: &Path, arr: &NdArray) -> Result<(), DataError> {
    if element_count(&arr.shape) != Some(arr.len()) {
        return Err(DataError::Npy {
            path: path.to_path_buf(),
            msg: format!("shape {:?} does not match {} elements", arr.shape, arr.len()),
        });
    }
    Ok(write_atomic(path, &to_bytes(arr))?)
}

/// The raw little-endian element bytes and numpy descriptor of an array (for the pickle writer).
pub(crate) fn raw_le(arr: &NdArray) -> (&'static str, Vec<u8>) {
    (arr.data.descr().0, arr.data.to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_every_dtype() {
        let arrays = [
            NdArray::new(vec![2, 3], ArrayData::F32(vec![1.0, -2.5, 3.0, 4.0, 5.0, 6.25])).unwrap(),
            NdArray::new(vec![3], ArrayData::F64(vec![1e-300, -0.0, 7.5])).unwrap(),
            NdArray::new(vec![1, 2], ArrayData::I64(vec![i64::MIN, i64::MAX])).unwrap(),
            NdArray::new(vec![2], ArrayData::I32(vec![-7, 9])).unwrap(),
            NdArray::new(vec![2, 1, 2], ArrayData::U8(vec![0, 1, 254, 255])).unwrap(),
            NdArray::new(vec![], ArrayData::Bool(vec![true])).unwrap(),
            NdArray::new(vec![0, 4], ArrayData::F32(vec![])).unwrap(),
        ];
        for a in arrays {
            let bytes = to_bytes(&a);
            let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            assert_eq!((10 + hlen) % 64, 0, "header padded to 64");
            assert_eq!(from_bytes(&bytes).unwrap(), a);
        }
    }

    fn file(major: u8, header: &str, data: &[u8]) -> Vec<u8> {
        let mut out = b"\x93NUMPY".to_vec();
        out.push(major);
        out.push(0);
        if major == 1 {
            out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        } else {
            out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        }
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn big_endian_and_fortran_order_and_v2_v3() {
        // (2,3) int16 big-endian, Fortran order: columns [1,4], [2,5], [3,6].
        let data: Vec<u8> = [1i16, 4, 2, 5, 3, 6].iter().flat_map(|x| x.to_be_bytes()).collect();
        for major in [1, 2, 3] {
            let h = "{'descr': '>i2', 'fortran_order': True, 'shape': (2, 3), }\n";
            let a = from_bytes(&file(major, h, &data)).unwrap();
            assert_eq!(a.shape, vec![2, 3]);
            assert_eq!(a.data, ArrayData::I32(vec![1, 2, 3, 4, 5, 6]));
        }
        let h = "{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }";
        let a = from_bytes(&file(1, h, &2.5f64.to_be_bytes())).unwrap();
        assert_eq!(a.to_f64(), vec![2.5]);
    }

    #[test]
    fn float16_widens() {
        let h = "{'descr': '<f2', 'fortran_order': False, 'shape': (4,), }";
        let data: Vec<u8> =
            [0x3c00u16, 0xc000, 0x3555, 0x0001].iter().flat_map(|x| x.to_le_bytes()).collect();
        let v = from_bytes(&file(1, h, &data)).unwrap().to_f32();
        assert_eq!(v[0], 1.0);
        assert_eq!(v[1], -2.0);
        assert!((v[2] - 0.333_25).abs() < 1e-4);
        assert_eq!(v[3], 2f32.powi(-24));
    }

    #[test]
    fn malformed_headers_are_errors() {
        let d = [0u8; 8];
        for h in [
            "{'descr': '<f4', 'fortran_order': False}",
            "{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }",
            "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,), }",
            "{'descr': '<f4', 'fortran_order': Maybe, 'shape': (2,), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (-1,), }",
            "{'descr': '<f4'",
        ] {
            assert!(from_bytes(&file(1, h, &d)).is_err(), "{h}");
        }
        assert!(from_bytes(b"\x93NUMPY\x09\x00\x00\x00").is_err());
        assert!(from_bytes(b"PK\x03\x04").is_err());
    }
}
