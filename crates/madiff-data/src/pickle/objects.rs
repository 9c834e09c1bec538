//! The machine's object graph: shared containers whose drop is iterative (a hostile pickle can
//! nest deeper than the stack unwinds), and reading text and numpy names out of it.

use std::cell::RefCell;
use std::rc::Rc;

/// A value on the machine's stack. Containers are shared (`Rc`) so that memoised objects that are
/// filled later (`EMPTY_DICT, MEMOIZE, …, SETITEMS`) or built later (`BUILD`) are seen complete
/// through every reference.
#[derive(Clone)]
pub(super) enum Obj {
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
pub(super) struct Inst {
    pub(super) class: Rc<str>,
    pub(super) args: Vec<Obj>,
    pub(super) state: Option<Obj>,
}

#[cfg(test)]
thread_local! {
    /// Instances alive on this thread (tests check that cycles are freed).
    pub(super) static LIVE_INSTS: std::cell::Cell<isize> = const { std::cell::Cell::new(0) };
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
pub(super) struct Guarded<T: IntoObjs>(Vec<T>);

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
pub(super) trait IntoObjs: Sized {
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

pub(super) fn list(items: Vec<Obj>) -> Obj {
    Obj::List(Rc::new(RefCell::new(Guarded(items))))
}

pub(super) fn tuple(items: Vec<Obj>) -> Obj {
    Obj::Tuple(Rc::new(Guarded(items)))
}

pub(super) fn dict(items: Vec<(Obj, Obj)>) -> Obj {
    Obj::Dict(Rc::new(RefCell::new(Guarded(items))))
}

/// Whether `name` is `numpy.core.<suffix>` or `numpy._core.<suffix>`.
pub(super) fn is_numpy(name: &str, suffix: &str) -> bool {
    ["numpy.core.", "numpy._core."].iter().any(|p| name.strip_prefix(p) == Some(suffix))
}

pub(super) fn text_of(o: &Obj) -> Option<String> {
    match o {
        Obj::Str(s) => Some(s.clone()),
        Obj::Str8(b) => String::from_utf8(b.clone()).ok(),
        _ => None,
    }
}

/// `str.encode(enc)` for the encodings pickles use (`latin1` for numpy data under protocol 2).
pub(super) fn encode_text(s: &str, enc: &str) -> Option<Vec<u8>> {
    match enc.to_ascii_lowercase().replace(['-', '_'], "").as_str() {
        "latin1" | "iso88591" | "l1" => s.chars().map(|c| u8::try_from(c as u32).ok()).collect(),
        "utf8" | "ascii" => Some(s.as_bytes().to_vec()),
        _ => None,
    }
}

/// Drop an object graph without recursion (see [`Guarded`]). A container's items are taken
/// out only when this is its last reference, so that dropping one copy of a shared value (a
/// tuple's items copied into a call's arguments, a memoised list) leaves the other copies whole;
/// with `all`, at the end of a parse when nothing is needed any more, every container reached
/// is emptied, which also breaks the reference cycles a pickle can build.
pub(super) fn teardown(mut work: Vec<Obj>, all: bool) {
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
