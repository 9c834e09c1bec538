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

use crate::atomic::write_atomic;
use crate::error::{read_bytes, DataError};
use crate::npy::{decode_raw, raw_le, ArrayData, NdArray};
use std::cell::RefCell;
use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::rc::Rc;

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

/// Where and why the pickle machine stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("pickle: at byte {offset}: {msg}")]
pub struct PickleError {
    /// Byte offset of the opcode being executed.
    pub offset: usize,
    /// What went wrong.
    pub msg: String,
}

/// The most nested containers a pickle may build (deeper input is rejected, not overflowed).
const MAX_DEPTH: usize = 512;

/// A value on the machine's stack. Containers are shared (`Rc`) so that memoised objects that are
/// filled later (`EMPTY_DICT, MEMOIZE, …, SETITEMS`) or built later (`BUILD`) are seen complete
/// through every reference.
#[derive(Clone)]
enum Obj {
    None,
    Bool(bool),
    Int(i64),
    /// An int beyond 64 bits: kept only as "some int".
    BigInt,
    Float(f64),
    Str(String),
    /// Python 2 `str` (bytes that are text when valid UTF-8).
    Str8(Vec<u8>),
    Bytes(Vec<u8>),
    List(Rc<RefCell<Guarded<Obj>>>),
    Tuple(Rc<Guarded<Obj>>),
    Dict(Rc<RefCell<Guarded<(Obj, Obj)>>>),
    /// A class or function reference `module.name`.
    Global(Rc<str>),
    /// The result of calling something we model lazily: numpy arrays and dtypes, unknown classes.
    Inst(Rc<RefCell<Inst>>),
    Mark,
}

/// A constructed object: what was called, its arguments and the state `BUILD` gave it.
struct Inst {
    class: Rc<str>,
    args: Vec<Obj>,
    state: Option<Obj>,
}

#[cfg(test)]
thread_local! {
    /// Instances alive on this thread (tests check that cycles are freed).
    static LIVE_INSTS: std::cell::Cell<isize> = const { std::cell::Cell::new(0) };
}

impl Drop for Inst {
    fn drop(&mut self) {
        #[cfg(test)]
        LIVE_INSTS.with(|n| n.set(n.get() - 1));
        let mut rest = std::mem::take(&mut self.args);
        rest.extend(self.state.take());
        teardown(rest, false);
    }
}

/// A container's items whose drop is iterative ([`teardown`]): a hostile pickle can nest
/// containers far deeper than the thread's stack could unwind recursively, and such a graph
/// may be dropped anywhere (popped, overwritten in the memo, discarded on an error).
#[derive(Clone, Default)]
struct Guarded<T: IntoObjs>(Vec<T>);

impl<T: IntoObjs> std::ops::Deref for Guarded<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: IntoObjs> std::ops::DerefMut for Guarded<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.0
    }
}

impl<T: IntoObjs> Drop for Guarded<T> {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            let mut objs = Vec::new();
            for x in std::mem::take(&mut self.0) {
                x.into_objs(&mut objs);
            }
            teardown(objs, false);
        }
    }
}

/// Items a [`Guarded`] container can hold.
trait IntoObjs: Sized {
    fn into_objs(self, out: &mut Vec<Obj>);
}

impl IntoObjs for Obj {
    fn into_objs(self, out: &mut Vec<Obj>) {
        out.push(self);
    }
}

impl IntoObjs for (Obj, Obj) {
    fn into_objs(self, out: &mut Vec<Obj>) {
        out.push(self.0);
        out.push(self.1);
    }
}

fn list(items: Vec<Obj>) -> Obj {
    Obj::List(Rc::new(RefCell::new(Guarded(items))))
}

fn tuple(items: Vec<Obj>) -> Obj {
    Obj::Tuple(Rc::new(Guarded(items)))
}

fn dict(items: Vec<(Obj, Obj)>) -> Obj {
    Obj::Dict(Rc::new(RefCell::new(Guarded(items))))
}

fn perr(offset: usize, msg: impl Into<String>) -> PickleError {
    PickleError { offset, msg: msg.into() }
}

/// The pickle virtual machine.
struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    op_at: usize,
    stack: Vec<Obj>,
    marks: Vec<usize>,
    memo: HashMap<u64, Obj>,
    /// Bytes still allowed to be copied by opcodes that duplicate values (`DUP`, memo gets,
    /// `list(…)` and other modelled calls): a short pickle could otherwise copy one large
    /// string or list thousands of times.
    copy_budget: usize,
    /// Every mutable container the machine made, weakly: at the end of the parse the live ones
    /// are emptied, which frees the reference cycles (`DUP BUILD`, a list appended to itself)
    /// that no longer hang from the stack or the memo.
    made: Vec<Made>,
}

/// A weak reference to a container a pickle can make part of a cycle.
enum Made {
    List(std::rc::Weak<RefCell<Guarded<Obj>>>),
    Dict(std::rc::Weak<RefCell<Guarded<(Obj, Obj)>>>),
    Inst(std::rc::Weak<RefCell<Inst>>),
}

impl Made {
    fn upgrade(&self) -> Option<Obj> {
        match self {
            Made::List(w) => w.upgrade().map(Obj::List),
            Made::Dict(w) => w.upgrade().map(Obj::Dict),
            Made::Inst(w) => w.upgrade().map(Obj::Inst),
        }
    }
}

/// The bytes a pickle of `len` bytes may copy or expand to beyond its own size: 16 times its
/// length plus 16 MiB (far more than any real file needs, far less than a hostile one asks).
fn expansion_budget(len: usize) -> usize {
    len.saturating_mul(16).saturating_add(16 << 20)
}

/// What copying `o` costs: a word for the value, plus its text or bytes (containers are shared).
fn copy_cost(o: &Obj) -> usize {
    8 + match o {
        Obj::Str(s) => s.len(),
        Obj::Str8(b) | Obj::Bytes(b) => b.len(),
        _ => 0,
    }
}

impl<'a> Machine<'a> {
    fn err(&self, msg: impl Into<String>) -> PickleError {
        perr(self.op_at, msg)
    }

