//! Python pickles with numpy arrays inside: a small pickle virtual machine (protocols 0–5, the
//! opcodes of CPython's `pickletools` documentation) that turns the data the benchmarks ship into
//! a [`Value`] tree, and a writer whose output Python's `pickle.load` reads back into real numpy
//! arrays.
//!
//! numpy objects are recognised by the callables numpy's reduce tuples name:
//! `numpy.core.multiarray._reconstruct` / `numpy._core.multiarray._reconstruct` followed by a
//! `BUILD` with state `(version, shape, dtype, is_fortran, rawdata)`; `numpy.dtype(code, align,
//! copy)` with state `(version, byteorder, …)`; `numpy.core.multiarray.scalar(dtype, bytes)`; and
//! protocol 5's `numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`. Objects of any
//! other class (scipy splines in OCT labels, …) become [`Value::Unknown`] holding the class path,
//! so a file that contains them still loads.
//!
//! | file | job |
//! |---|---|
//! | the value tree | [`value`] |
//! | the machine's objects and their iterative drop | `objects` |
//! | the virtual machine | `machine` |
//! | objects → [`Value`], numpy recognised | `convert` |
//! | [`Value`] → pickle bytes | [`to_bytes`], [`write()`] |

mod convert;
mod machine;
mod objects;
pub mod value;
mod writer;

pub use value::Value;
pub use writer::{to_bytes, write};

use crate::error::{read_bytes, DataError};
use convert::Converter;
use machine::{expansion_budget, Machine, Made};
use objects::{teardown, Obj};
use std::collections::HashMap;
use std::path::Path;

/// Where and why the pickle machine stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("pickle: at byte {offset}: {msg}")]
pub struct PickleError {
    /// Byte offset of the opcode being executed.
    pub offset: usize,
    /// What went wrong.
    pub msg: String,
}

fn perr(offset: usize, msg: impl Into<String>) -> PickleError {
    PickleError { offset, msg: msg.into() }
}

/// Parse a pickle.
pub fn from_bytes(bytes: &[u8]) -> Result<Value, PickleError> {
    from_prefix(bytes).map(|(v, _)| v)
}

/// Parse the pickle at the start of `bytes` (up to its `STOP`), returning the value and the
/// number of bytes it took: files such as legacy torch checkpoints hold several pickles and
/// raw data one after another.
pub fn from_prefix(bytes: &[u8]) -> Result<(Value, usize), PickleError> {
    let mut m = Machine {
        data: bytes,
        pos: 0,
        op_at: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        copy_budget: expansion_budget(bytes.len()),
        made: Vec::new(),
    };
    let result = m.run();
    let used = m.pos;
    let converted = match &result {
        Ok(obj) => Converter {
            offset: bytes.len(),
            budget: std::cell::Cell::new(MAX_VALUES),
            bytes: std::cell::Cell::new(expansion_budget(bytes.len())),
        }
        .value(obj, 0),
        Err(e) => Err(e.clone()),
    };
    let mut rest: Vec<Obj> = std::mem::take(&mut m.stack);
    rest.extend(m.memo.drain().map(|(_, o)| o));
    if let Ok(obj) = result {
        rest.push(obj);
    }
    teardown(rest, true);
    let orphans: Vec<Obj> = m.made.iter().filter_map(Made::upgrade).collect();
    teardown(orphans, true);
    converted.map(|v| (v, used))
}

/// The class name under which persistent ids travel through the machine.
const PERSISTENT: &str = "__persistent_id__";

/// The most values one pickle may expand to.
const MAX_VALUES: usize = 2_000_000;

/// Read a pickle file.
pub fn read(path: &Path) -> Result<Value, DataError> {
    let bytes = read_bytes(path)?;
    from_bytes(&bytes).map_err(|source| DataError::Pickle { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests;
