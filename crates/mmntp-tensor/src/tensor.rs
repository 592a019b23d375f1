//! The tensor handle, its graph node, constructors and the grad-recording switch.

use crate::error::TensorError;
use crate::op::Op;
use crate::shape::Shape;
use std::cell::Cell;
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Identity of one tensor value. Ids grow monotonically, so an op's output always has a
/// larger id than its inputs: descending id order is a reverse topological order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TensorId(u64);

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

impl TensorId {
    pub(crate) fn fresh() -> TensorId {
        TensorId(NEXT_ID.fetch_add(1, Ordering::Relaxed))
    }
}

pub(crate) struct Node {
    pub(crate) id: TensorId,
    pub(crate) shape: Shape,
    /// Shared so that `reshape`, `detach` and clones cost no copy.
    pub(crate) storage: Arc<Vec<f32>>,
    pub(crate) requires_grad: bool,
    /// The op that produced this value, present only when a gradient must flow through it.
    pub(crate) op: Option<Op>,
}

impl Drop for Node {
    // A chain of 10^5 recorded ops is 10^5 nested Arcs: the default drop would recurse once
    // per node and overflow the stack. Unlink iteratively instead.
    fn drop(&mut self) {
        if let Some(buffer) = Arc::get_mut(&mut self.storage) {
            crate::pool::give(std::mem::take(buffer));
        }
        let Some(op) = self.op.take() else { return };
        let mut pending: Vec<Tensor> = Vec::new();
        op.into_inputs(&mut pending);
        while let Some(t) = pending.pop() {
            if let Ok(mut node) = Arc::try_unwrap(t.0) {
                if let Some(op) = node.op.take() {
                    op.into_inputs(&mut pending);
                }
            }
        }
    }
}

/// An immutable, row-major, contiguous `f32` tensor.
///
/// Cloning is cheap (an `Arc` bump) and keeps the same id, so a clone is the same graph
/// value. Every op returns a new contiguous tensor; `reshape` and `detach` share storage.
#[derive(Clone)]
pub struct Tensor(pub(crate) Arc<Node>);

thread_local! {
    static NO_GRAD_DEPTH: Cell<usize> = const { Cell::new(0) };
    static SEQUENTIAL_DEPTH: Cell<usize> = const { Cell::new(0) };
}

/// Whether ops on this thread may split their work across rayon threads (false inside
/// [`sequential`]).
pub(crate) fn parallel_allowed() -> bool {
    SEQUENTIAL_DEPTH.with(|d| d.get() == 0)
}

/// Runs `f` with every op on this thread computed on this thread alone: no matrix product,
/// elementwise kernel or attention block is split across the rayon pool.
///
/// For callers that already keep every core busy with independent work (two half-batches on
/// two threads): nested splitting would only add hand-offs and barrier waits. Results are
/// bit-identical either way, as no op's arithmetic depends on how its work is split.
pub fn sequential<R>(f: impl FnOnce() -> R) -> R {
    struct Guard;
    impl Drop for Guard {
        fn drop(&mut self) {
            SEQUENTIAL_DEPTH.with(|d| d.set(d.get() - 1));
        }
    }
    SEQUENTIAL_DEPTH.with(|d| d.set(d.get() + 1));
    let _guard = Guard;
    f()
}

/// Whether ops on this thread currently record a graph.
pub fn is_grad_enabled() -> bool {
    NO_GRAD_DEPTH.with(|d| d.get() == 0)
}

/// Runs `f` with graph recording switched off on this thread: no op is recorded and no
/// output requires a gradient, so inference allocates no graph.
pub fn no_grad<R>(f: impl FnOnce() -> R) -> R {
    let _guard = NoGradGuard::new();
    f()
}

/// RAII form of [`no_grad`]: recording is off on this thread while the guard lives.
#[derive(Debug)]
pub struct NoGradGuard {
    // Thread-local state: the guard must be dropped on the thread that made it.
    _not_send: std::marker::PhantomData<*const ()>,
}

