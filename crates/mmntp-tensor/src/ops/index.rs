//! Indexing and masks: `index_select`, `gather`, `masked_fill`, `dropout` (counter-based
//! masks, `crate::rng`) and `argmax_last`.

use std::sync::Arc;

use rayon::prelude::*;

use super::{broadcast_zip, split_elems};
use crate::op::Op;
use crate::tensor::Tensor;

/// Values per parallel task of dropout (the mask depends on the flat index only).
pub(crate) const DROPOUT_CHUNK: usize = 1 << 13;

impl Tensor {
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
