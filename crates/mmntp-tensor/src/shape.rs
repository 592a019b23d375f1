//! Inline shapes and the strided loops behind broadcasting, reductions and permutes.
//!
//! A shape lives inline (no heap allocation per op); rank is capped at [`MAX_RANK`], enough
//! for `[batch, modes, steps, heads, channels]` with room to spare.

use crate::error::TensorError;
use std::fmt;
use std::ops::Deref;

/// Largest supported rank.
pub const MAX_RANK: usize = 8;

/// Dimensions of a row-major tensor, stored inline.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    dims: [usize; MAX_RANK],
    rank: u8,
}

impl Shape {
    /// A shape from its dimensions; fails when the rank exceeds [`MAX_RANK`].
    pub fn new(dims: &[usize]) -> Result<Shape, TensorError> {
        if dims.len() > MAX_RANK {
            return Err(TensorError::RankTooLarge {
                shape: dims.to_vec(),
                rank: dims.len(),
                max: MAX_RANK,
            });
        }
        let mut d = [0usize; MAX_RANK];
        d[..dims.len()].copy_from_slice(dims);
        Ok(Shape {
            dims: d,
            rank: dims.len() as u8,
        })
    }

    /// Like [`Shape::new`] but panics (a programmer error inside the library's own ops).
    #[track_caller]
    pub(crate) fn of(dims: &[usize]) -> Shape {
        match Shape::new(dims) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        }
    }

    /// The scalar shape `[]`.
    pub const fn scalar() -> Shape {
        Shape {
            dims: [0; MAX_RANK],
            rank: 0,
        }
    }

    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.rank as usize]
    }

    pub fn rank(&self) -> usize {
        self.rank as usize
    }

    pub fn numel(&self) -> usize {
        self.dims().iter().product()
    }

    /// Row-major strides (in elements).
    pub fn strides(&self) -> [usize; MAX_RANK] {
        let mut s = [0usize; MAX_RANK];
        let mut acc = 1;
        for d in (0..self.rank()).rev() {
            s[d] = acc;
            acc *= self.dims[d];
        }
        s
    }

    /// The same shape with `dims[axis]` replaced.
    pub(crate) fn with_dim(&self, axis: usize, value: usize) -> Shape {
        let mut s = *self;
        s.dims[axis] = value;
        s
    }

    /// Product of the dims before `axis`, `dims[axis]`, product of the dims after it.
    pub(crate) fn split_at_axis(&self, axis: usize) -> (usize, usize, usize) {
        let d = self.dims();
        (
            d[..axis].iter().product(),
            d[axis],
            d[axis + 1..].iter().product(),
        )
    }
}

impl Deref for Shape {
    type Target = [usize];
    fn deref(&self) -> &[usize] {
        self.dims()
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.dims())
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.dims())
    }
}

/// NumPy broadcasting of two shapes (aligned on the right, size-1 dims stretch).
pub(crate) fn broadcast_shapes(a: &Shape, b: &Shape) -> Option<Shape> {
    let r = a.rank().max(b.rank());
    let mut out = [0usize; MAX_RANK];
    for i in 0..r {
        let da = if i + a.rank() >= r {
            a.dims[i + a.rank() - r]
        } else {
            1
        };
        let db = if i + b.rank() >= r {
            b.dims[i + b.rank() - r]
        } else {
            1
        };
        out[i] = if da == db {
            da
        } else if da == 1 {
            db
        } else if db == 1 {
            da
        } else {
            return None;
        };
    }
    Some(Shape {
        dims: out,
        rank: r as u8,
    })
}

/// Strides that read `input` while walking `out` (stride 0 on stretched or missing dims).
pub(crate) fn broadcast_strides(input: &Shape, out: &Shape) -> [usize; MAX_RANK] {
    let r = out.rank();
    let ri = input.rank();
    let own = input.strides();
    let mut s = [0usize; MAX_RANK];
    for d in 0..r {
        if d + ri >= r {
            let id = d + ri - r;
            if input.dims[id] != 1 {
                s[d] = own[id];
            }
        }
    }
    s
}

/// True when `small`, with its leading 1s dropped, equals the trailing dims of `big`: then
/// reading `small` while walking `big` is `i % small.numel()` (bias rows, attention masks).
pub(crate) fn is_suffix(small: &Shape, big: &Shape) -> bool {
    let s = small.dims();
    let first = s.iter().position(|&d| d != 1).unwrap_or(s.len());
    let s = &s[first..];
    let b = big.dims();
    s.len() <= b.len() && &b[b.len() - s.len()..] == s
}

/// Walk every element of `out` in row-major order, calling `f(out_index, a_index, b_index)`.
#[inline]
pub(crate) fn for_each2(
    out: &Shape,
    sa: &[usize; MAX_RANK],
    sb: &[usize; MAX_RANK],
    mut f: impl FnMut(usize, usize, usize),
) {
    let r = out.rank();
    let n = out.numel();
    if n == 0 {
        return;
    }
    if r == 0 {
        f(0, 0, 0);
        return;
    }
    let inner = out[r - 1];
    let (ia, ib) = (sa[r - 1], sb[r - 1]);
    let outer = n / inner;
    let mut idx = [0usize; MAX_RANK];
    let (mut oa, mut ob) = (0usize, 0usize);
    for o in 0..outer {
        let base = o * inner;
        for j in 0..inner {
            f(base + j, oa + j * ia, ob + j * ib);
        }
        let mut d = r - 1;
        while d > 0 {
            d -= 1;
            idx[d] += 1;
            oa += sa[d];
            ob += sb[d];
            if idx[d] < out[d] {
                break;
            }
            oa -= sa[d] * out[d];
            ob -= sb[d] * out[d];
            idx[d] = 0;
        }
    }
}

