//! The value tree a pickle is read into and written from.

use crate::npy::NdArray;
use std::fmt;

/// A Python value as far as dataset files need it.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `bool` (and numpy bool scalars).
    Bool(bool),
    /// `int` that fits in 64 bits (and numpy integer scalars).
    Int(i64),
    /// `float` (and numpy float scalars).
    Float(f64),
    /// `str` (Python 2 `str` that is valid UTF-8, too).
    Str(String),
    /// `bytes` / `bytearray`.
    Bytes(Vec<u8>),
    /// `list` (also `set` / `frozenset`, in file order).
    List(Vec<Value>),
    /// `tuple`.
    Tuple(Vec<Value>),
    /// `dict` / `OrderedDict`, in insertion order.
    Dict(Vec<(Value, Value)>),
    /// `numpy.ndarray` with a numeric or boolean dtype.
    Array(NdArray),
    /// An object of a class this reader does not model, holding the class path
    /// (`scipy.interpolate._cubic.CubicHermiteSpline`).
    Unknown(String),
    /// A persistent id (`PERSID` / `BINPERSID`): a reference the pickle leaves to its loader,
    /// such as a legacy torch file's `('storage', type, key, location, size, None)`.
    Persistent(Box<Value>),
    /// A torch tensor as `torch._utils._rebuild_tensor_v2` describes it: a view of `storage` (a
    /// [`Value::Persistent`]) at element `offset` with `size` and `stride` (in elements).
    TorchTensor {
        /// The storage's persistent id.
        storage: Box<Value>,
        /// First element of the view.
        offset: usize,
        /// Extent of every axis.
        size: Vec<usize>,
        /// Step of every axis, in elements.
        stride: Vec<usize>,
    },
}

impl Value {
    /// The value under string key `key` of a dict.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items.iter().find_map(|(k, v)| match k {
                Value::Str(s) if s == key => Some(v),
                Value::Bytes(b) if b.as_slice() == key.as_bytes() => Some(v),
                _ => None,
            }),
            _ => None,
        }
    }

    /// The value under integer key `key` of a dict.
    pub fn get_int(&self, key: i64) -> Option<&Value> {
        match self {
            Value::Dict(items) => items.iter().find_map(|(k, v)| match k {
                Value::Int(i) if *i == key => Some(v),
                _ => None,
            }),
            _ => None,
        }
    }

    /// The dict's entries.
    pub fn as_dict(&self) -> Option<&[(Value, Value)]> {
        match self {
            Value::Dict(items) => Some(items),
            _ => None,
        }
    }

    /// The items of a list or tuple.
    pub fn as_list(&self) -> Option<&[Value]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }

    /// The array, if this is a numpy array.
    pub fn as_array(&self) -> Option<&NdArray> {
        match self {
            Value::Array(a) => Some(a),
            _ => None,
        }
    }

    /// The integer (bools count as 0/1; integral floats do not).
    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(*b as i64),
            Value::Array(a) if a.len() == 1 && a.shape.is_empty() => a.to_i64().map(|v| v[0]),
            _ => None,
        }
    }

    /// The number as `f64` (ints, floats, bools, 0-d arrays).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            Value::Bool(b) => Some(*b as u8 as f64),
            Value::Array(a) if a.len() == 1 && a.shape.is_empty() => Some(a.to_f64()[0]),
            _ => None,
        }
    }

    /// The string.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// The boolean.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Value::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// Whether this is `None`.
    pub fn is_none(&self) -> bool {
        matches!(self, Value::None)
    }

    /// A short name of the value's Python type, for error messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Array(_) => "ndarray",
            Value::Unknown(_) => "object",
            Value::Persistent(_) => "persistent id",
            Value::TorchTensor { .. } => "torch.Tensor",
        }
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Array(a) => write!(f, "ndarray({}, shape {:?})", a.data.dtype_name(), a.shape),
            Value::Unknown(c) => write!(f, "<{c} object>"),
            other => write!(f, "{}", other.type_name()),
        }
    }
}