    /// Charges the copy of `items` against the copy budget.
    fn charge<'o>(&mut self, items: impl IntoIterator<Item = &'o Obj>) -> Result<(), PickleError> {
        let cost = items.into_iter().fold(0usize, |a, o| a.saturating_add(copy_cost(o)));
        self.copy_budget = self.copy_budget.checked_sub(cost).ok_or_else(|| {
            perr(self.op_at, "shared values copied beyond the limit (16 times the pickle's size plus 16 MiB)")
        })?;
        Ok(())
    }

    /// A copy of a sequence's items, charged against the copy budget.
    fn copy_items(&mut self, items: &[Obj]) -> Result<Vec<Obj>, PickleError> {
        self.charge(items)?;
        Ok(items.to_vec())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(e) => {
                let s = &self.data[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => Err(self.err(format!("truncated: needs {n} more bytes"))),
        }
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<usize, PickleError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]) as usize)
    }
    fn u32(&mut self) -> Result<usize, PickleError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    }
    fn u64(&mut self) -> Result<usize, PickleError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        usize::try_from(u64::from_le_bytes(a)).map_err(|_| self.err("length does not fit"))
    }
    fn line(&mut self) -> Result<&'a [u8], PickleError> {
        let rest = &self.data[self.pos..];
        match rest.iter().position(|&c| c == b'\n') {
            Some(i) => {
                self.pos += i + 1;
                Ok(&rest[..i])
            }
            None => Err(self.err("truncated: line without newline")),
        }
    }
    fn line_str(&mut self) -> Result<&'a str, PickleError> {
        let l = self.line()?;
        std::str::from_utf8(l).map_err(|_| self.err("text argument is not UTF-8"))
    }

    fn push(&mut self, o: Obj) -> Result<(), PickleError> {
        if self.stack.len() > 1_000_000 {
            return Err(self.err("stack too deep"));
        }
        // Containers are pushed when made: the first push of each is recorded (see `made`).
        match &o {
            Obj::List(l) if Rc::weak_count(l) == 0 => self.made.push(Made::List(Rc::downgrade(l))),
            Obj::Dict(d) if Rc::weak_count(d) == 0 => self.made.push(Made::Dict(Rc::downgrade(d))),
            Obj::Inst(i) if Rc::weak_count(i) == 0 => self.made.push(Made::Inst(Rc::downgrade(i))),
            _ => {}
        }
        self.stack.push(o);
        Ok(())
    }
    fn pop(&mut self) -> Result<Obj, PickleError> {
        match self.stack.pop() {
            Some(Obj::Mark) => Err(self.err("unexpected mark")),
            Some(o) => Ok(o),
            None => Err(self.err("stack underflow")),
        }
    }
    fn top(&mut self) -> Result<&mut Obj, PickleError> {
        let at = self.op_at;
        match self.stack.last_mut() {
            Some(Obj::Mark) | None => Err(perr(at, "stack underflow")),
            Some(o) => Ok(o),
        }
    }
    fn pop_mark(&mut self) -> Result<Vec<Obj>, PickleError> {
        let m = self.marks.pop().ok_or_else(|| self.err("no mark on the stack"))?;
        if m > self.stack.len() {
            return Err(self.err("mark beyond stack"));
        }
        let items = self.stack.split_off(m);
        // The Mark itself sits at m - 1.
        match self.stack.pop() {
            Some(Obj::Mark) => {}
            _ => return Err(self.err("mark lost")),
        }
        if items.iter().any(|o| matches!(o, Obj::Mark)) {
            return Err(self.err("nested mark"));
        }
        Ok(items)
    }
    fn memo_put(&mut self, key: u64) -> Result<(), PickleError> {
        let top = self.top()?.clone();
        if self.memo.len() > 10_000_000 {
            return Err(self.err("memo too large"));
        }
        self.memo.insert(key, top);
        Ok(())
    }
    fn memo_get(&mut self, key: u64) -> Result<(), PickleError> {
        let o = self.memo.get(&key).cloned().ok_or_else(|| self.err(format!("memo key {key} unset")))?;
        self.charge([&o])?;
        self.push(o)
    }

    fn run(&mut self) -> Result<Obj, PickleError> {
        loop {
            self.op_at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let v = self.u8()?;
                    if v > 5 {
                        return Err(self.err(format!("unsupported protocol {v}")));
                    }
                }
                0x95 => {
                    self.u64()?; // FRAME: a length hint only.
                }
                b'.' => {
                    let v = self.pop()?;
                    return Ok(v);
                }
                b'(' => {
                    self.push(Obj::Mark)?;
                    self.marks.push(self.stack.len());
                }
                b'0' => {
                    if matches!(self.stack.last(), Some(Obj::Mark)) {
                        self.pop_mark()?;
                    } else {
                        self.pop()?;
                    }
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let t = self.top()?.clone();
                    self.charge([&t])?;
                    self.push(t)?;
                }
                b'N' => self.push(Obj::None)?,
                0x88 => self.push(Obj::Bool(true))?,
                0x89 => self.push(Obj::Bool(false))?,
                b'I' => {
                    let l = self.line_str()?.trim();
                    let o = match l {
                        "01" => Obj::Bool(true),
                        "00" => Obj::Bool(false),
                        _ => parse_int_text(l).ok_or_else(|| self.err(format!("bad INT `{l}`")))?,
                    };
                    self.push(o)?;
                }
                b'L' => {
                    let l = self.line_str()?.trim().trim_end_matches('L');
                    let o = parse_int_text(l).ok_or_else(|| self.err(format!("bad LONG `{l}`")))?;
                    self.push(o)?;
                }
                b'J' => {
                    let b = self.take(4)?;
                    self.push(Obj::Int(i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as i64))?;
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Obj::Int(v as i64))?;
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Obj::Int(v as i64))?;
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    self.push(long_le(b))?;
                }
                0x8b => {
                    let n = self.u32()?;
                    let b = self.take(n)?;
                    self.push(long_le(b))?;
                }
                b'F' => {
                    let l = self.line_str()?.trim();
                    let f: f64 = l.parse().map_err(|_| self.err(format!("bad FLOAT `{l}`")))?;
                    self.push(Obj::Float(f))?;
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Obj::Float(f64::from_be_bytes(a)))?;
                }
                b'S' => {
                    let l = self.line()?;
                    let s = unquote_py2(l).ok_or_else(|| self.err("bad STRING literal"))?;
                    self.push(Obj::Str8(s))?;
                }
                b'T' => {
                    let n = self.u32()?;
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Str8(b))?;
                }
                b'U' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Str8(b))?;
                }
                b'V' => {
                    let l = self.line()?;
                    let s = raw_unicode_escape(l).ok_or_else(|| self.err("bad UNICODE literal"))?;
                    self.push(Obj::Str(s))?;
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32()?,
                        0x8c => self.u8()? as usize,
                        _ => self.u64()?,
                    };
                    let b = self.take(n)?;
                    let s = std::str::from_utf8(b).map_err(|_| self.err("string is not UTF-8"))?;
                    self.push(Obj::Str(s.to_owned()))?;
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => self.u32()?,
                        b'C' => self.u8()? as usize,
                        _ => self.u64()?,
                    };
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Bytes(b))?;
                }
                0x97 => return Err(self.err("out-of-band buffers (NEXT_BUFFER) are not supported")),
                0x98 => {
                    self.top()?; // READONLY_BUFFER: no effect on the value.
                }
                b']' => self.push(list(Vec::new()))?,
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(list(items))?;
                }
                b'a' => {
                    let v = self.pop()?;
                    self.append(vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b')' => self.push(tuple(Vec::new()))?,
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(tuple(items))?;
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err(self.err("stack underflow"));
                    }
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(tuple(items))?;
                }
                b'}' => self.push(dict(Vec::new()))?,
                b'd' => {
                    let items = self.pop_mark()?;
                    let pairs = pairs(items).ok_or_else(|| self.err("DICT with an odd number of items"))?;
                    self.push(dict(pairs))?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![(k, v)])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let p = pairs(items).ok_or_else(|| self.err("SETITEMS with an odd number of items"))?;
                    self.set_items(p)?;
                }
                0x8f => self.push(list(Vec::new()))?,
                0x90 => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    self.push(list(items))?;
                }
                b'c' => {
                    let module = self.line_str()?.trim_end_matches('\r').to_owned();
                    let name = self.line_str()?.trim_end_matches('\r').to_owned();
                    self.push(Obj::Global(format!("{module}.{name}").into()))?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (text_of(&module), text_of(&name)) {
                        (Some(m), Some(n)) => self.push(Obj::Global(format!("{m}.{n}").into()))?,
                        _ => return Err(self.err("STACK_GLOBAL needs two strings")),
                    }
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let args = match args {
                        Obj::Tuple(t) => self.copy_items(&t)?,
                        _ => return Err(self.err("REDUCE arguments are not a tuple")),
                    };
                    let o = self.call(callable, args)?;
                    self.push(o)?;
                }
                0x81 => {
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let args = match args {
                        Obj::Tuple(t) => self.copy_items(&t)?,
                        _ => return Err(self.err("NEWOBJ arguments are not a tuple")),
                    };
                    let o = self.call(cls, args)?;
                    self.push(o)?;
                }
                0x92 => {
                    let _kwargs = self.pop()?;
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let args = match args {
                        Obj::Tuple(t) => self.copy_items(&t)?,
                        _ => return Err(self.err("NEWOBJ_EX arguments are not a tuple")),
                    };
                    let o = self.call(cls, args)?;
                    self.push(o)?;
                }
                b'i' => {
                    let module = self.line_str()?.to_owned();
                    let name = self.line_str()?.to_owned();
                    let args = self.pop_mark()?;
                    let o = self.call(Obj::Global(format!("{module}.{name}").into()), args)?;
                    self.push(o)?;
                }
                b'o' => {
                    let mut items = self.pop_mark()?;
                    if items.is_empty() {
                        return Err(self.err("OBJ without a class"));
                    }
                    let cls = items.remove(0);
                    let o = self.call(cls, items)?;
                    self.push(o)?;
                }
                b'b' => {
                    let state = self.pop()?;
                    self.build(state)?;
                }
                b'p' => {
                    let l = self.line_str()?.trim();
                    let k: u64 = l.parse().map_err(|_| self.err(format!("bad PUT `{l}`")))?;
                    self.memo_put(k)?;
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()? as u64;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k)?;
                }
                b'g' => {
                    let l = self.line_str()?.trim();
                    let k: u64 = l.parse().map_err(|_| self.err(format!("bad GET `{l}`")))?;
                    self.memo_get(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()? as u64;
                    self.memo_get(k)?;
                }
                b'P' => {
                    let id = self.line_str()?.to_string();
                    let o = self.inst(PERSISTENT, vec![Obj::Str(id)]);
                    self.push(o)?;
                }
                b'Q' => {
                    let id = self.pop()?;
                    let o = self.inst(PERSISTENT, vec![id]);
                    self.push(o)?;
                }
                0x82..=0x84 => return Err(self.err("extension registry codes are not supported")),
                _ => return Err(self.err(format!("unknown opcode 0x{op:02x}"))),
            }
        }
    }

    fn append(&mut self, items: Vec<Obj>) -> Result<(), PickleError> {
        let at = self.op_at;
        match self.top()? {
            Obj::List(l) => {
                l.borrow_mut().extend(items);
                Ok(())
            }
            Obj::Inst(_) => Ok(()), // list subclass of an unknown class: contents dropped.
            _ => Err(perr(at, "APPEND(S) target is not a list")),
        }
    }

    fn set_items(&mut self, items: Vec<(Obj, Obj)>) -> Result<(), PickleError> {
        let at = self.op_at;
        match self.top()? {
            Obj::Dict(d) => {
                d.borrow_mut().extend(items);
                Ok(())
            }
            Obj::Inst(_) => Ok(()), // dict subclass of an unknown class: contents dropped.
            _ => Err(perr(at, "SETITEM(S) target is not a dict")),
        }
    }

    /// `callable(*args)` for the callables we model; anything else becomes an opaque instance.
    fn call(&mut self, callable: Obj, args: Vec<Obj>) -> Result<Obj, PickleError> {
        let name = match &callable {
            Obj::Global(n) => n.clone(),
            _ => return Err(self.err("call of something that is not a class or function")),
        };
        let strip = name.strip_prefix("__builtin__.").or_else(|| name.strip_prefix("builtins."));
        match (strip, name.as_ref()) {
            (Some("set" | "frozenset" | "list"), _) => {
                let items = match args.first() {
                    None => Vec::new(),
                    Some(Obj::List(l)) => self.copy_items(&l.borrow())?,
                    Some(Obj::Tuple(t)) => self.copy_items(t)?,
                    Some(_) => return Err(self.err(format!("{name}: argument is not a sequence"))),
                };
                Ok(list(items))
            }
            (Some("tuple"), _) => match args.first() {
                None => Ok(tuple(Vec::new())),
                Some(Obj::List(l)) => Ok(tuple(self.copy_items(&l.borrow())?)),
                Some(Obj::Tuple(t)) => Ok(Obj::Tuple(t.clone())),
                Some(_) => Err(self.err("tuple: argument is not a sequence")),
            },
            (Some("dict"), _) | (_, "collections.OrderedDict") => match args.first() {
                None => Ok(dict(Vec::new())),
                Some(Obj::Dict(d)) => {
                    let d = d.borrow();
                    self.charge(d.iter().flat_map(|(k, v)| [k, v]))?;
                    Ok(dict(d.to_vec()))
                }
                Some(Obj::List(l)) => {
                    let l = l.borrow();
                    let mut out = Vec::new();
                    for item in l.iter() {
                        match item {
                            Obj::Tuple(t) if t.len() == 2 => {
                                self.charge([&t[0], &t[1]])?;
                                out.push((t[0].clone(), t[1].clone()))
                            }
                            Obj::List(p) if p.borrow().len() == 2 => {
                                let p = p.borrow();
                                self.charge([&p[0], &p[1]])?;
                                out.push((p[0].clone(), p[1].clone()))
                            }
                            _ => return Err(self.err("dict: items are not pairs")),
                        }
                    }
                    Ok(dict(out))
                }
                Some(_) => Err(self.err("dict: unsupported argument")),
            },
            (Some("bytearray" | "bytes"), _) => match args.as_slice() {
                [] => Ok(Obj::Bytes(Vec::new())),
                [Obj::Bytes(b)] | [Obj::Str8(b)] => Ok(Obj::Bytes(b.clone())),
                [Obj::Str(s), Obj::Str(enc)] | [Obj::Str(s), Obj::Str(enc), _] => {
                    Ok(Obj::Bytes(encode_text(s, enc).ok_or_else(|| self.err("bytearray: unencodable"))?))
                }
                [Obj::List(l)] => {
                    let b: Option<Vec<u8>> = l
                        .borrow()
                        .iter()
                        .map(|o| match o {
                            Obj::Int(i) => u8::try_from(*i).ok(),
                            _ => None,
                        })
                        .collect();
                    Ok(Obj::Bytes(b.ok_or_else(|| self.err("bytearray: items are not bytes"))?))
                }
                _ => Err(self.err("bytearray: unsupported arguments")),
            },
            (_, "_codecs.encode") => match args.as_slice() {
                [Obj::Str(s)] => Ok(Obj::Bytes(s.as_bytes().to_vec())),
                [Obj::Str(s), Obj::Str(enc)] => Ok(Obj::Bytes(
                    encode_text(s, enc).ok_or_else(|| self.err("_codecs.encode: unencodable"))?,
                )),
                _ => Err(self.err("_codecs.encode: unsupported arguments")),
            },
            (_, "copyreg._reconstructor" | "copy_reg._reconstructor") => match args.first() {
                Some(cls @ Obj::Global(_)) => self.call(cls.clone(), Vec::new()),
                _ => Err(self.err("copyreg._reconstructor without a class")),
            },
            (_, "copyreg.__newobj__" | "copy_reg.__newobj__") => {
                let mut args = args;
                if args.is_empty() {
                    return Err(self.err("__newobj__ without a class"));
                }
                let cls = args.remove(0);
                self.call(cls, args)
            }
            (_, n) if is_numpy(n, "multiarray.scalar") => {
                // scalar(dtype, raw bytes) → a 0-d array, turned into a plain number on output.
                let (dtype, raw) = match args.as_slice() {
                    [d, Obj::Bytes(b)] | [d, Obj::Str8(b)] => (d.clone(), b.clone()),
                    [d, Obj::Str(s)] => (d.clone(), encode_text(s, "latin1").unwrap_or_default()),
                    _ => return Err(self.err("numpy scalar: unsupported arguments")),
                };
                Ok(self.inst("numpy.scalar", vec![dtype, Obj::Bytes(raw)]))
            }
            _ => Ok(self.inst(&name, args)),
        }
    }

    fn inst(&self, class: &str, args: Vec<Obj>) -> Obj {
        #[cfg(test)]
        LIVE_INSTS.with(|n| n.set(n.get() + 1));
        Obj::Inst(Rc::new(RefCell::new(Inst { class: class.into(), args, state: None })))
    }

    fn build(&mut self, state: Obj) -> Result<(), PickleError> {
        let at = self.op_at;
        match self.top()? {
            Obj::Inst(i) => {
                i.borrow_mut().state = Some(state);
                Ok(())
            }
            Obj::Dict(_) | Obj::List(_) => Ok(()),
            _ => Err(perr(at, "BUILD on a value that is not an object")),
        }
    }
}

