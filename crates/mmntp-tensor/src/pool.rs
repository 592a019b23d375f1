//! Per-thread reuse of large output buffers.
//!
//! A training step allocates the same large activations and gradients every time; taking a
//! freed buffer back skips the allocator and, more to the point, the page faults or the
//! zeroing of a fresh one. Only call sites that overwrite every element use [`take`].

use std::cell::RefCell;

/// Buffers smaller than this (in values) go through the allocator as usual.
pub(crate) const MIN_POOLED: usize = 1 << 14;
/// Larger buffers are not kept: one huge tensor must not stay pinned after its use.
const MAX_POOLED: usize = 1 << 24;
/// At most this many idle buffers are kept per thread.
const MAX_IDLE: usize = 16;

thread_local! {
    static IDLE: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// A buffer of `n` values with unspecified contents: the caller must overwrite all of them.
pub(crate) fn take(n: usize) -> Vec<f32> {
    if n >= MIN_POOLED {
        let reused = IDLE
            .try_with(|idle| {
                let mut idle = idle.borrow_mut();
                let i = idle
                    .iter()
                    .position(|v| v.len() >= n && v.len() <= n + n / 2)?;
                Some(idle.swap_remove(i))
            })
            .ok()
            .flatten();
        if let Some(mut v) = reused {
            v.truncate(n);
            return v;
        }
    }
    vec![0.0; n]
}

/// A copy of `x`, in a reused buffer when large.
pub(crate) fn copy_of(x: &[f32]) -> Vec<f32> {
    if x.len() < MIN_POOLED {
        return x.to_vec();
    }
    let mut v = take(x.len());
    v.copy_from_slice(x);
    v
}

/// Hands a no-longer-used buffer back for reuse on this thread.
pub(crate) fn give(v: Vec<f32>) {
    if v.len() < MIN_POOLED || v.capacity() > MAX_POOLED {
        return;
    }
    // During thread teardown the pool may be gone: then the buffer is simply freed.
    let _ = IDLE.try_with(|idle| {
        let mut idle = idle.borrow_mut();
        if idle.len() < MAX_IDLE {
            idle.push(v);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_a_returned_buffer_of_similar_size() {
        let v = vec![1.0f32; MIN_POOLED * 2];
        let ptr = v.as_ptr();
        give(v);
        let w = take(MIN_POOLED * 2 - 10);
        assert_eq!(w.as_ptr(), ptr);
        assert_eq!(w.len(), MIN_POOLED * 2 - 10);
        // Far smaller requests do not pin a big buffer; small ones bypass the pool.
        give(w);
        let small = take(MIN_POOLED);
        assert_ne!(small.as_ptr(), ptr);
        assert_eq!(take(8), vec![0.0; 8]);
    }
}
