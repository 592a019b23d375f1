//! The closed set of differentiable ops and reverse-mode differentiation over them.
//!
//! Adding an op = one `Op` variant and its two input lists (`op.rs`), its forward (in
//! `ops/` / `fused.rs`), its arm in [`backward_step`] and its gradient check in
//! `tests/tensor/gradcheck.rs`.
//!
//! Order: ids are handed out by a monotonic counter, so every op output has a larger id than
//! its inputs and processing nodes by descending id is a reverse topological order. The
//! reachable graph is collected with an explicit stack: no recursion anywhere.

use crate::fused;
use crate::matmul::{batched_gemm, Operand};
use crate::op::{MatmulDims, Op};
use crate::ops::{broadcast_zip, permute_data, split_elems, DROPOUT_CHUNK};
use crate::shape::{broadcast_to, sum_to_shape, MAX_RANK};
use crate::tensor::{Tensor, TensorId};
use rayon::prelude::*;
use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// Ids are distinct counters: one multiply spreads them well enough, and SipHash would be a
/// visible share of a small graph's backward pass.
#[derive(Default)]
pub(crate) struct IdHasher(u64);

impl Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (v ^ (v >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

type IdMap<V> = HashMap<TensorId, V, BuildHasherDefault<IdHasher>>;
type IdSet = HashSet<TensorId, BuildHasherDefault<IdHasher>>;

/// Gradients of the leaves (parameters) of one backward pass, keyed by tensor id.
#[derive(Default, Clone)]
pub struct GradStore {
    grads: IdMap<Tensor>,
}

impl std::fmt::Debug for GradStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GradStore")
            .field("len", &self.grads.len())
            .finish()
    }
}

impl GradStore {
    pub fn new() -> GradStore {
        GradStore::default()
    }

    /// The gradient of `t`, if it is a leaf reached by the backward pass.
    pub fn get(&self, t: &Tensor) -> Option<&Tensor> {
        self.grads.get(&t.id())
    }

    pub fn get_id(&self, id: TensorId) -> Option<&Tensor> {
        self.grads.get(&id)
    }

    pub fn remove(&mut self, t: &Tensor) -> Option<Tensor> {
        self.grads.remove(&t.id())
    }

    /// Sets (replaces) the gradient stored for `t`.
    #[track_caller]
    pub fn insert(&mut self, t: &Tensor, grad: Tensor) {
        assert!(
            grad.shape() == t.shape(),
            "GradStore::insert: gradient {:?} for tensor {:?}",
            grad.shape(),
            t.shape()
        );
        self.grads.insert(t.id(), grad.detach());
    }

    pub fn len(&self) -> usize {
        self.grads.len()
    }

    pub fn is_empty(&self) -> bool {
        self.grads.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = (TensorId, &Tensor)> {
        self.grads.iter().map(|(k, v)| (*k, v))
    }

    /// Adds every gradient of `other` into this store (summing half-batch gradients computed
    /// on two threads against the same parameters).
    #[track_caller]
    pub fn accumulate(&mut self, other: GradStore) {
        for (id, g) in other.grads {
            match self.grads.remove(&id) {
                Some(mine) => {
                    assert!(
                        mine.shape() == g.shape(),
                        "GradStore::accumulate: gradient shapes {:?} and {:?} for one tensor",
                        mine.shape(),
                        g.shape()
                    );
                    let mut mine = mine;
                    // In place when this store holds the only reference (the usual case).
                    mine.update_data(|d| d.iter_mut().zip(g.data()).for_each(|(a, b)| *a += b));
                    self.grads.insert(id, mine);
                }
                None => {
                    self.grads.insert(id, g);
                }
            }
        }
    }

    /// Multiplies every gradient by `c` (e.g. averaging accumulated stores).
    pub fn scale(&mut self, c: f32) {
        for g in self.grads.values_mut() {
            g.update_data(|d| d.iter_mut().for_each(|x| *x *= c));
        }
    }
}

/// Every tensor reachable from `root` through recorded ops that needs a gradient.
pub(crate) fn reachable(root: &Tensor) -> Vec<Tensor> {
    let mut seen = IdSet::default();
    let mut out = Vec::new();
    let mut stack = vec![root.clone()];
    seen.insert(root.id());
    while let Some(t) = stack.pop() {
        if let Some(op) = &t.0.op {
            op.for_each_input(|x| {
                if x.requires_grad() && seen.insert(x.id()) {
                    stack.push(x.clone());
                }
            });
        }
        out.push(t);
    }
    out
}

impl Tensor {
    /// Gradients of this one-element tensor w.r.t. every leaf that requires a gradient.
    #[track_caller]
    pub fn backward(&self) -> GradStore {
        assert!(
            self.numel() == 1,
            "backward: the loss must have one element, got shape {:?} (use backward_with)",
            self.shape()
        );
        self.backward_with(&Tensor::make(vec![1.0], *self.shp(), None))
    }