/// Whether `name` is `numpy.core.<suffix>` or `numpy._core.<suffix>`.
fn is_numpy(name: &str, suffix: &str) -> bool {
    ["numpy.core.", "numpy._core."].iter().any(|p| name.strip_prefix(p) == Some(suffix))
}

fn pairs(items: Vec<Obj>) -> Option<Vec<(Obj, Obj)>> {
    if !items.len().is_multiple_of(2) {
        return None;
    }
    let mut out = Vec::with_capacity(items.len() / 2);
    let mut it = items.into_iter();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Some(out)
}

fn text_of(o: &Obj) -> Option<String> {
    match o {
        Obj::Str(s) => Some(s.clone()),
        Obj::Str8(b) => String::from_utf8(b.clone()).ok(),
        _ => None,
    }
}

/// `str.encode(enc)` for the encodings pickles use (`latin1` for numpy data under protocol 2).
fn encode_text(s: &str, enc: &str) -> Option<Vec<u8>> {
    match enc.to_ascii_lowercase().replace(['-', '_'], "").as_str() {
        "latin1" | "iso88591" | "l1" => s.chars().map(|c| u8::try_from(c as u32).ok()).collect(),
        "utf8" | "ascii" => Some(s.as_bytes().to_vec()),
        _ => None,
    }
}