impl NoGradGuard {
    #[allow(clippy::new_without_default)]
    pub fn new() -> NoGradGuard {
        NO_GRAD_DEPTH.with(|d| d.set(d.get() + 1));
        NoGradGuard {
            _not_send: std::marker::PhantomData,
        }
    }
}

impl Drop for NoGradGuard {
    fn drop(&mut self) {
        NO_GRAD_DEPTH.with(|d| d.set(d.get() - 1));
    }
}

impl Tensor {
    pub(crate) fn make(data: Vec<f32>, shape: Shape, op: Option<Op>) -> Tensor {
        debug_assert_eq!(data.len(), shape.numel());
        Tensor(Arc::new(Node {
            id: TensorId::fresh(),
            shape,
            storage: Arc::new(data),
            requires_grad: op.is_some(),
            op,
        }))
    }

    /// Output of an op: records `op()` only when grad mode is on and an input needs a grad.
    #[inline]
    pub(crate) fn from_op(
        data: Vec<f32>,
        shape: Shape,
        needs_grad: bool,
        op: impl FnOnce() -> Op,
    ) -> Tensor {
        let op = if needs_grad && is_grad_enabled() {
            Some(op())
        } else {
            None
        };
        Tensor::make(data, shape, op)
    }

    /// A constant tensor; fails when `data.len()` does not match `shape`.
    pub fn from_vec(data: Vec<f32>, shape: &[usize]) -> Result<Tensor, TensorError> {
        let s = Shape::new(shape)?;
        if s.numel() != data.len() {
            return Err(TensorError::LengthMismatch {
                len: data.len(),
                shape: shape.to_vec(),
                expected: s.numel(),
            });
        }
        Ok(Tensor::make(data, s, None))
    }