/// Walk `out` in row-major order with one strided input: `f(out_index, in_index)`.
#[inline]
pub(crate) fn for_each1(out: &Shape, s: &[usize; MAX_RANK], mut f: impl FnMut(usize, usize)) {
    let zero = [0usize; MAX_RANK];
    for_each2(out, s, &zero, |o, i, _| f(o, i));
}

/// Sum `grad` (laid out as `from`) down to `to`, the inverse of broadcasting `to` to `from`.
pub(crate) fn sum_to_shape(grad: Vec<f32>, from: &Shape, to: &Shape) -> Vec<f32> {
    if to.numel() == grad.len() {
        // Same shape, or only size-1 dims added or dropped: same data.
        return grad;
    }
    reduce_sum(&grad, from, to)
}

/// Sum `data` (laid out as `from`) down to the broadcast-compatible shape `to`.
pub(crate) fn reduce_sum(data: &[f32], from: &Shape, to: &Shape) -> Vec<f32> {
    let n_to = to.numel();
    if n_to == data.len() {
        return data.to_vec();
    }
    if n_to == 0 || data.is_empty() {
        return vec![0.0; n_to];
    }
    if n_to == 1 {
        return vec![data.iter().sum()];
    }
    if is_suffix(to, from) {
        let mut out = vec![0.0f32; n_to];
        for chunk in data.chunks_exact(n_to) {
            for (o, g) in out.iter_mut().zip(chunk) {
                *o += g;
            }
        }
        return out;
    }
    let r = from.rank();
    if to.rank() == r && to[r - 1] == 1 && to[..r - 1] == from[..r - 1] {
        // Row sums (the last axis), the common case of mean/variance style reductions.
        return data
            .chunks_exact(from[r - 1])
            .map(|c| c.iter().sum())
            .collect();
    }
    let mut out = vec![0.0f32; n_to];
    let st = broadcast_strides(to, from);
    for_each1(from, &st, |i, t| out[t] += data[i]);
    out
}

/// Materialise `data` (laid out as `from`) broadcast to `to`.
pub(crate) fn broadcast_to(data: &[f32], from: &Shape, to: &Shape) -> Vec<f32> {
    if from.numel() == to.numel() {
        return data.to_vec();
    }
    if from.numel() == 1 {
        return vec![data[0]; to.numel()];
    }
    if is_suffix(from, to) {
        let mut out = Vec::with_capacity(to.numel());
        for _ in 0..to.numel() / data.len() {
            out.extend_from_slice(data);
        }
        return out;
    }
    let r = to.rank();
    if from.rank() == r && from[r - 1] == 1 && from[..r - 1] == to[..r - 1] {
        // Per-row values (a row mean's gradient) repeated along the last axis.
        let d = to[r - 1];
        let mut out = Vec::with_capacity(to.numel());
        for &v in data {
            out.extend(std::iter::repeat_n(v, d));
        }
        return out;
    }
    let mut out = vec![0.0f32; to.numel()];
    let st = broadcast_strides(from, to);
    for_each1(to, &st, |o, i| out[o] = data[i]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_rules() {
        let a = Shape::of(&[2, 1, 4]);
        let b = Shape::of(&[3, 1]);
        assert_eq!(broadcast_shapes(&a, &b).unwrap().dims(), &[2, 3, 4]);
        assert!(broadcast_shapes(&Shape::of(&[2, 3]), &Shape::of(&[4])).is_none());
        assert!(is_suffix(&Shape::of(&[1, 3]), &Shape::of(&[2, 3])));
        assert!(!is_suffix(&Shape::of(&[2, 1]), &Shape::of(&[2, 3])));
    }

    #[test]
    fn broadcast_to_rows_and_general() {
        let rows = broadcast_to(&[1., 2.], &Shape::of(&[2, 1]), &Shape::of(&[2, 3]));
        assert_eq!(rows, vec![1., 1., 1., 2., 2., 2.]);
        // [2,1,2] -> [2,2,2]: each row of the middle axis repeated.
        let g = broadcast_to(
            &[1., 2., 3., 4.],
            &Shape::of(&[2, 1, 2]),
            &Shape::of(&[2, 2, 2]),
        );
        assert_eq!(g, vec![1., 2., 1., 2., 3., 4., 3., 4.]);
    }

    #[test]
    fn sum_to_shape_general_case() {
        // [2,3] summed to [2,1]: row sums 1+2+3=6, 4+5+6=15.
        let g = vec![1., 2., 3., 4., 5., 6.];
        let out = sum_to_shape(g, &Shape::of(&[2, 3]), &Shape::of(&[2, 1]));
        assert_eq!(out, vec![6., 15.]);
    }
}
