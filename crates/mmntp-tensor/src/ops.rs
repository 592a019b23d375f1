//! Forward passes of the elementwise, reduction, shape and indexing ops.
//!
//! Every op checks its shapes first and panics naming itself and the shapes (`#[track_caller]`
//! points at the caller). The graph is recorded through `Tensor::from_op`, only when an input
//! needs a gradient and grad mode is on.

use crate::matmul::{batched_gemm, Operand};
use crate::op::{MatmulDims, Op};
use crate::shape::{broadcast_shapes, for_each1, for_each2, is_suffix, Shape, MAX_RANK};
use crate::tensor::Tensor;
use rayon::prelude::*;
use std::sync::Arc;

/// Elementwise work above this many values is split across rayon threads.
pub(crate) const PAR_MIN_ELEMS: usize = 1 << 15;

/// Whether elementwise work over `n` values is split across rayon threads.
#[inline]
pub(crate) fn split_elems(n: usize) -> bool {
    n >= PAR_MIN_ELEMS && crate::tensor::parallel_allowed()
}

#[inline]
pub(crate) fn map(x: &[f32], f: impl Fn(f32) -> f32 + Sync + Send) -> Vec<f32> {
    if x.len() < crate::pool::MIN_POOLED {
        return x.iter().map(|&v| f(v)).collect();
    }
    let mut out = crate::pool::take(x.len());
    if split_elems(x.len()) {
        out.par_iter_mut()
            .zip(x.par_iter())
            .with_min_len(4096)
            .for_each(|(o, &v)| *o = f(v));
    } else {
        out.iter_mut().zip(x).for_each(|(o, &v)| *o = f(v));
    }
    out
}

#[inline]
pub(crate) fn zip_map(x: &[f32], y: &[f32], f: impl Fn(f32, f32) -> f32 + Sync + Send) -> Vec<f32> {
    if x.len() < crate::pool::MIN_POOLED {
        return x.iter().zip(y).map(|(&a, &b)| f(a, b)).collect();
    }
    let mut out = crate::pool::take(x.len());
    if split_elems(x.len()) {
        out.par_iter_mut()
            .zip(x.par_iter().zip(y.par_iter()))
            .with_min_len(4096)
            .for_each(|(o, (&a, &b))| *o = f(a, b));
    } else {
        out.iter_mut()
            .zip(x.iter().zip(y))
            .for_each(|(o, (&a, &b))| *o = f(a, b));
    }
    out
}

/// `f(x, y)` with NumPy broadcasting; fast paths for equal shapes, scalars and trailing-row
/// operands (biases, masks).
#[track_caller]
pub(crate) fn broadcast_zip(
    name: &str,
    x: &[f32],
    sx: &Shape,
    y: &[f32],
    sy: &Shape,
    f: impl Fn(f32, f32) -> f32 + Sync + Send,
) -> (Vec<f32>, Shape) {
    if sx == sy {
        return (zip_map(x, y, f), *sx);
    }
    let out = match broadcast_shapes(sx, sy) {
        Some(s) => s,
        None => panic!("{name}: shapes {sx} and {sy} do not broadcast"),
    };
    if out.numel() == 0 {
        return (Vec::new(), out);
    }
    if out == *sx && y.len() == 1 {
        let c = y[0];
        return (map(x, |a| f(a, c)), out);
    }
    if out == *sy && x.len() == 1 {
        let c = x[0];
        return (map(y, |b| f(c, b)), out);
    }
    // A trailing-row operand (a bias, positional encodings, a mask): row by row into a
    // reused buffer, every value written.
    if out == *sx && is_suffix(sy, sx) {
        let mut v = crate::pool::take(x.len());
        for (o, chunk) in v.chunks_exact_mut(y.len()).zip(x.chunks_exact(y.len())) {
            o.iter_mut()
                .zip(chunk.iter().zip(y))
                .for_each(|(o, (&a, &b))| *o = f(a, b));
        }
        return (v, out);
    }
    if out == *sy && is_suffix(sx, sy) {
        let mut v = crate::pool::take(y.len());
        for (o, chunk) in v.chunks_exact_mut(x.len()).zip(y.chunks_exact(x.len())) {
            o.iter_mut()
                .zip(x.iter().zip(chunk))
                .for_each(|(o, (&a, &b))| *o = f(a, b));
        }
        return (v, out);
    }
    let stx = crate::shape::broadcast_strides(sx, &out);
    let sty = crate::shape::broadcast_strides(sy, &out);
    let mut v = vec![0.0f32; out.numel()];
    for_each2(&out, &stx, &sty, |o, i, j| v[o] = f(x[i], y[j]));
    (v, out)
}

