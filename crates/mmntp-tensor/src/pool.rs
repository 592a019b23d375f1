//! Process-wide reuse of output buffers.
//!
//! A training step allocates the same activations and gradients every time. A fresh large
//! allocation costs page faults and the kernel's zeroing of every page (about 6,700 faults
//! per paper-sized step before this pool was shared), a fresh small one a `memset`; a reused
//! one nothing. The pool is shared by all threads because buffers are often freed on another
//! thread than the one that made them (half-batch gradients are summed and dropped on the
//! caller's thread). Only call sites that overwrite every element use [`take`].

use std::collections::BTreeMap;
use std::sync::Mutex;

/// Buffers smaller than this (in values) go through the allocator as usual.
pub(crate) const MIN_POOLED: usize = 1 << 10;
/// Larger buffers are not kept: one huge tensor must not stay pinned after its use.
const MAX_POOLED: usize = 1 << 24;
/// At most this many values (256 MiB) sit idle in the pool; a buffer given back beyond that
/// is freed. A paper-sized training step with two half-batches holds about this much live,
/// so the pool never keeps more than the step itself used.
const MAX_IDLE_VALUES: usize = 1 << 26;

struct Idle {
    /// Idle buffers by capacity (a step asks for the same sizes every time).
    by_capacity: BTreeMap<usize, Vec<Vec<f32>>>,
    values: usize,
}

static IDLE: Mutex<Idle> = Mutex::new(Idle {
    by_capacity: BTreeMap::new(),
    values: 0,
});

fn idle() -> std::sync::MutexGuard<'static, Idle> {
    // A panic while holding the lock leaves the map valid: keep using it.
    IDLE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A buffer of `n` values with unspecified contents: the caller must overwrite all of them.
pub(crate) fn take(n: usize) -> Vec<f32> {
    if (MIN_POOLED..=MAX_POOLED).contains(&n) {
        let mut idle = idle();
        // The smallest idle buffer that fits, at most twice the size asked for.
        let cap = idle
            .by_capacity
            .range(n..=2 * n)
            .next()
            .map(|(&cap, _)| cap);
        if let Some(cap) = cap {
            let list = idle.by_capacity.get_mut(&cap).expect("key just found");
            let mut v = list.pop().expect("lists are never left empty");
            if list.is_empty() {
                idle.by_capacity.remove(&cap);
            }
            idle.values -= cap;
            drop(idle);
            // Within capacity: no reallocation, and only values beyond the old length are
            // written.
            v.resize(n, 0.0);
            return v;
        }
    }
    vec![0.0; n]
}

/// `n` zeros, in a reused buffer when large enough.
pub(crate) fn zeros(n: usize) -> Vec<f32> {
    let mut v = take(n);
    v.fill(0.0);
    v
}

/// A copy of `x`, in a reused buffer when large enough.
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
    if idle.values + cap > MAX_IDLE_VALUES {
        return;
    }
    idle.values += cap;
    idle.by_capacity.entry(cap).or_default().push(v);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_a_returned_buffer_of_similar_size() {
        // A size no other test in this binary uses, so parallel tests do not take it.
        let n = MIN_POOLED * 97 + 13;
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
        // A reused buffer is zeroed on request.
        let z = zeros(n);
        assert_eq!(z.as_ptr(), ptr);
        assert!(z.iter().all(|&x| x == 0.0));
    }
}
