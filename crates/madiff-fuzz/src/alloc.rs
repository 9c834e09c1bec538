//! An allocator that counts, per thread, the bytes a fuzz case holds, so that a length field
//! claiming far more than the input holds is caught even when the machine has the memory.
//!
//! A binary opts in with `#[global_allocator] static A: madiff_fuzz::alloc::Counting =
//! madiff_fuzz::alloc::Counting;`. One request above [`HARD_LIMIT`] is refused (the process
//! then aborts with Rust's allocation-failure message after this module has printed which case
//! asked), so that a hostile length cannot take the machine's memory from everything else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The largest single allocation granted (1 GiB).
pub const HARD_LIMIT: usize = 1 << 30;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
    static CASE: Cell<(usize, usize)> = const { Cell::new((usize::MAX, 0)) };
}

/// The system allocator with per-thread accounting (see the module documentation).
pub struct Counting;

fn grew(n: usize) {
    let _ = LIVE.try_with(|l| {
        let v = l.get() + n as isize;
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

fn shrank(n: usize) {
    let _ = LIVE.try_with(|l| l.set(l.get() - n as isize));
}

fn refuse(size: usize) {
    use std::io::Write;
    let (target, case) = CASE.try_with(Cell::get).unwrap_or((usize::MAX, 0));
    let name = crate::targets::TARGETS.get(target).map_or("(none)", |t| t.name);
    let mut err = std::io::stderr().lock();
    let _ = writeln!(
        err,
        "madiff-fuzz: target `{name}` case {case} asked for {size} bytes in one allocation (limit {HARD_LIMIT}); \
         rerun with MADIFF_FUZZ_TARGET={name} MADIFF_FUZZ_DUMP={case} to write its input"
    );
}

// SAFETY: every call forwards to `System` with the same layout; the accounting touches only
// const-initialised thread-locals without destructors.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            refuse(layout.size());
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            refuse(layout.size());
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) };
        shrank(layout.size());
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > HARD_LIMIT {
            refuse(new_size);
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            shrank(layout.size());
            grew(new_size);
        }
        p
    }
}

/// Starts measuring a case on this thread: `target` indexes [`crate::targets::TARGETS`].
pub fn begin_case(target: usize, case: usize) {
    let _ = CASE.try_with(|c| c.set((target, case)));
    let live = LIVE.try_with(Cell::get).unwrap_or(0);
    let _ = PEAK.try_with(|p| p.set(live));
}

/// The most bytes this thread held above what it held at [`begin_case`] (0 when the counting
/// allocator is not installed).
pub fn case_peak(start_live: isize) -> usize {
    let peak = PEAK.try_with(Cell::get).unwrap_or(0);
    (peak - start_live).max(0) as usize
}

/// Bytes this thread holds now (by the counting allocator's books).
pub fn live() -> isize {
    LIVE.try_with(Cell::get).unwrap_or(0)
}
