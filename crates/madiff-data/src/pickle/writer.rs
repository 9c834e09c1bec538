//! The writer: a [`Value`] as a protocol 3 pickle that Python's `pickle.load` reads back into
//! real numpy arrays.

use super::Value;
use crate::error::DataError;
use crate::npy::{raw_le, NdArray};
use madiff_files::atomic::write_atomic;
use std::path::Path;

/// `_reconstruct` + `BUILD` form, which numpy 1.x and 2.x both load); [`Value::Unknown`] is
/// written as a reference to its class.
pub fn to_bytes(v: &Value) -> Vec<u8> {
    let mut w = Writer { out: vec![0x80, 3] };
    w.value(v);
    w.out.push(b'.');
    w.out
}

/// Write a pickle file atomically (temporary file + rename).
pub fn write(path: &Path, v: &Value) -> Result<(), DataError> {
    Ok(write_atomic(path, &to_bytes(v))?)
}

struct Writer {
    out: Vec<u8>,
}

impl Writer {
    fn global(&mut self, module: &str, name: &str) {
        self.out.push(b'c');
        self.out.extend_from_slice(module.as_bytes());
        self.out.push(b'\n');
        self.out.extend_from_slice(name.as_bytes());
        self.out.push(b'\n');
    }
    fn str(&mut self, s: &str) {
        self.out.push(b'X');
        self.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
    }
    fn bytes(&mut self, b: &[u8]) {
        self.out.push(b'B');
        self.out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        self.out.extend_from_slice(b);
    }
    fn int(&mut self, i: i64) {
        if let Ok(small) = i32::try_from(i) {
            self.out.push(b'J');
            self.out.extend_from_slice(&small.to_le_bytes());
        } else {
            self.out.extend_from_slice(&[0x8a, 8]);
            self.out.extend_from_slice(&i.to_le_bytes());
        }
    }
    fn value(&mut self, v: &Value) {
        match v {
            Value::None => self.out.push(b'N'),
            Value::Bool(b) => self.out.push(if *b { 0x88 } else { 0x89 }),
            Value::Int(i) => self.int(*i),
            Value::Float(f) => {
                self.out.push(b'G');
                self.out.extend_from_slice(&f.to_be_bytes());
            }
            Value::Str(s) => self.str(s),
            Value::Bytes(b) => self.bytes(b),
            Value::List(items) => {
                self.out.extend_from_slice(b"](");
                items.iter().for_each(|x| self.value(x));
                self.out.push(b'e');
            }
            Value::Tuple(items) => {
                self.out.push(b'(');
                items.iter().for_each(|x| self.value(x));
                self.out.push(b't');
            }
            Value::Dict(items) => {
                self.out.extend_from_slice(b"}(");
                for (k, x) in items {
                    self.value(k);
                    self.value(x);
                }
                self.out.push(b'u');
            }
            Value::Array(a) => self.array(a),
            Value::Unknown(class) => match class.rsplit_once('.') {
                Some((m, n)) => self.global(m, n),
                None => self.global("builtins", class),
            },
            Value::Persistent(id) => {
                self.value(id);
                self.out.push(b'Q');
            }
            Value::TorchTensor { storage, offset, size, stride } => {
                let dims = |d: &[usize]| Value::Tuple(d.iter().map(|&v| Value::Int(v as i64)).collect());
                self.global("torch._utils", "_rebuild_tensor_v2");
                self.out.push(b'(');
                self.value(storage);
                self.int(*offset as i64);
                self.value(&dims(size));
                self.value(&dims(stride));
                self.out.push(0x89);
                self.global("collections", "OrderedDict");
                self.out.extend_from_slice(b")R");
                self.out.extend_from_slice(b"tR");
            }
        }
    }
    /// `_reconstruct(ndarray, (0,), b'b')`, then `BUILD (1, shape, dtype, False, raw)`.
    fn array(&mut self, a: &NdArray) {
        let (descr, raw) = raw_le(a);
        let (order, code) = descr.split_at(1);
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray");
        self.out.push(b'(');
        self.int(0);
        self.out.push(b't');
        self.bytes(b"b");
        self.out.push(0x87); // TUPLE3
        self.out.push(b'R');
        self.out.push(b'(');
        self.int(1);
        self.out.push(b'(');
        a.shape.iter().for_each(|&d| self.int(d as i64));
        self.out.push(b't');
        // dtype(code, False, True) with state (3, order, None, None, None, -1, -1, 0).
        self.global("numpy", "dtype");
        self.str(code);
        self.out.extend_from_slice(&[0x89, 0x88, 0x87, b'R', b'(']);
        self.int(3);
        self.str(order);
        self.out.extend_from_slice(b"NNN");
        self.int(-1);
        self.int(-1);
        self.int(0);
        self.out.extend_from_slice(b"tb");
        self.out.push(0x89); // not Fortran
        self.bytes(&raw);
        self.out.extend_from_slice(b"tb");
    }
}
