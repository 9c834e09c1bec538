//! The machine's object graph turned into a [`Value`] tree, numpy objects interpreted.

use super::objects::*;
use super::{perr, PickleError, Value, PERSISTENT};
use crate::npy::{decode_raw, ArrayData};

/// The most nested containers a pickle may build (deeper input is rejected, not overflowed).
pub(super) const MAX_DEPTH: usize = 512;

/// Turns the machine's object graph into a [`Value`] tree, interpreting numpy objects.
pub(super) struct Converter {
    pub(super) offset: usize,
    /// Values still allowed to be produced (shared references are expanded, so a small pickle
    /// could otherwise describe an exponentially large tree).
    pub(super) budget: std::cell::Cell<usize>,
    /// Bytes of text, bytes and array data still allowed to be produced ([`expansion_budget`]):
    /// each reference to a shared string or array becomes its own copy in the tree.
    pub(super) bytes: std::cell::Cell<usize>,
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

    pub(super) fn value(&self, o: &Obj, depth: usize) -> Result<Value, PickleError> {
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