/// The input shape with the reduced `axes` set to 1.
#[track_caller]
fn keep_shape(name: &str, s: &Shape, axes: &[usize]) -> Shape {
    let mut k = *s;
    for &a in axes {
        assert!(a < s.rank(), "{name}: axis {a} out of range for shape {s}");
        k = k.with_dim(a, 1);
    }
    k
}

fn drop_axes(s: &Shape, axes: &[usize]) -> Shape {
    let dims: Vec<usize> = (0..s.rank())
        .filter(|d| !axes.contains(d))
        .map(|d| s[d])
        .collect();
    Shape::of(&dims)
}

/// Which reduction a loss applies to its per-sample values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduction {
    /// Per-sample values, shape of the inputs without the class/channel axis.
    None,
    /// `sum_i w_i l_i` (weights default to 1).
    Sum,
    /// `sum_i w_i l_i / sum_i w_i`, or the plain mean without weights; 0 when all weights are 0.
    Mean,
}

impl Tensor {
    // ---------------------------------------------------------------- binary, broadcasting

    /// `self + rhs` with broadcasting.
    #[track_caller]
    pub fn add(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "add",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a + b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Add(self.clone(), rhs.clone())
        })
    }

    /// `self - rhs` with broadcasting.
    #[track_caller]
    pub fn sub(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "sub",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a - b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Sub(self.clone(), rhs.clone())
        })
    }

    /// `self * rhs` elementwise with broadcasting.
    #[track_caller]
    pub fn mul(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "mul",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a * b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Mul(self.clone(), rhs.clone())
        })
    }

    /// `self / rhs` elementwise with broadcasting.
    #[track_caller]
    pub fn div(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "div",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a / b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Div(self.clone(), rhs.clone())
        })
    }

    // ---------------------------------------------------------------- scalar and unary

    pub fn add_scalar(&self, c: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x + c),
            *self.shp(),
            self.requires_grad(),
            || Op::AddScalar(self.clone()),
        )
    }

    pub fn sub_scalar(&self, c: f32) -> Tensor {
        self.add_scalar(-c)
    }

    pub fn mul_scalar(&self, c: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x * c),
            *self.shp(),
            self.requires_grad(),
            || Op::MulScalar(self.clone(), c),
        )
    }

    pub fn div_scalar(&self, c: f32) -> Tensor {
        self.mul_scalar(1.0 / c)
    }

    /// `c - self`.
    pub fn rsub_scalar(&self, c: f32) -> Tensor {
        self.neg().add_scalar(c)
    }

    /// `self^p` elementwise (keep `self > 0` for non-integer `p`).
    pub fn powf(&self, p: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x.powf(p)),
            *self.shp(),
            self.requires_grad(),
            || Op::Powf(self.clone(), p),
        )
    }

    /// `self * self`.
    pub fn square(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x * x),
            *self.shp(),
            self.requires_grad(),
            || Op::Powf(self.clone(), 2.0),
        )
    }

    #[allow(clippy::should_implement_trait)]
    pub fn neg(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| -x),
            *self.shp(),
            self.requires_grad(),
            || Op::Neg(self.clone()),
        )
    }

    pub fn exp(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::exp),
            *self.shp(),
            self.requires_grad(),
            || Op::Exp(self.clone()),
        )
    }

    pub fn log(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::ln),
            *self.shp(),
            self.requires_grad(),
            || Op::Log(self.clone()),
        )
    }

    pub fn tanh(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::tanh),
            *self.shp(),
            self.requires_grad(),
            || Op::Tanh(self.clone()),
        )
    }

    pub fn sigmoid(&self) -> Tensor {
        let f = |x: f32| {
            if x >= 0.0 {
                1.0 / (1.0 + (-x).exp())
            } else {
                let e = x.exp();
                e / (1.0 + e)
            }
        };
        Tensor::from_op(
            map(self.data(), f),
            *self.shp(),
            self.requires_grad(),
            || Op::Sigmoid(self.clone()),
        )
    }

    /// `max(x, 0)`; the gradient at exactly 0 is taken as 0.
    pub fn relu(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x.max(0.0)),
            *self.shp(),
            self.requires_grad(),
            || Op::Relu(self.clone()),
        )
    }

    pub fn sqrt(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::sqrt),
            *self.shp(),
            self.requires_grad(),
            || Op::Sqrt(self.clone()),
        )
    }

    // ---------------------------------------------------------------- reductions

    /// Sum over `axes`; `keepdim` keeps them as size-1 dims.
    #[track_caller]
    pub fn sum(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce("sum", axes, keepdim, 1.0)
    }

    /// Mean over `axes`; `keepdim` keeps them as size-1 dims.
    #[track_caller]
    pub fn mean(&self, axes: &[usize], keepdim: bool) -> Tensor {
        let keep = keep_shape("mean", self.shp(), axes);
        let count = self.numel() / keep.numel().max(1);
        self.reduce("mean", axes, keepdim, 1.0 / count.max(1) as f32)
    }

    /// Sum of all values, a scalar `[]`.
    pub fn sum_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.reduce("sum_all", &axes, false, 1.0)
    }

    /// Mean of all values, a scalar `[]`.
    pub fn mean_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.reduce("mean_all", &axes, false, 1.0 / self.numel().max(1) as f32)
    }

    #[track_caller]
    fn reduce(&self, name: &str, axes: &[usize], keepdim: bool, scale: f32) -> Tensor {
        let keep = keep_shape(name, self.shp(), axes);
        let mut v = crate::shape::reduce_sum(self.data(), self.shp(), &keep);
        if scale != 1.0 {
            v.iter_mut().for_each(|x| *x *= scale);
        }
        let out = if keepdim {
            keep
        } else {
            drop_axes(self.shp(), axes)
        };
        Tensor::from_op(v, out, self.requires_grad(), || Op::Sum {
            input: self.clone(),
            keep,
            scale,
        })
    }

    // ---------------------------------------------------------------- matrix products

    /// `self · rhs` over the last two dims; leading (batch) dims must match, or one side has
    /// none (a shared weight, broadcast over the other's batch).
    #[track_caller]
    pub fn matmul(&self, rhs: &Tensor) -> Tensor {
        self.matmul_ex(rhs, false, false)
    }

    /// `self · rhs^T` (attention scores `Q K^T`) without materialising the transpose.
    #[track_caller]
    pub fn matmul_t(&self, rhs: &Tensor) -> Tensor {
        self.matmul_ex(rhs, false, true)
    }

    /// `op(self) · op(rhs)` where `op` transposes the last two dims when its flag is set.
    #[track_caller]
    pub fn matmul_ex(&self, rhs: &Tensor, trans_a: bool, trans_b: bool) -> Tensor {
        self.matmul_impl(rhs, trans_a, trans_b, None, None)
    }

    /// A linear layer `self · W^T + bias` (`W [out, in]`, `bias [out]`) as one op: the bias is
    /// the product's starting value, so there is no separate broadcast add and no gradient
    /// copy for it.
    #[track_caller]
    pub fn linear(&self, weight: &Tensor, bias: &Tensor) -> Tensor {
        assert!(
            weight.rank() == 2 && bias.shape() == [weight.dim(0)],
            "linear: weight {:?} and bias {:?} (expected [out, in] and [out])",
            weight.shape(),
            bias.shape()
        );
        self.matmul_impl(weight, false, true, None, Some(bias))
    }

    /// [`Tensor::linear`] with rows `start..start + len` of `weight` and of `bias`, read in
    /// place (one of the q/k/v parts of a packed attention projection); their gradients are
    /// zero outside the block.
    #[track_caller]
    pub fn linear_rows(&self, weight: &Tensor, bias: &Tensor, start: usize, len: usize) -> Tensor {
        assert!(
            weight.rank() == 2 && bias.shape() == [weight.dim(0)] && start + len <= weight.dim(0),
            "linear_rows: rows {start}..{} of weight {:?} and bias {:?}",
            start + len,
            weight.shape(),
            bias.shape()
        );
        self.matmul_impl(weight, false, true, Some((start, len)), Some(bias))
    }

    /// `self · W[start..start + len]^T` for a matrix `W` `[rows, k]`: a product with a row
    /// block of a weight (one of the q/k/v parts of a packed attention projection) that reads
    /// the block in place; the gradient of `W` is zero outside the block.
    #[track_caller]
    pub fn matmul_t_rows(&self, w: &Tensor, start: usize, len: usize) -> Tensor {
        assert!(
            w.rank() == 2 && start + len <= w.dim(0),
            "matmul_t_rows: rows {start}..{} of {:?}",
            start + len,
            w.shape()
        );
        self.matmul_impl(w, false, true, Some((start, len)), None)
    }

    #[track_caller]
    fn matmul_impl(
        &self,
        rhs: &Tensor,
        trans_a: bool,
        trans_b: bool,
        rhs_rows: Option<(usize, usize)>,
        bias: Option<&Tensor>,
    ) -> Tensor {
        let (sa, sb) = (self.shp(), rhs.shp());
        let (ra, rb) = (sa.rank(), sb.rank());
        assert!(
            ra >= 2 && rb >= 2,
            "matmul: operands need rank >= 2, got {sa} and {sb}"
        );
        let (a_rows, a_cols) = (sa[ra - 2], sa[ra - 1]);
        let (b_start, b_rows) = rhs_rows.unwrap_or((0, sb[rb - 2]));
        let b_cols = sb[rb - 1];
        let (m, k) = if trans_a {
            (a_cols, a_rows)
        } else {
            (a_rows, a_cols)
        };
        let (k2, n) = if trans_b {
            (b_cols, b_rows)
        } else {
            (b_rows, b_cols)
        };
        assert!(
            k == k2,
            "matmul: inner dims differ for {sa} x {sb} (trans_a={trans_a}, trans_b={trans_b})"
        );
        let (ba, bb) = (&sa[..ra - 2], &sb[..rb - 2]);
        let (batch_dims, a_batched, b_batched) = if ba == bb {
            (ba, true, true)
        } else if bb.is_empty() {
            (ba, true, false)
        } else if ba.is_empty() {
            (bb, false, true)
        } else {
            panic!("matmul: batch dims of {sa} and {sb} differ (they must match, or one side has none)");
        };
        let batch: usize = batch_dims.iter().product();
        let mut out_dims = [0usize; MAX_RANK];
        out_dims[..batch_dims.len()].copy_from_slice(batch_dims);
        out_dims[batch_dims.len()] = m;
        out_dims[batch_dims.len() + 1] = n;
        let out_shape = Shape::of(&out_dims[..batch_dims.len() + 2]);
        // Every value is overwritten: by the product (Accum::Replace), or by the bias rows
        // the product is then added to.
        let mut out = crate::pool::take(batch * m * n);
        if let Some(c) = bias {
            let block = &c.data()[b_start..b_start + n];
            for row in out.chunks_exact_mut(n.max(1)) {
                row.copy_from_slice(block);
            }
        }
        let dims = MatmulDims {
            batch,
            a_rows,
            a_cols,
            b_rows,
            b_cols,
            m,
            n,
            trans_a,
            trans_b,
            a_batched,
            b_batched,
            b_start,
        };
        let b_data = match rhs_rows {
            Some(_) => &rhs.data()[b_start * b_cols..(b_start + b_rows) * b_cols],
            None => rhs.data(),
        };
        batched_gemm(
            &mut out,
            true,
            bias.is_some(),
            batch,
            Operand {
                data: self.data(),
                rows: a_rows,
                cols: a_cols,
                trans: trans_a,
                batched: a_batched,
            },
            Operand {
                data: b_data,
                rows: b_rows,
                cols: b_cols,
                trans: trans_b,
                batched: b_batched,
            },
        );
        let needs =
            self.requires_grad() || rhs.requires_grad() || bias.is_some_and(|c| c.requires_grad());
        Tensor::from_op(out, out_shape, needs, || Op::Matmul {
            a: self.clone(),
            b: rhs.clone(),
            dims,
            bias: bias.cloned(),
        })
    }

    // ---------------------------------------------------------------- shape ops

    /// Same values, new shape (zero-copy: the storage is shared).
    #[track_caller]
    pub fn reshape(&self, shape: &[usize]) -> Tensor {
        let s = Shape::of(shape);
        assert!(
            s.numel() == self.numel(),
            "reshape: cannot view {} as {s}",
            self.shp()
        );
        let op = if self.requires_grad() && crate::tensor::is_grad_enabled() {
            Some(Op::Reshape(self.clone()))
        } else {
            None
        };
        Tensor::share(self, s, op)
    }

    /// Inserts a size-1 dim at `axis`.
    #[track_caller]
    pub fn unsqueeze(&self, axis: usize) -> Tensor {
        let d = self.shape();
        assert!(
            axis <= d.len(),
            "unsqueeze: axis {axis} out of range for {:?}",
            d
        );
        let mut v = d.to_vec();
        v.insert(axis, 1);
        self.reshape(&v)
    }

    /// Removes the size-1 dim at `axis`.
    #[track_caller]
    pub fn squeeze(&self, axis: usize) -> Tensor {
        let d = self.shape();
        assert!(
            axis < d.len() && d[axis] == 1,
            "squeeze: axis {axis} of {:?} is not of size 1",
            d
        );
        let mut v = d.to_vec();
        v.remove(axis);
        self.reshape(&v)
    }

    /// Reorders the dims: output dim `i` is input dim `perm[i]` (copies into a new buffer).
    #[track_caller]
    pub fn permute(&self, perm: &[usize]) -> Tensor {
        let s = self.shp();
        let r = s.rank();
        let mut seen = [false; MAX_RANK];
        assert!(
            perm.len() == r
                && perm
                    .iter()
                    .all(|&p| p < r && !std::mem::replace(&mut seen[p], true)),
            "permute: {perm:?} is not a permutation of the dims of {s}"
        );
        let mut p = [0usize; MAX_RANK];
        p[..r].copy_from_slice(perm);
        let v = permute_data(self.data(), s, &p);
        let out = permute_shape(s, &p);
        Tensor::from_op(v, out, self.requires_grad(), || Op::Permute {
            input: self.clone(),
            perm: p,
        })
    }

    /// Swaps two dims.
    #[track_caller]
    pub fn transpose(&self, d0: usize, d1: usize) -> Tensor {
        let r = self.rank();
        assert!(
            d0 < r && d1 < r,
            "transpose: dims ({d0}, {d1}) out of range for {:?}",
            self.shape()
        );
        let mut perm: Vec<usize> = (0..r).collect();
        perm.swap(d0, d1);
        self.permute(&perm)
    }

    /// Swaps the last two dims.
    #[track_caller]
    pub fn t(&self) -> Tensor {
        let r = self.rank();
        assert!(r >= 2, "t: needs rank >= 2, got {:?}", self.shape());
        self.transpose(r - 2, r - 1)
    }

    /// `len` entries of `axis` starting at `start` (a copy).
    #[track_caller]
    pub fn narrow(&self, axis: usize, start: usize, len: usize) -> Tensor {
        let s = self.shp();
        assert!(
            axis < s.rank() && start + len <= s[axis],
            "narrow: axis {axis}, range {start}..{} out of bounds for {s}",
            start + len
        );
        let (outer, size, inner) = s.split_at_axis(axis);
        let piece = len * inner;
        let mut v = crate::pool::take(outer * piece);
        let x = self.data();
        if piece > 0 {
            for (o, dst) in v.chunks_exact_mut(piece).enumerate() {
                let base = (o * size + start) * inner;
                dst.copy_from_slice(&x[base..base + piece]);
            }
        }
        Tensor::from_op(v, s.with_dim(axis, len), self.requires_grad(), || {
            Op::Narrow {
                input: self.clone(),
                axis,
                start,
            }
        })
    }

    /// Joins tensors along an existing axis; all other dims must agree.
    #[track_caller]
    pub fn cat(tensors: &[&Tensor], axis: usize) -> Tensor {
        assert!(!tensors.is_empty(), "cat: no tensors");
        let s0 = *tensors[0].shp();
        assert!(axis < s0.rank(), "cat: axis {axis} out of range for {s0}");
        let mut total = 0;
        for t in tensors {
            let s = t.shp();
            assert!(
                s.rank() == s0.rank() && (0..s0.rank()).all(|d| d == axis || s[d] == s0[d]),
                "cat: shape {s} does not match {s0} outside axis {axis}"
            );
            total += s[axis];
        }
        let out = s0.with_dim(axis, total);
        let (outer, _, inner) = out.split_at_axis(axis);
        let mut v = Vec::with_capacity(out.numel());
        for o in 0..outer {
            for t in tensors {
                let chunk = t.shp()[axis] * inner;
                v.extend_from_slice(&t.data()[o * chunk..(o + 1) * chunk]);
            }
        }
        let needs = tensors.iter().any(|t| t.requires_grad());
        Tensor::from_op(v, out, needs, || Op::Cat {
            inputs: tensors.iter().map(|t| (*t).clone()).collect(),
            axis,
        })
    }

    /// Joins equally shaped tensors along a new axis.
    #[track_caller]
    pub fn stack(tensors: &[&Tensor], axis: usize) -> Tensor {
        assert!(!tensors.is_empty(), "stack: no tensors");
        let s0 = tensors[0].shape();
        for t in tensors {
            assert!(
                t.shape() == s0,
                "stack: shape {:?} differs from {:?}",
                t.shape(),
                s0
            );
        }
        let parts: Vec<Tensor> = tensors.iter().map(|t| t.unsqueeze(axis)).collect();
        let refs: Vec<&Tensor> = parts.iter().collect();
        Tensor::cat(&refs, axis)
    }

    // ---------------------------------------------------------------- indexing and masks

    /// Picks entries `indices` along `axis`, the same for every position of the other dims:
    /// output `dims[axis] = indices.len()` (embedding lookup is `table.index_select(0, ids)`).
    #[track_caller]
    pub fn index_select(&self, axis: usize, indices: &[usize]) -> Tensor {
        let s = self.shp();
        assert!(
            axis < s.rank(),
            "index_select: axis {axis} out of range for {s}"
        );
        let (outer, size, inner) = s.split_at_axis(axis);
        if let Some(&bad) = indices.iter().find(|&&i| i >= size) {
            panic!("index_select: index {bad} out of range for axis {axis} of {s}");
        }
        let x = self.data();
        let mut v = Vec::with_capacity(outer * indices.len() * inner);
        for o in 0..outer {
            for &i in indices {
                let base = (o * size + i) * inner;
                v.extend_from_slice(&x[base..base + inner]);
            }
        }
        Tensor::from_op(
            v,
            s.with_dim(axis, indices.len()),
            self.requires_grad(),
            || Op::IndexSelect {
                input: self.clone(),
                axis,
                indices: Arc::from(indices),
            },
        )
    }

    /// Picks `k` entries along `axis` separately for each position of the dims before it:
    /// `indices` holds `prod(dims[..axis]) * k` values (row-major over those dims, then `k`),
    /// and output `dims[axis] = k`. The dims after `axis` are carried along whole.
    ///
    /// Choosing the manoeuvre head per step: heads `[B,T,3,5]`, indices `[B*T]` (k = 1),
    /// `heads.gather(2, &idx)` gives `[B,T,1,5]`.
    #[track_caller]
    pub fn gather(&self, axis: usize, indices: &[usize]) -> Tensor {
        let s = self.shp();
        assert!(axis < s.rank(), "gather: axis {axis} out of range for {s}");
        let (outer, size, inner) = s.split_at_axis(axis);
        assert!(
            outer > 0 && indices.len() % outer == 0,
            "gather: {} indices do not split into the {outer} positions before axis {axis} of {s}",
            indices.len()
        );
        let k = indices.len() / outer;
        if let Some(&bad) = indices.iter().find(|&&i| i >= size) {
            panic!("gather: index {bad} out of range for axis {axis} of {s}");
        }
        let x = self.data();
        let mut v = crate::pool::take(outer * k * inner);
        if inner > 0 {
            for (row, (dst, &i)) in v.chunks_exact_mut(inner).zip(indices).enumerate() {
                let base = (row / k.max(1) * size + i) * inner;
                dst.copy_from_slice(&x[base..base + inner]);
            }
        }
        Tensor::from_op(v, s.with_dim(axis, k), self.requires_grad(), || {
            Op::Gather {
                input: self.clone(),
                axis,
                indices: Arc::from(indices),
            }
        })
    }

    /// `value` where `mask != 0`, `self` elsewhere; `mask` broadcasts to `self` and is a
    /// constant (no gradient flows into it).
    #[track_caller]
    pub fn masked_fill(&self, mask: &Tensor, value: f32) -> Tensor {
        let s = self.shp();
        let (v, out) = broadcast_zip(
            "masked_fill",
            self.data(),
            s,
            mask.data(),
            mask.shp(),
            |x, m| {
                if m != 0.0 {
                    value
                } else {
                    x
                }
            },
        );
        assert!(
            out == *s,
            "masked_fill: mask {} must broadcast to the input {s}",
            mask.shp()
        );
        Tensor::from_op(v, out, self.requires_grad(), || Op::MaskedFill {
            input: self.clone(),
            mask: mask.detach(),
        })
    }

    /// Dropout with drop probability `p`, survivors scaled by `1/(1-p)`. The mask is a pure
    /// function of `(seed, flat index)`: the same seed drops the same entries, and backward
    /// regenerates it instead of storing it. Call it only in training.
    #[track_caller]
    pub fn dropout(&self, p: f32, seed: u64) -> Tensor {
        assert!(
            (0.0..1.0).contains(&p),
            "dropout: p = {p} must be in [0, 1)"
        );
        if p == 0.0 {
            return self.clone();
        }
        let mask = crate::rng::DropMask::new(seed, p);
        let x = self.data();
        let mut v = crate::pool::take(x.len());
        if split_elems(x.len()) {
            v.par_chunks_mut(DROPOUT_CHUNK)
                .zip(x.par_chunks(DROPOUT_CHUNK))
                .enumerate()
                .for_each(|(c, (o, x))| mask.apply(c * DROPOUT_CHUNK, x, o));
        } else {
            mask.apply(0, x, &mut v);
        }
        Tensor::from_op(v, *self.shp(), self.requires_grad(), || Op::Dropout {
            input: self.clone(),
            p,
            seed,
        })
    }

    /// Index of the largest value along the last axis, per row (not differentiable).
    pub fn argmax_last(&self) -> Vec<usize> {
        let s = self.shp();
        let c = if s.rank() == 0 { 1 } else { s[s.rank() - 1] };
        if c == 0 {
            return Vec::new();
        }
        self.data()
            .chunks_exact(c)
            .map(|row| {
                let mut best = 0;
                for (j, &v) in row.iter().enumerate() {
                    if v > row[best] {
                        best = j;
                    }
                }
                best
            })
            .collect()
    }
}