fn parse_int_text(l: &str) -> Option<Obj> {
    if let Ok(i) = l.parse::<i64>() {
        return Some(Obj::Int(i));
    }
    let digits = l.strip_prefix('-').unwrap_or(l);
    (!digits.is_empty() && digits.bytes().all(|c| c.is_ascii_digit())).then_some(Obj::BigInt)
}

/// A little-endian two's-complement integer (LONG1 / LONG4).
fn long_le(b: &[u8]) -> Obj {
    if b.is_empty() {
        return Obj::Int(0);
    }
    if b.len() > 8 {
        // Fits only if the extra bytes are pure sign extension.
        let sign = if b[b.len() - 1] & 0x80 != 0 { 0xff } else { 0 };
        if b[8..].iter().any(|&x| x != sign) || (b[7] & 0x80 != 0) != (sign == 0xff) {
            return Obj::BigInt;
        }
        return long_le(&b[..8]);
    }
    let mut a = if b[b.len() - 1] & 0x80 != 0 { [0xffu8; 8] } else { [0u8; 8] };
    a[..b.len()].copy_from_slice(b);
    Obj::Int(i64::from_le_bytes(a))
}

/// A Python 2 `repr` string literal (`'abc'` with backslash escapes), as `STRING` writes it.
fn unquote_py2(l: &[u8]) -> Option<Vec<u8>> {
    let l = l.strip_suffix(b"\r").unwrap_or(l);
    if l.len() < 2 || l[0] != l[l.len() - 1] || !(l[0] == b'\'' || l[0] == b'"') {
        return None;
    }
    let body = &l[1..l.len() - 1];
    let mut out = Vec::with_capacity(body.len());
    let mut i = 0;
    while i < body.len() {
        let c = body[i];
        if c != b'\\' {
            out.push(c);
            i += 1;
            continue;
        }
        let e = *body.get(i + 1)?;
        i += 2;
        match e {
            b'n' => out.push(b'\n'),
            b't' => out.push(b'\t'),
            b'r' => out.push(b'\r'),
            b'0'..=b'7' => {
                let mut v = (e - b'0') as u32;
                let mut k = 0;
                while k < 2 && matches!(body.get(i), Some(b'0'..=b'7')) {
                    v = v * 8 + (body[i] - b'0') as u32;
                    i += 1;
                    k += 1;
                }
                out.push(u8::try_from(v).ok()?);
            }
            b'x' => {
                let h = std::str::from_utf8(body.get(i..i + 2)?).ok()?;
                out.push(u8::from_str_radix(h, 16).ok()?);
                i += 2;
            }
            other => out.push(other),
        }
    }
    Some(out)
}

