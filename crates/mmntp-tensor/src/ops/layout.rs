//! Shape ops: reshape, (un)squeeze, permute and transpose, narrow, cat and stack; storage is
//! shared where the layout allows ([`Tensor::share`]) and copied otherwise.

use std::sync::Arc;

use crate::op::Op;
use crate::shape::{for_each1, Shape, MAX_RANK};
use crate::tensor::Tensor;

impl Tensor {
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
}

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