/// Values per parallel task of dropout (the mask depends on the flat index only).
pub(crate) const DROPOUT_CHUNK: usize = 1 << 13;

pub(crate) fn permute_shape(s: &Shape, p: &[usize; MAX_RANK]) -> Shape {
    let r = s.rank();
    let mut d = [0usize; MAX_RANK];
    for i in 0..r {
        d[i] = s[p[i]];
    }
    Shape::of(&d[..r])
}

pub(crate) fn permute_data(x: &[f32], s: &Shape, p: &[usize; MAX_RANK]) -> Vec<f32> {
    let r = s.rank();
    let out = permute_shape(s, p);
    let st = s.strides();
    let mut ps = [0usize; MAX_RANK];
    for i in 0..r {
        ps[i] = st[p[i]];
    }
    if x.is_empty() {
        return Vec::new();
    }
    let mut v = crate::pool::take(x.len());
    if r >= 2 && p[r - 1] == r - 1 {
        // The last dim stays last (attention head splits): copy whole contiguous rows.
        let inner = s[r - 1];
        let rows = Shape::of(&out[..r - 1]);
        for_each1(&rows, &ps, |o, i| {
            v[o * inner..(o + 1) * inner].copy_from_slice(&x[i..i + inner])
        });
    } else {
        for_each1(&out, &ps, |o, i| v[o] = x[i]);
    }
    v
}

