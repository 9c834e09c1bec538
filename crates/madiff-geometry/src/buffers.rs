//! Recycled `f32` image buffers for the scale space.
//!
//! One detection builds about a dozen full-size images per octave (the upsampled base, six
//! Gaussian layers, five differences). Allocating them fresh every time costs page faults and
//! zeroing (about a tenth of a detection at 456x256); instead, the scale space hands its images
//! back here when it drops them and takes them again for the next octave or frame. The pool
//! keeps at most [`MAX_BUFFERS`] buffers and [`MAX_BYTES`] bytes (enough for two concurrent
//! detections at 960x540 with the 2x upsampled base); [`release_buffers`] empties it.
//!
//! Invariant: every element of a kept buffer's whole *capacity* has been written (fresh buffers
//! are zero-filled to their capacity), so a buffer can be handed out at any length up to its
//! capacity without zeroing it again.

use std::sync::Mutex;

/// Most buffers kept.
pub const MAX_BUFFERS: usize = 160;
/// Most bytes kept (all buffers together).
pub const MAX_BYTES: usize = 384 << 20;

static POOL: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

/// A buffer of exactly `len` values whose contents are unspecified (old image data or zeros):
/// the caller overwrites every element. Reuses the smallest kept buffer that is large enough.
pub(crate) fn take(len: usize) -> Vec<f32> {
    let reused = {
        let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
        let best = pool
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= len)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        best.map(|i| pool.swap_remove(i))
    };
    match reused {
        Some(mut v) => {
            debug_assert!(v.capacity() >= len);
            // SAFETY: `len <= capacity`, and every element up to the capacity was initialised
            // (the module invariant: buffers enter the pool only through `take`, which fills
            // fresh buffers to their capacity, and `f32` buffers are never de-initialised).
            unsafe { v.set_len(len) };
            v
        }
        None => {
            let mut v = vec![0.0f32; len];
            if v.capacity() > len {
                v.resize(v.capacity(), 0.0); // establish the invariant, then shorten
                v.truncate(len);
            }
            v
        }
    }
}

/// Hands a buffer obtained from [`take`] back for reuse (dropped if the pool is full or it is
/// tiny). Buffers from anywhere else must not be given (the invariant above).
pub(crate) fn give(v: Vec<f32>) {
    if v.capacity() < 4096 {
        return;
    }
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let bytes: usize = pool.iter().map(|b| b.capacity() * 4).sum();
    if pool.len() < MAX_BUFFERS && bytes + v.capacity() * 4 <= MAX_BYTES {
        pool.push(v);
    }
}

/// Frees every kept buffer (for long-running processes that are done detecting).
pub fn release_buffers() {
    let drained = std::mem::take(&mut *POOL.lock().unwrap_or_else(|e| e.into_inner()));
    drop(drained);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_reused_with_the_asked_length() {
        let mut v = take(10_000);
        assert_eq!(v.len(), 10_000);
        v.iter_mut().for_each(|x| *x = 7.0);
        let ptr = v.as_ptr();
        give(v);
        // Another test may take it first; either way the length is exact.
        let w = take(9_000);
        assert_eq!(w.len(), 9_000);
        if w.as_ptr() == ptr {
            assert!(w.capacity() >= 10_000);
        }
        let big = take(20_000);
        assert_eq!(big.len(), 20_000);
        give(w);
        give(big);
        give(vec![1.0; 10]); // tiny: dropped, not kept
        release_buffers();
    }
}