/// Protocol 0's `raw-unicode-escape` text (`\uXXXX`, `\UXXXXXXXX`, other bytes latin-1).
fn raw_unicode_escape(l: &[u8]) -> Option<String> {
    let mut out = String::new();
    let mut i = 0;
    while i < l.len() {
        if l[i] == b'\\' && matches!(l.get(i + 1), Some(b'u' | b'U')) {
            let n = if l[i + 1] == b'u' { 4 } else { 8 };
            let h = std::str::from_utf8(l.get(i + 2..i + 2 + n)?).ok()?;
            out.push(char::from_u32(u32::from_str_radix(h, 16).ok()?)?);
            i += 2 + n;
        } else {
            out.push(l[i] as char);
            i += 1;
        }
    }
    Some(out)
}

/// Turns the machine's object graph into a [`Value`] tree, interpreting numpy objects.
struct Converter {
    offset: usize,
    /// Values still allowed to be produced (shared references are expanded, so a small pickle
    /// could otherwise describe an exponentially large tree).
    budget: std::cell::Cell<usize>,
    /// Bytes of text, bytes and array data still allowed to be produced ([`expansion_budget`]):
    /// each reference to a shared string or array becomes its own copy in the tree.
    bytes: std::cell::Cell<usize>,
}

impl Converter {
    fn err(&self, msg: impl Into<String>) -> PickleError {
        perr(self.offset, msg)
    }

    /// Charges `n` bytes of produced text, bytes or array data.
    fn spend(&self, n: usize) -> Result<(), PickleError> {
        let left = self.bytes.get().checked_sub(n).ok_or_else(|| {
            self.err("shared values expand beyond the limit (16 times the pickle's size plus 16 MiB)")
        })?;
        self.bytes.set(left);
        Ok(())
    }