    /// Vector-Jacobian product: backpropagates `seed` (the gradient of some scalar w.r.t.
    /// this tensor, same shape) and returns the leaf gradients.
    ///
    /// Each intermediate gradient is dropped as soon as it has been pushed to the op's
    /// inputs; gradients of a tensor used several times are summed.
    #[track_caller]
    pub fn backward_with(&self, seed: &Tensor) -> GradStore {
        assert!(
            seed.shape() == self.shape(),
            "backward_with: seed {:?} for tensor {:?}",
            seed.shape(),
            self.shape()
        );
        let mut store = GradStore::new();
        if !self.requires_grad() {
            return store;
        }
        let mut nodes = reachable(self);
        nodes.sort_unstable_by_key(|t| std::cmp::Reverse(t.id()));
        let mut pending: IdMap<Vec<f32>> = IdMap::default();
        #[cfg(test)]
        PEAK_PENDING.with(|p| p.set(0));
        pending.insert(self.id(), seed.to_vec());
        for node in nodes {
            let Some(grad) = pending.remove(&node.id()) else {
                continue;
            };
            match &node.0.op {
                Some(op) => {
                    backward_step(op, &node, grad, &mut |t: &Tensor, g: Vec<f32>| {
                        accumulate(&mut pending, t, g)
                    });
                    #[cfg(test)]
                    PEAK_PENDING.with(|p| p.set(p.get().max(pending.len())));
                }
                None => {
                    let shape = *node.shp();
                    store
                        .grads
                        .insert(node.id(), Tensor::make(grad, shape, None));
                }
            }
        }
        store
    }
}

#[cfg(test)]
thread_local! {
    /// Most gradients held at once by the last backward pass on this thread.
    pub(crate) static PEAK_PENDING: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn accumulate(pending: &mut IdMap<Vec<f32>>, t: &Tensor, g: Vec<f32>) {
    debug_assert_eq!(g.len(), t.numel(), "gradient size for {:?}", t.shape());
    match pending.get_mut(&t.id()) {
        Some(acc) => acc.iter_mut().zip(&g).for_each(|(a, b)| *a += b),
        None => {
            pending.insert(t.id(), g);
        }
    }
}

/// `push(x, f(i, g[i]))` for an elementwise op, computed in place in `g` (no longer needed).
fn unary(
    x: &Tensor,
    mut g: Vec<f32>,
    push: &mut dyn FnMut(&Tensor, Vec<f32>),
    f: &(dyn Fn(usize, f32) -> f32 + Sync),
) {
    if !x.requires_grad() {
        return;
    }
    if split_elems(g.len()) {
        g.par_iter_mut()
            .enumerate()
            .with_min_len(4096)
            .for_each(|(i, gv)| *gv = f(i, *gv));
    } else {
        g.iter_mut().enumerate().for_each(|(i, gv)| *gv = f(i, *gv));
    }
    push(x, g);
}

/// Pushes the gradient of `out` (produced by `op`) to the op's inputs that need one.
fn backward_step(op: &Op, out: &Tensor, g: Vec<f32>, push: &mut dyn FnMut(&Tensor, Vec<f32>)) {
    let so = *out.shp();
    let y = out.data();
    match op {
        Op::Add(a, b) => match (a.requires_grad(), b.requires_grad()) {
            (true, true) => {
                push(a, sum_to_shape(crate::pool::copy_of(&g), &so, a.shp()));
                push(b, sum_to_shape(g, &so, b.shp()));
            }
            (true, false) => push(a, sum_to_shape(g, &so, a.shp())),
            (false, true) => push(b, sum_to_shape(g, &so, b.shp())),
            (false, false) => {}
        },
        Op::Sub(a, b) => {
            if a.requires_grad() {
                push(a, sum_to_shape(crate::pool::copy_of(&g), &so, a.shp()));
            }
            if b.requires_grad() {
                let neg: Vec<f32> = g.iter().map(|v| -v).collect();
                push(b, sum_to_shape(neg, &so, b.shp()));
            }
        }
        Op::Mul(a, b) => {
            if a.requires_grad() {
                let (ga, _) =
                    broadcast_zip("mul backward", &g, &so, b.data(), b.shp(), |g, b| g * b);
                push(a, sum_to_shape(ga, &so, a.shp()));
            }
            if b.requires_grad() {
                let (gb, _) =
                    broadcast_zip("mul backward", &g, &so, a.data(), a.shp(), |g, a| g * a);
                push(b, sum_to_shape(gb, &so, b.shp()));
            }
        }
        Op::Div(a, b) => {
            if a.requires_grad() {
                let (ga, _) =
                    broadcast_zip("div backward", &g, &so, b.data(), b.shp(), |g, b| g / b);
                push(a, sum_to_shape(ga, &so, a.shp()));
            }
            if b.requires_grad() {
                // d(a/b)/db = -(a/b)/b = -y/b.
                let gy: Vec<f32> = g.iter().zip(y).map(|(g, y)| -g * y).collect();
                let (gb, _) =
                    broadcast_zip("div backward", &gy, &so, b.data(), b.shp(), |t, b| t / b);
                push(b, sum_to_shape(gb, &so, b.shp()));
            }
        }
        Op::AddScalar(x) => {
            if x.requires_grad() {
                push(x, g);
            }
        }
        Op::MulScalar(x, c) => unary(x, g, push, &|_, gv| gv * c),
        Op::Powf(x, p) => {
            let xd = x.data();
            unary(x, g, push, &|i, gv| gv * p * xd[i].powf(p - 1.0))
        }
        Op::Neg(x) => unary(x, g, push, &|_, gv| -gv),
        Op::Exp(x) => unary(x, g, push, &|i, gv| gv * y[i]),
        Op::Log(x) => {
            let xd = x.data();
            unary(x, g, push, &|i, gv| gv / xd[i])
        }
        Op::Tanh(x) => unary(x, g, push, &|i, gv| gv * (1.0 - y[i] * y[i])),
        Op::Sigmoid(x) => unary(x, g, push, &|i, gv| gv * y[i] * (1.0 - y[i])),
        Op::Relu(x) => {
            if x.requires_grad() {
                let mut g = g;
                let relu = |g: &mut [f32], x: &[f32]| {
                    for (gv, &xv) in g.iter_mut().zip(x) {
                        *gv = if xv > 0.0 { *gv } else { 0.0 };
                    }
                };
                if split_elems(g.len()) {
                    g.par_chunks_mut(DROPOUT_CHUNK)
                        .zip(x.data().par_chunks(DROPOUT_CHUNK))
                        .for_each(|(g, x)| relu(g, x));
                } else {
                    relu(&mut g, x.data());
                }
                push(x, g);
            }
        }
        Op::Sqrt(x) => unary(x, g, push, &|i, gv| gv * 0.5 / y[i]),
        Op::Sum { input, keep, scale } => {
            if input.requires_grad() {
                let mut gi = broadcast_to(&g, keep, input.shp());
                if *scale != 1.0 {
                    gi.iter_mut().for_each(|v| *v *= scale);
                }
                push(input, gi);
            }
        }
        Op::Matmul {
            a,
            b,
            dims: d,
            bias,
        } => {
            if let Some(c) = bias.as_ref().filter(|c| c.requires_grad()) {
                // Column sums of the output gradient, placed at the block's rows.
                let mut gc = vec![0.0f32; c.numel()];
                let block = &mut gc[d.b_start..d.b_start + d.n];
                for row in g.chunks_exact(d.n.max(1)) {
                    block.iter_mut().zip(row).for_each(|(s, v)| *s += v);
                }
                push(c, gc);
            }
            matmul_backward(a, b, d, &g, push)
        }
        Op::Reshape(x) => {
            if x.requires_grad() {
                push(x, g);
            }
        }
        Op::Permute { input, perm } => {
            if input.requires_grad() {
                let r = so.rank();
                let mut inv = [0usize; MAX_RANK];
                for i in 0..r {
                    inv[perm[i]] = i;
                }
                push(input, permute_data(&g, &so, &inv));
            }
        }
        Op::Narrow { input, axis, start } => {
            if input.requires_grad() {
                let si = input.shp();
                let (outer, size, inner) = si.split_at_axis(*axis);
                let len = so[*axis];
                let mut gi = crate::pool::zeros(si.numel());
                for o in 0..outer {
                    let dst = (o * size + start) * inner;
                    let src = o * len * inner;
                    gi[dst..dst + len * inner].copy_from_slice(&g[src..src + len * inner]);
                }
                push(input, gi);
            }
        }
        Op::Cat { inputs, axis } => {
            let (_, total, inner) = so.split_at_axis(*axis);
            let mut offset = 0;
            for t in inputs {
                let len = t.shp()[*axis];
                let piece = len * inner;
                if t.requires_grad() {
                    let mut gi = crate::pool::take(t.numel());
                    if piece > 0 {
                        for (o, dst) in gi.chunks_exact_mut(piece).enumerate() {
                            let src = (o * total + offset) * inner;
                            dst.copy_from_slice(&g[src..src + piece]);
                        }
                    }
                    push(t, gi);
                }
                offset += len;
            }
        }
        Op::IndexSelect {
            input,
            axis,
            indices,
        } => {
            if input.requires_grad() {
                let si = input.shp();
                let (outer, size, inner) = si.split_at_axis(*axis);
                let k = indices.len();
                let mut gi = crate::pool::zeros(si.numel());
                for o in 0..outer {
                    for (j, &idx) in indices.iter().enumerate() {
                        let dst = (o * size + idx) * inner;
                        let src = (o * k + j) * inner;
                        gi[dst..dst + inner]
                            .iter_mut()
                            .zip(&g[src..src + inner])
                            .for_each(|(a, b)| *a += b);
                    }
                }
                push(input, gi);
            }
        }
        Op::Gather {
            input,
            axis,
            indices,
        } => {
            if input.requires_grad() {
                let si = input.shp();
                let (outer, size, inner) = si.split_at_axis(*axis);
                let k = so[*axis];
                let mut gi = crate::pool::zeros(si.numel());
                for o in 0..outer {
                    for j in 0..k {
                        let idx = indices[o * k + j];
                        let dst = (o * size + idx) * inner;
                        let src = (o * k + j) * inner;
                        gi[dst..dst + inner]
                            .iter_mut()
                            .zip(&g[src..src + inner])
                            .for_each(|(a, b)| *a += b);
                    }
                }
                push(input, gi);
            }
        }
        Op::MaskedFill { input, mask } => {
            if input.requires_grad() {
                let (gi, _) = broadcast_zip(
                    "masked_fill backward",
                    &g,
                    &so,
                    mask.data(),
                    mask.shp(),
                    |g, m| {
                        if m != 0.0 {
                            0.0
                        } else {
                            g
                        }
                    },
                );
                push(input, gi);
            }
        }
        Op::Dropout { input, p, seed } => {
            if input.requires_grad() {
                // The forward's mask, regenerated: kept values pass scaled, dropped ones get 0.
                let mask = crate::rng::DropMask::new(*seed, *p);
                let mut g = g;
                if split_elems(g.len()) {
                    g.par_chunks_mut(DROPOUT_CHUNK)
                        .enumerate()
                        .for_each(|(c, gc)| mask.apply_in_place(c * DROPOUT_CHUNK, gc));
                } else {
                    mask.apply_in_place(0, &mut g);
                }
                push(input, g);
            }
        }
        Op::Softmax(x) => {
            if x.requires_grad() {
                push(x, fused::softmax_backward(y, &g, so[so.rank() - 1]));
            }
        }
        Op::LogSoftmax(x) => {
            if x.requires_grad() {
                push(x, fused::log_softmax_backward(y, &g, so[so.rank() - 1]));
            }
        }
        Op::CrossEntropy {
            logits,
            targets,
            weights,
            lse,
            reduction,
            scale,
        } => {
            if logits.requires_grad() {
                let s = logits.shp();
                push(
                    logits,
                    fused::cross_entropy_backward(
                        logits.data(),
                        s[s.rank() - 1],
                        targets,
                        weights.as_deref(),
                        lse,
                        *reduction,
                        *scale,
                        &g,
                    ),
                );
            }
        }
        Op::LayerNorm {
            input,
            gamma,
            beta,
            stats,
        } => {
            let (dx, dgamma, dbeta) =
                fused::layer_norm_backward(input.data(), gamma.data(), stats, &g);
            if input.requires_grad() {
                push(input, dx);
            }
            if gamma.requires_grad() {
                push(gamma, dgamma);
            }
            if beta.requires_grad() {
                push(beta, dbeta);
            }
        }
        Op::BivariateNll { params, targets } => {
            if params.requires_grad() {
                let p = params.data();
                let t = targets.data();
                // Every value is written below.
                let mut gp = crate::pool::take(p.len());
                for (i, gv) in g.iter().enumerate() {
                    let (_, d) = fused::nll_terms(&p[i * 5..i * 5 + 5], &t[i * 2..i * 2 + 2]);
                    for c in 0..5 {
                        gp[i * 5 + c] = (*gv as f64 * d[c]) as f32;
                    }
                }
                push(params, gp);
            }
        }
        Op::Attention {
            q,
            k,
            v,
            dims,
            weights,
        } => {
            let inputs = [q, k, v];
            let grads = crate::attention::attention_backward(inputs, dims, weights, &g);
            for (t, gi) in inputs.into_iter().zip(grads) {
                if let Some(gi) = gi {
                    if t.requires_grad() {
                        push(t, gi);
                    }
                }
            }
        }
        Op::EmbeddedProjection { inputs, saved } => {
            crate::embedded::backward(inputs, saved, &g, push)
        }
    }
}

/// For `C = op(A) op(B)`: `d op(A) = dC op(B)^T` and `d op(B) = op(A)^T dC`, rewritten on the
/// stored (possibly transposed) operands so no transpose is ever materialised.
fn matmul_backward(
    a: &Tensor,
    b: &Tensor,
    d: &MatmulDims,
    g: &[f32],
    push: &mut dyn FnMut(&Tensor, Vec<f32>),
) {
    let grad = |trans: bool| Operand {
        data: g,
        rows: d.m,
        cols: d.n,
        trans,
        batched: true,
    };
    let a_op = |trans: bool| Operand {
        data: a.data(),
        rows: d.a_rows,
        cols: d.a_cols,
        trans,
        batched: d.a_batched,
    };
    // Only a shared 2-D weight can be used by a row block; a batched `b` is used whole.
    let b_block = if d.b_batched {
        0..b.numel()
    } else {
        d.b_start * d.b_cols..(d.b_start + d.b_rows) * d.b_cols
    };
    let b_op = |trans: bool| Operand {
        data: &b.data()[b_block.clone()],
        rows: d.b_rows,
        cols: d.b_cols,
        trans,
        batched: d.b_batched,
    };
    if a.requires_grad() {
        let mut ga = crate::pool::take(a.numel());
        if !d.trans_a {
            // dA = dC · op(B)^T
            batched_gemm(
                &mut ga,
                d.a_batched,
                false,
                d.batch,
                grad(false),
                b_op(!d.trans_b),
            );
        } else {
            // A stored as op(A)^T: dA = op(B) · dC^T
            batched_gemm(
                &mut ga,
                d.a_batched,
                false,
                d.batch,
                b_op(d.trans_b),
                grad(true),
            );
        }
        push(a, ga);
    }
    if b.requires_grad() {
        let whole = b_block.len() == b.numel();
        let mut gb_full = if whole {
            crate::pool::take(b.numel())
        } else {
            crate::pool::zeros(b.numel())
        };
        let gb = &mut gb_full[b_block.clone()];
        if !d.trans_b {
            // dB = op(A)^T · dC
            batched_gemm(
                gb,
                d.b_batched,
                false,
                d.batch,
                a_op(!d.trans_a),
                grad(false),
            );
        } else {
            // B stored as op(B)^T: dB = dC^T · op(A)
            batched_gemm(gb, d.b_batched, false, d.batch, grad(true), a_op(d.trans_a));
        }
        push(b, gb_full);
    }
}

#[cfg(test)]
mod tests {
    use super::PEAK_PENDING;
    use crate::Tensor;

    #[test]
    fn intermediate_gradients_are_freed_once_consumed() {
        // A chain of 1000 ops holds at most one pending gradient at a time.
        let x = Tensor::param(vec![1.0, 2.0], &[2]);
        let mut y = x.clone();
        for _ in 0..1000 {
            y = y.tanh().mul_scalar(1.5);
        }
        let g = y.sum_all().backward();
        assert_eq!(g.len(), 1);
        assert!(PEAK_PENDING.with(|p| p.get()) <= 1);
        // Two branches joined at the end: at most both branches at once.
        let a = x.exp().mul_scalar(2.0).tanh();
        let b = x.sqrt().mul_scalar(3.0).tanh();
        a.add(&b).sum_all().backward();
        assert!(PEAK_PENDING.with(|p| p.get()) <= 2);
    }
}