impl Tensor {
    /// A new node viewing `src`'s storage with another shape.
    pub(crate) fn share(src: &Tensor, shape: Shape, op: Option<Op>) -> Tensor {
        Tensor(Arc::new(crate::tensor::Node {
            id: crate::tensor::TensorId::fresh(),
            shape,
            storage: src.0.storage.clone(),
            requires_grad: op.is_some(),
            op,
        }))
    }
}

macro_rules! bin_operator {
    ($trait:ident, $method:ident, $scalar:expr) => {
        impl std::ops::$trait<&Tensor> for &Tensor {
            type Output = Tensor;
            #[track_caller]
            fn $method(self, rhs: &Tensor) -> Tensor {
                Tensor::$method(self, rhs)
            }
        }
        impl std::ops::$trait<Tensor> for Tensor {
            type Output = Tensor;
            #[track_caller]
            fn $method(self, rhs: Tensor) -> Tensor {
                Tensor::$method(&self, &rhs)
            }
        }
        impl std::ops::$trait<f32> for &Tensor {
            type Output = Tensor;
            fn $method(self, rhs: f32) -> Tensor {
                $scalar(self, rhs)
            }
        }
        impl std::ops::$trait<f32> for Tensor {
            type Output = Tensor;
            fn $method(self, rhs: f32) -> Tensor {
                $scalar(&self, rhs)
            }
        }
    };
}

bin_operator!(Add, add, Tensor::add_scalar);
bin_operator!(Sub, sub, Tensor::sub_scalar);
bin_operator!(Mul, mul, Tensor::mul_scalar);
bin_operator!(Div, div, Tensor::div_scalar);

impl std::ops::Neg for &Tensor {
    type Output = Tensor;
    fn neg(self) -> Tensor {
        Tensor::neg(self)
    }
}

impl std::ops::Neg for Tensor {
    type Output = Tensor;
    fn neg(self) -> Tensor {
        Tensor::neg(&self)
    }
}