    fn value(&self, o: &Obj, depth: usize) -> Result<Value, PickleError> {
        if depth > MAX_DEPTH {
            return Err(self.err("nesting too deep (or a self-referencing container)"));
        }
        let left = self.budget.get();
        if left == 0 {
            return Err(self.err("too many values (shared references expand beyond the limit)"));
        }
        self.budget.set(left - 1);
        Ok(match o {
            Obj::None => Value::None,
            Obj::Bool(b) => Value::Bool(*b),
            Obj::Int(i) => Value::Int(*i),
            Obj::BigInt => Value::Unknown("builtins.int (beyond 64 bits)".into()),
            Obj::Float(f) => Value::Float(*f),
            Obj::Str(s) => {
                self.spend(s.len())?;
                Value::Str(s.clone())
            }
            Obj::Str8(b) => {
                self.spend(b.len())?;
                match String::from_utf8(b.clone()) {
                    Ok(s) => Value::Str(s),
                    Err(_) => Value::Bytes(b.clone()),
                }
            }
            Obj::Bytes(b) => {
                self.spend(b.len())?;
                Value::Bytes(b.clone())
            }
            Obj::List(l) => {
                let l = l.try_borrow().map_err(|_| self.err("self-referencing list"))?;
                Value::List(l.iter().map(|x| self.value(x, depth + 1)).collect::<Result<_, _>>()?)
            }
            Obj::Tuple(t) => {
                Value::Tuple(t.iter().map(|x| self.value(x, depth + 1)).collect::<Result<_, _>>()?)
            }
            Obj::Dict(d) => {
                let d = d.try_borrow().map_err(|_| self.err("self-referencing dict"))?;
                let mut out = Vec::with_capacity(d.len());
                for (k, v) in d.iter() {
                    out.push((self.value(k, depth + 1)?, self.value(v, depth + 1)?));
                }
                Value::Dict(out)
            }
            Obj::Global(n) => Value::Unknown(n.to_string()),
            Obj::Inst(i) => {
                let i = i.try_borrow().map_err(|_| self.err("self-referencing object"))?;
                self.instance(&i, depth)?
            }
            Obj::Mark => return Err(self.err("mark left in the result")),
        })
    }

    /// `_rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)`.
    fn torch_tensor(&self, i: &Inst, depth: usize) -> Result<Value, PickleError> {
        let bad = |what: &str| self.err(format!("torch tensor: {what}"));
        let dims = |o: &Obj, what: &str| -> Result<Vec<usize>, PickleError> {
            match o {
                Obj::Tuple(t) => t
                    .iter()
                    .map(|d| match d {
                        Obj::Int(v) if *v >= 0 => Ok(*v as usize),
                        _ => Err(bad(&format!("{what} holds a value that is not a size"))),
                    })
                    .collect(),
                _ => Err(bad(&format!("{what} is not a tuple"))),
            }
        };
        let [storage, offset, size, stride, ..] = i.args.as_slice() else {
            return Err(bad("fewer than 4 arguments"));
        };
        let storage = self.value(storage, depth + 1)?;
        if !matches!(storage, Value::Persistent(_)) {
            return Err(bad("the storage is not a persistent id"));
        }
        let offset = match offset {
            Obj::Int(v) if *v >= 0 => *v as usize,
            _ => return Err(bad("offset is not a size")),
        };
        let (size, stride) = (dims(size, "size")?, dims(stride, "stride")?);
        if size.len() != stride.len() {
            return Err(bad("size and stride differ in length"));
        }
        Ok(Value::TorchTensor { storage: Box::new(storage), offset, size, stride })
    }

    fn instance(&self, i: &Inst, depth: usize) -> Result<Value, PickleError> {
        let class = i.class.as_ref();
        if class == PERSISTENT {
            let id = i.args.first().ok_or_else(|| self.err("persistent id without a value"))?;
            return Ok(Value::Persistent(Box::new(self.value(id, depth + 1)?)));
        }
        if class == "torch._utils._rebuild_tensor_v2" || class == "torch._utils._rebuild_tensor" {
            return self.torch_tensor(i, depth);
        }
        if is_numpy(class, "multiarray._reconstruct") {
            return self.reconstruct(i, depth);
        }
        if is_numpy(class, "numeric._frombuffer") {
            return self.frombuffer(i);
        }
        if class == "numpy.scalar" {
            let dt = self.dtype(&i.args[0])?;
            let raw = match &i.args[1] {
                Obj::Bytes(b) => b,
                _ => return Err(self.err("numpy scalar without bytes")),
            };
            let a = decode_raw(&dt, &[], false, raw).map_err(|m| self.err(format!("numpy scalar: {m}")))?;
            return Ok(match &a.data {
                ArrayData::F32(v) => Value::Float(v[0] as f64),
                ArrayData::F64(v) => Value::Float(v[0]),
                ArrayData::I64(v) => Value::Int(v[0]),
                ArrayData::I32(v) => Value::Int(v[0] as i64),
                ArrayData::U8(v) => Value::Int(v[0] as i64),
                ArrayData::Bool(v) => Value::Bool(v[0]),
            });
        }
        Ok(Value::Unknown(class.to_owned()))
    }

    /// A numpy dtype object (or a descriptor string) → its type string with byte order.
    fn dtype(&self, o: &Obj) -> Result<String, PickleError> {
        match o {
            Obj::Str(s) => Ok(s.clone()),
            Obj::Str8(b) => Ok(String::from_utf8_lossy(b).into_owned()),
            Obj::Inst(i) => {
                let i = i.try_borrow().map_err(|_| self.err("self-referencing dtype"))?;
                if i.class.as_ref() != "numpy.dtype" {
                    return Err(self.err(format!("expected numpy.dtype, found {}", i.class)));
                }
                let code =
                    i.args.first().and_then(text_of).ok_or_else(|| self.err("numpy.dtype without a code"))?;
                // State (version, byteorder, subarray, names, fields, elsize, alignment, flags).
                let order = match &i.state {
                    Some(Obj::Tuple(t)) => t.get(1).and_then(text_of).unwrap_or_else(|| "|".into()),
                    _ => "|".into(),
                };
                if let Some(Obj::Tuple(t)) = &i.state {
                    if t.len() > 3 && !matches!(t[3], Obj::None) {
                        return Err(self.err("structured numpy dtypes are not supported"));
                    }
                }
                let order = if order == ">" { ">" } else { "<" };
                if code == "O8" || code == "O4" || code == "O" {
                    return Ok("O".into());
                }
                Ok(format!("{order}{code}"))
            }
            _ => Err(self.err("expected a numpy dtype")),
        }
    }

