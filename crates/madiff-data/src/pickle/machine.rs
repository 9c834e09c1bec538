//! The pickle virtual machine: protocols 0–5, the opcodes of CPython's `pickletools`
//! documentation, run into an object graph under copy and depth budgets.

use super::objects::*;
use super::{perr, PickleError, PERSISTENT};
use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

/// The pickle virtual machine.
pub(super) struct Machine<'a> {
    pub(super) data: &'a [u8],
    pub(super) pos: usize,
    pub(super) op_at: usize,
    pub(super) stack: Vec<Obj>,
    pub(super) marks: Vec<usize>,
    pub(super) memo: HashMap<u64, Obj>,
    /// Bytes still allowed to be copied by opcodes that duplicate values (`DUP`, memo gets,
    /// `list(…)` and other modelled calls): a short pickle could otherwise copy one large
    /// string or list thousands of times.
    pub(super) copy_budget: usize,
    /// Every mutable container the machine made, weakly: at the end of the parse the live ones
    /// are emptied, which frees the reference cycles (`DUP BUILD`, a list appended to itself)
    /// that no longer hang from the stack or the memo.
    pub(super) made: Vec<Made>,
}

/// A weak reference to a container a pickle can make part of a cycle.
pub(super) enum Made {
    List(std::rc::Weak<RefCell<Guarded<Obj>>>),
    Dict(std::rc::Weak<RefCell<Guarded<(Obj, Obj)>>>),
    Inst(std::rc::Weak<RefCell<Inst>>),
}

impl Made {
    pub(super) fn upgrade(&self) -> Option<Obj> {
        match self {
            Made::List(w) => w.upgrade().map(Obj::List),
            Made::Dict(w) => w.upgrade().map(Obj::Dict),
            Made::Inst(w) => w.upgrade().map(Obj::Inst),
        }
    }
}

/// The bytes a pickle of `len` bytes may copy or expand to beyond its own size: 16 times its
/// length plus 16 MiB (far more than any real file needs, far less than a hostile one asks).
pub(super) fn expansion_budget(len: usize) -> usize {
    len.saturating_mul(16).saturating_add(16 << 20)
}

/// What copying `o` costs: a word for the value, plus its text or bytes (containers are shared).
pub(super) fn copy_cost(o: &Obj) -> usize {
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

    pub(super) fn run(&mut self) -> Result<Obj, PickleError> {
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

pub(super) fn pairs(items: Vec<Obj>) -> Option<Vec<(Obj, Obj)>> {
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

pub(super) fn parse_int_text(l: &str) -> Option<Obj> {
    if let Ok(i) = l.parse::<i64>() {
        return Some(Obj::Int(i));
    }
    let digits = l.strip_prefix('-').unwrap_or(l);
    (!digits.is_empty() && digits.bytes().all(|c| c.is_ascii_digit())).then_some(Obj::BigInt)
}

/// A little-endian two's-complement integer (LONG1 / LONG4).
pub(super) fn long_le(b: &[u8]) -> Obj {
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
pub(super) fn unquote_py2(l: &[u8]) -> Option<Vec<u8>> {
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
pub(super) fn raw_unicode_escape(l: &[u8]) -> Option<String> {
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