    /// Like [`Tensor::from_vec`] but also rejects NaN and infinities, naming the tensor.
    pub fn from_vec_finite(
        name: &str,
        data: Vec<f32>,
        shape: &[usize],
    ) -> Result<Tensor, TensorError> {
        if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(TensorError::NonFinite {
                name: name.to_string(),
                index,
                value,
            });
        }
        Tensor::from_vec(data, shape)
    }

    /// A constant tensor; panics on a length mismatch (for literals in code and tests).
    #[track_caller]
    pub fn new(data: Vec<f32>, shape: &[usize]) -> Tensor {
        match Tensor::from_vec(data, shape) {
            Ok(t) => t,
            Err(e) => panic!("Tensor::new: {e}"),
        }
    }

    /// A trainable leaf: requires a gradient, which `backward` returns in the store.
    #[track_caller]
    pub fn param(data: Vec<f32>, shape: &[usize]) -> Tensor {
        Tensor::new(data, shape).to_param()
    }

    pub fn scalar(value: f32) -> Tensor {
        Tensor::make(vec![value], Shape::scalar(), None)
    }

    #[track_caller]
    pub fn full(shape: &[usize], value: f32) -> Tensor {
        let s = Shape::of(shape);
        Tensor::make(vec![value; s.numel()], s, None)
    }

    #[track_caller]
    pub fn zeros(shape: &[usize]) -> Tensor {
        Tensor::full(shape, 0.0)
    }

    #[track_caller]
    pub fn ones(shape: &[usize]) -> Tensor {
        Tensor::full(shape, 1.0)
    }

    /// Uniform values in `[low, high)` from a counter-based generator: same seed, same values.
    #[track_caller]
    pub fn rand_uniform(shape: &[usize], low: f32, high: f32, seed: u64) -> Tensor {
        let s = Shape::of(shape);
        let data = (0..s.numel())
            .map(|i| low + (high - low) * crate::rng::uniform01(seed, i as u64))
            .collect();
        Tensor::make(data, s, None)
    }

    /// Normal values `N(mean, std^2)` (Box-Muller on the counter-based generator).
    #[track_caller]
    pub fn randn(shape: &[usize], mean: f32, std: f32, seed: u64) -> Tensor {
        let s = Shape::of(shape);
        let data = (0..s.numel())
            .map(|i| mean + std * crate::rng::normal(seed, i as u64))
            .collect();
        Tensor::make(data, s, None)
    }

    /// A new trainable leaf sharing this tensor's storage (new id, no history).
    pub fn to_param(&self) -> Tensor {
        Tensor(Arc::new(Node {
            id: TensorId::fresh(),
            shape: self.0.shape,
            storage: self.0.storage.clone(),
            requires_grad: true,
            op: None,
        }))
    }

    /// A constant sharing this tensor's storage: gradients stop here.
    pub fn detach(&self) -> Tensor {
        Tensor(Arc::new(Node {
            id: TensorId::fresh(),
            shape: self.0.shape,
            storage: self.0.storage.clone(),
            requires_grad: false,
            op: None,
        }))
    }

    /// Changes the values in place (optimiser steps), keeping the id and grad flag.
    ///
    /// Copy-on-write: when the storage is shared (a clone, a reshape, a live graph), this
    /// tensor gets its own copy and the other holders keep the old values.
    pub fn update_data(&mut self, f: impl FnOnce(&mut [f32])) {
        if let Some(node) = Arc::get_mut(&mut self.0) {
            f(Arc::make_mut(&mut node.storage).as_mut_slice());
            return;
        }
        let mut data = self.0.storage.as_ref().clone();
        f(&mut data);
        self.0 = Arc::new(Node {
            id: self.0.id,
            shape: self.0.shape,
            storage: Arc::new(data),
            requires_grad: self.0.requires_grad,
            op: None,
        });
    }

    pub fn id(&self) -> TensorId {
        self.0.id
    }

    pub fn shape(&self) -> &[usize] {
        self.0.shape.dims()
    }

    pub(crate) fn shp(&self) -> &Shape {
        &self.0.shape
    }

    pub fn rank(&self) -> usize {
        self.0.shape.rank()
    }

    /// Size of one dimension.
    #[track_caller]
    pub fn dim(&self, axis: usize) -> usize {
        assert!(
            axis < self.rank(),
            "dim: axis {axis} out of range for shape {:?}",
            self.shape()
        );
        self.0.shape[axis]
    }

    pub fn numel(&self) -> usize {
        self.0.storage.len()
    }

    /// The values in row-major order.
    pub fn data(&self) -> &[f32] {
        &self.0.storage
    }

    pub fn to_vec(&self) -> Vec<f32> {
        self.0.storage.as_ref().clone()
    }

    /// The single value of a one-element tensor.
    #[track_caller]
    pub fn item(&self) -> f32 {
        assert_eq!(
            self.numel(),
            1,
            "item: tensor of shape {:?} has more than one value",
            self.shape()
        );
        self.0.storage[0]
    }

    /// Whether a gradient flows to this tensor (a parameter or a value computed from one).
    pub fn requires_grad(&self) -> bool {
        self.0.requires_grad
    }

    /// Whether this tensor has a recorded op (is an interior node of a graph).
    pub fn has_op(&self) -> bool {
        self.0.op.is_some()
    }

    /// Number of recorded op nodes reachable from this tensor (0 under `no_grad`).
    pub fn graph_len(&self) -> usize {
        crate::backprop::reachable(self)
            .iter()
            .filter(|t| t.has_op())
            .count()
    }

    /// Fails with [`TensorError::NonFinite`] if any value is NaN or infinite.
    pub fn check_finite(&self, name: &str) -> Result<(), TensorError> {
        match self.data().iter().enumerate().find(|(_, v)| !v.is_finite()) {
            Some((index, &value)) => Err(TensorError::NonFinite {
                name: name.to_string(),
                index,
                value,
            }),
            None => Ok(()),
        }
    }
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let d = self.data();
        write!(
            f,
            "Tensor(id={}, shape={:?}, grad={}",
            self.0.id.0,
            self.shape(),
            self.requires_grad()
        )?;
        if d.len() <= 16 {
            write!(f, ", data={d:?})")
        } else {
            write!(f, ", data=[{}, {}, ... {}])", d[0], d[1], d[d.len() - 1])
        }
    }
}