    fn shape(&self, o: &Obj) -> Result<Vec<usize>, PickleError> {
        let items: Vec<Obj> = match o {
            Obj::Tuple(t) => t.to_vec(),
            Obj::List(l) => l.borrow().to_vec(),
            Obj::Int(i) => vec![Obj::Int(*i)],
            _ => return Err(self.err("numpy shape is not a tuple")),
        };
        items
            .iter()
            .map(|x| match x {
                Obj::Int(i) if *i >= 0 => Ok(*i as usize),
                _ => Err(self.err("numpy shape entry is not a non-negative int")),
            })
            .collect()
    }

    /// `_reconstruct(ndarray, (0,), b'b')` + `BUILD (version, shape, dtype, is_fortran, raw)`.
    fn reconstruct(&self, i: &Inst, depth: usize) -> Result<Value, PickleError> {
        let state = match &i.state {
            Some(Obj::Tuple(t)) => t.clone(),
            _ => return Err(self.err("numpy array without state")),
        };
        let (shape, dtype, fortran, raw) = match state.as_slice() {
            [_, s, d, f, r] => (s, d, f, r),
            [s, d, f, r] => (s, d, f, r),
            _ => return Err(self.err("numpy array state has an unexpected length")),
        };
        let shape = self.shape(shape)?;
        let descr = self.dtype(dtype)?;
        let fortran = matches!(fortran, Obj::Bool(true) | Obj::Int(1));
        // The raw bytes are copied and then decoded: both count against the expansion budget.
        match raw {
            Obj::Bytes(b) | Obj::Str8(b) => self.spend(b.len().saturating_mul(2))?,
            Obj::Str(t) => self.spend(t.len().saturating_mul(2))?,
            _ => {}
        }
        let raw: Vec<u8> = match raw {
            Obj::Bytes(b) | Obj::Str8(b) => b.clone(),
            Obj::Str(s) => {
                encode_text(s, "latin1").ok_or_else(|| self.err("numpy data string is not latin-1"))?
            }
            Obj::List(l) if descr == "O" => {
                // An object array: its items, flattened.
                let items = l.borrow();
                return Ok(Value::List(
                    items.iter().map(|x| self.value(x, depth + 1)).collect::<Result<_, _>>()?,
                ));
            }
            _ => return Err(self.err("numpy array data is not bytes")),
        };
        if descr == "O" {
            return Err(self.err("numpy object array without a list of items"));
        }
        decode_raw(&descr, &shape, fortran, &raw)
            .map(Value::Array)
            .map_err(|m| self.err(format!("numpy array: {m}")))
    }

