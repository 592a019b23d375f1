//! Process-wide reuse of large buffers.
//!
//! A training step allocates the same large activations and gradients every time. A fresh
//! large allocation costs page faults and the kernel's zeroing of every page (about 7,000
//! faults per paper-sized step before this pool covered the gradients), a reused one
//! nothing. The pool is shared by all threads because buffers are often freed on another
//! thread than the one that made them (half-batch gradients are summed and dropped on the
//! caller's thread). Only call sites that overwrite every element use [`take`].

use std::sync::Mutex;

/// Buffers smaller than this (in values) go through the allocator as usual.
pub(crate) const MIN_POOLED: usize = 1 << 14;
/// Larger buffers are not kept: one huge tensor must not stay pinned after its use.
const MAX_POOLED: usize = 1 << 24;
/// At most this many values (256 MiB) sit idle in the pool; the oldest go first. A training
/// step's graph is about this size for the paper model with two half-batches, so the idle
/// set never exceeds what the step itself held live.
const MAX_IDLE_VALUES: usize = 1 << 26;

struct Idle {
    buffers: Vec<Vec<f32>>,
    values: usize,
}

static IDLE: Mutex<Idle> = Mutex::new(Idle {
    buffers: Vec::new(),
    values: 0,
});

fn idle() -> std::sync::MutexGuard<'static, Idle> {
    // A panic while holding the lock leaves the list valid: keep using it.
    IDLE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A buffer of `n` values with unspecified contents: the caller must overwrite all of them.
pub(crate) fn take(n: usize) -> Vec<f32> {
    if (MIN_POOLED..=MAX_POOLED).contains(&n) {
        let mut idle = idle();
        // The smallest buffer that fits, so a big one is not spent on a small request.
        let best = idle
            .buffers
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= n && v.capacity() <= 2 * n)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        if let Some(i) = best {
            let mut v = idle.buffers.remove(i);
            idle.values -= v.capacity();
            drop(idle);
            // Within capacity: no reallocation, and only the values beyond the old length
            // are written.
            v.resize(n, 0.0);
            return v;
        }
    }
    vec![0.0; n]
}

/// `n` zeros, in a reused buffer when large.
pub(crate) fn zeros(n: usize) -> Vec<f32> {
    let mut v = take(n);
    v.fill(0.0);
    v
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

/// Hands a no-longer-used buffer back for reuse.
pub(crate) fn give(v: Vec<f32>) {
    let cap = v.capacity();
    if !(MIN_POOLED..=MAX_POOLED).contains(&cap) {
        return;
    }
    let mut idle = idle();
    idle.values += cap;
    idle.buffers.push(v);
    while idle.values > MAX_IDLE_VALUES {
        let old = idle.buffers.remove(0);
        idle.values -= old.capacity();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_a_returned_buffer_of_similar_size() {
        // Sizes no other test in this binary uses, so parallel tests do not take them.
        let n = MIN_POOLED * 7 + 13;
        let v = vec![1.0f32; n];
        let ptr = v.as_ptr();
        give(v);
        let w = take(n - 10);
        assert_eq!(w.as_ptr(), ptr);
        assert_eq!(w.len(), n - 10);
        // Far smaller requests do not pin a big buffer; small ones bypass the pool.
        give(w);
        let small = take(n / 3);
        assert_ne!(small.as_ptr(), ptr);
        assert_eq!(take(8), vec![0.0; 8]);
        assert!(zeros(n).iter().all(|&x| x == 0.0));
    }
}