    /// Protocol 5: `_frombuffer(buffer, dtype, shape, order)`.
    fn frombuffer(&self, i: &Inst) -> Result<Value, PickleError> {
        let (buf, dtype, shape, order) = match i.args.as_slice() {
            [b, d, s, o] => (b, d, s, o),
            _ => return Err(self.err("numpy _frombuffer: unexpected arguments")),
        };
        let raw = match buf {
            Obj::Bytes(b) => b,
            _ => return Err(self.err("numpy _frombuffer: buffer is not bytes")),
        };
        self.spend(raw.len())?;
        let descr = self.dtype(dtype)?;
        let shape = self.shape(shape)?;
        let fortran = text_of(order).as_deref() == Some("F");
        decode_raw(&descr, &shape, fortran, raw)
            .map(Value::Array)
            .map_err(|m| self.err(format!("numpy array: {m}")))
    }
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

/// Drop an object graph without recursion (see [`Guarded`]). A container's items are taken
/// out only when this is its last reference, so that dropping one copy of a shared value (a
/// tuple's items copied into a call's arguments, a memoised list) leaves the other copies whole;
/// with `all`, at the end of a parse when nothing is needed any more, every container reached
/// is emptied, which also breaks the reference cycles a pickle can build.
fn teardown(mut work: Vec<Obj>, all: bool) {
    while let Some(o) = work.pop() {
        match o {
            Obj::List(l) if all || Rc::strong_count(&l) == 1 => {
                if let Ok(mut v) = l.try_borrow_mut() {
                    work.append(&mut v.0);
                }
            }
            Obj::Dict(d) if all || Rc::strong_count(&d) == 1 => {
                if let Ok(mut v) = d.try_borrow_mut() {
                    for (k, x) in v.0.drain(..) {
                        work.push(k);
                        work.push(x);
                    }
                }
            }
            Obj::Tuple(t) => {
                if let Ok(mut v) = Rc::try_unwrap(t) {
                    work.append(&mut v.0);
                }
            }
            Obj::Inst(i) if all || Rc::strong_count(&i) == 1 => {
                if let Ok(mut i) = i.try_borrow_mut() {
                    work.append(&mut i.args);
                    work.extend(i.state.take());
                }
            }
            _ => {}
        }
    }
}

/// Read a pickle file.
pub fn read(path: &Path) -> Result<Value, DataError> {
    let bytes = read_bytes(path)?;
    from_bytes(&bytes).map_err(|source| DataError::Pickle { path: path.to_path_buf(), source })
}

/// Serialise a value as a protocol 3 pickle. Arrays become real numpy arrays (numpy's own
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
    write_atomic(path, &to_bytes(v))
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

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Array(a) => write!(f, "ndarray({}, shape {:?})", a.data.dtype_name(), a.shape),
            Value::Unknown(c) => write!(f, "<{c} object>"),
            other => write!(f, "{}", other.type_name()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Value {
        Value::Dict(vec![
            (
                Value::Str("traj2d".into()),
                Value::Array(NdArray::from_f32(vec![2, 2], vec![1.0, 2.0, 3.5, -4.0]).unwrap()),
            ),
            (Value::Str("num_preserve".into()), Value::Int(40)),
            (Value::Int(7), Value::List(vec![Value::Float(0.25), Value::Bool(true), Value::None])),
            (Value::Str("big".into()), Value::Int(-(1 << 40))),
            (Value::Str("b".into()), Value::Bytes(vec![0, 255])),
            (Value::Str("t".into()), Value::Tuple(vec![Value::Str("é".into())])),
            (
                Value::Str("mask".into()),
                Value::Array(NdArray::new(vec![3], ArrayData::Bool(vec![true, false, true])).unwrap()),
            ),
            (
                Value::Str("spline".into()),
                Value::Unknown("scipy.interpolate._cubic.CubicHermiteSpline".into()),
            ),
        ])
    }

    #[test]
    fn writer_round_trips_through_reader() {
        let v = sample();
        assert_eq!(from_bytes(&to_bytes(&v)).unwrap(), v);
        assert_eq!(v.get("num_preserve").and_then(Value::as_int), Some(40));
        assert!(v.get_int(7).is_some());
        assert_eq!(v.get("traj2d").and_then(Value::as_array).map(|a| a.shape.clone()), Some(vec![2, 2]));
    }

    #[test]
    fn memoised_container_filled_later_is_seen_complete() {
        // Protocol 2: EMPTY_DICT BINPUT 0, MARK key value SETITEMS, then a list holding the dict
        // twice via BINGET 0.
        let mut p =
            vec![0x80, 2, b']', b'(', b'}', b'q', 0, b'(', 0x8c, 1, b'k', b'K', 5, b'u', b'h', 0, b'e', b'.'];
        let v = from_bytes(&p).unwrap();
        let d = Value::Dict(vec![(Value::Str("k".into()), Value::Int(5))]);
        assert_eq!(v, Value::List(vec![d.clone(), d]));
        p.truncate(10);
        assert!(from_bytes(&p).is_err());
    }

    #[test]
    fn codecs_encode_bytes_and_long1() {
        // Protocol 2 writes bytes as _codecs.encode('\xff\x00', 'latin1').
        let mut p = vec![0x80, 2];
        p.extend_from_slice(b"c_codecs\nencode\n");
        p.extend_from_slice(&[b'X', 4, 0, 0, 0, 0xc3, 0xbf, 0xc2, 0x80]);
        p.extend_from_slice(&[b'X', 6, 0, 0, 0]);
        p.extend_from_slice(b"latin1");
        p.extend_from_slice(&[0x86, b'R', 0x8a, 2, 0x00, 0x80, 0x86, b'.']);
        let v = from_bytes(&p).unwrap();
        assert_eq!(v, Value::Tuple(vec![Value::Bytes(vec![0xff, 0x80]), Value::Int(-32768)]));
    }

    /// `]( B<64 KiB> q0 h0×1000 e.`: one string memoised once and fetched a thousand times.
    fn repeated_memo_gets(shared_list: bool) -> Vec<u8> {
        let mut p = vec![0x80, 2, b']', b'('];
        if shared_list {
            p.push(b']');
        }
        p.push(b'B');
        p.extend_from_slice(&(64u32 << 10).to_le_bytes());
        p.extend(std::iter::repeat_n(7u8, 64 << 10));
        if shared_list {
            p.push(b'a');
        }
        p.extend_from_slice(b"q\x00");
        for _ in 0..1000 {
            p.extend_from_slice(b"h\x00");
        }
        p.extend_from_slice(b"e.");
        p
    }

    #[test]
    fn copies_of_shared_values_are_bounded_by_the_input() {
        // 66 KB of pickle asking for 64 MB of copies of one string: refused while copying.
        let e = from_bytes(&repeated_memo_gets(false)).unwrap_err();
        assert!(e.msg.contains("copied beyond the limit"), "{e}");
        // A shared list is cheap to copy, but each reference expands in the value tree.
        let e = from_bytes(&repeated_memo_gets(true)).unwrap_err();
        assert!(e.msg.contains("expand beyond the limit"), "{e}");
        // Sharing within the budget still works.
        let mut small = vec![0x80, 2, b']', b'(', b'X', 3, 0, 0, 0, b'a', b'b', b'c', b'q', 0];
        small.extend_from_slice(b"h\x00h\x00e.");
        let abc = Value::Str("abc".into());
        assert_eq!(from_bytes(&small).unwrap(), Value::List(vec![abc.clone(), abc.clone(), abc]));
    }

    #[test]
    fn values_shared_with_a_dropped_tuple_stay_whole() {
        // REDUCE copies its argument tuple's items and drops the tuple: the persistent id inside
        // (not memoised, as hand-written and protocol 0 pickles leave it) must keep its value.
        let mut p = b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storage".to_vec();
        p.extend_from_slice(b"ctorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x02tQ");
        p.extend_from_slice(b"K\x00K\x02\x85K\x01\x85\x89tR.");
        match from_bytes(&p).unwrap() {
            Value::TorchTensor { storage, offset: 0, size, stride } => {
                assert_eq!((size, stride), (vec![2], vec![1]));
                let Value::Persistent(id) = *storage else { panic!("{storage:?}") };
                assert_eq!(id.as_list().map(<[Value]>::len), Some(5));
            }
            v => panic!("{v:?}"),
        }
        // A list held by the memo and dropped from the stack keeps its items.
        let p = b"\x80\x02](K\x01K\x02eq\x000h\x00.";
        assert_eq!(from_bytes(p).unwrap(), Value::List(vec![Value::Int(1), Value::Int(2)]));
    }

    #[test]
    fn reference_cycles_left_behind_are_freed() {
        // An object made its own state (`DUP BUILD`), then popped: a cycle no longer reachable
        // from the stack or the memo; likewise a list appended to itself.
        for p in [&b"\x80\x02cm\nC\n)R2b0N."[..], b"\x80\x02cm\nC\n)R]2aq\x00b0N.", b"\x80\x02cm\nC\n)R2b."] {
            let before = LIVE_INSTS.with(|n| n.get());
            let _ = from_bytes(p);
            assert_eq!(LIVE_INSTS.with(|n| n.get()), before, "{p:?}");
        }
    }

    #[test]
    fn malformed_pickles_are_errors() {
        for p in [
            &b""[..],
            b"\x80\x02",
            b"\x80\x02t.",
            b"\x80\x02(.",
            b"\x80\x02N]N",
            b"\x80\x09N.",
            b"\x80\x02h\x05.",
            b"\x80\x02Ns.",
        ] {
            assert!(from_bytes(p).is_err(), "{p:?}");
        }
    }
}
