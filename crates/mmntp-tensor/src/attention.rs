//! Fused multi-head scaled dot-product attention, forward and backward.
//!
//! Composed from primitives, one attention block records the q/k/v column slices, three
//! head-split permutes, the two batched products, the scaling, the softmax, the dropout and
//! the head-merge permute, each with its own full-size copy forward and backward. Here q, k
//! and v are read in place from column ranges of their (possibly packed `[B, T, 3d]`) inputs
//! and heads are column blocks of faer views, so the graph holds one node and the only saved
//! value is the softmax output.

use crate::op::Op;
use crate::rng::DropMask;
use crate::tensor::Tensor;
use crate::Shape;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use std::sync::Arc;

/// Work (multiply-adds of the four products) from which batch items run in parallel.
const PAR_MIN_WORK: usize = 1 << 18;

/// The shape of one multi-head attention call; see [`Tensor::attention`].
#[derive(Clone, Copy, Debug)]
pub struct AttentionSpec<'a> {
    /// Model width `d` (the columns taken from each of q, k, v).
    pub d: usize,
    /// Heads; `d` is split into `heads` blocks of `d / heads` columns.
    pub heads: usize,
    /// Additive `[T, S]` mask (0 keeps, `-inf` hides a key), a constant.
    pub mask: Option<&'a Tensor>,
    /// Dropout `(p, seed)` on the attention weights, as `weights.dropout(p, seed)` on the
    /// `[B, heads, T, S]` weights would apply it.
    pub dropout: Option<(f32, u64)>,
}

/// Geometry shared by the forward and backward passes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AttnDims {
    pub batch: usize,
    pub t: usize,
    pub s: usize,
    pub d: usize,
    pub heads: usize,
    /// Row widths of the q, k, v inputs.
    pub widths: [usize; 3],
    /// First column of q, k, v in their inputs.
    pub offsets: [usize; 3],
    pub dropout: Option<(f32, u64)>,
}

impl AttnDims {
    fn hd(&self) -> usize {
        self.d / self.heads
    }
    fn scale(&self) -> f32 {
        1.0 / (self.hd() as f32).sqrt()
    }
    /// Rows of input `i` (q has `t`, k and v have `s`) per batch item.
    fn rows(&self, i: usize) -> usize {
        if i == 0 {
            self.t
        } else {
            self.s
        }
    }
    fn parallel(&self) -> bool {
        self.batch > 1
            && 4 * self.batch * self.t * self.s * self.d >= PAR_MIN_WORK
            && crate::tensor::parallel_allowed()
    }
}

/// Head `h` of input `i` for batch item `b`: a `[rows, hd]` column block.
fn head<'a>(data: &'a [f32], dims: &AttnDims, i: usize, b: usize, h: usize) -> MatRef<'a, f32> {
    let (rows, w) = (dims.rows(i), dims.widths[i]);
    MatRef::from_row_major_slice(&data[b * rows * w..(b + 1) * rows * w], rows, w)
        .subcols(dims.offsets[i] + h * dims.hd(), dims.hd())
}

fn gemm(dst: MatMut<'_, f32>, accum: Accum, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    matmul(dst, accum, lhs, rhs, 1.0f32, Par::Seq);
}

/// Attention weights with dropout applied (`weights` when there is none), for the rows of
/// head `(b, h)`; `base` is the flat index of its first weight in `[B, H, T, S]`.
fn dropped<'a>(
    weights: &'a [f32],
    scratch: &'a mut [f32],
    dropout: Option<(f32, u64)>,
    base: usize,
) -> &'a [f32] {
    match dropout {
        None => weights,
        Some((p, seed)) => {
            DropMask::new(seed, p).apply(base, weights, scratch);
            scratch
        }
    }
}

impl Tensor {
    /// Multi-head scaled dot-product attention, fused:
    /// `softmax(Q_h K_h^T / sqrt(d/heads) + mask) V_h` for every head, heads merged back into
    /// `[B, T, d]` (what `nn.MultiheadAttention` feeds its output projection).
    ///
    /// `q` is `(tensor [B, T, Wq], first column)`, likewise `k` and `v` (`[B, S, W]`): the
    /// `d` columns from that offset are used, so one packed `[B, T, 3d]` projection can be
    /// passed three times with offsets `0, d, 2d`. Gradients flow to all three tensors.
    #[track_caller]
    pub fn attention(
        q: (&Tensor, usize),
        k: (&Tensor, usize),
        v: (&Tensor, usize),
        spec: &AttentionSpec<'_>,
    ) -> Tensor {
        let inputs = [q.0, k.0, v.0];
        for t in inputs {
            assert!(
                t.rank() == 3,
                "attention: q, k, v must be [B, rows, width], got {:?}",
                t.shape()
            );
        }
        let (batch, t_len, s_len) = (q.0.dim(0), q.0.dim(1), k.0.dim(1));
        assert!(
            k.0.dim(0) == batch && v.0.dim(0) == batch && v.0.dim(1) == s_len,
            "attention: q {:?}, k {:?}, v {:?} disagree on batch or key count",
            q.0.shape(),
            k.0.shape(),
            v.0.shape()
        );
        let d = spec.d;
        assert!(
            spec.heads > 0 && d % spec.heads == 0,
            "attention: width {d} does not split into {} heads",
            spec.heads
        );
        let offsets = [q.1, k.1, v.1];
        let widths = [q.0.dim(2), k.0.dim(2), v.0.dim(2)];
        for i in 0..3 {
            assert!(
                offsets[i] + d <= widths[i],
                "attention: columns {}..{} out of range for {:?}",
                offsets[i],
                offsets[i] + d,
                inputs[i].shape()
            );
        }
        if let Some(m) = spec.mask {
            assert!(
                m.shape() == [t_len, s_len],
                "attention: mask {:?} must be [{t_len}, {s_len}]",
                m.shape()
            );
        }
        if let Some((p, _)) = spec.dropout {
            assert!(
                (0.0..1.0).contains(&p),
                "attention: dropout p = {p} must be in [0, 1)"
            );
        }
        let dims = AttnDims {
            batch,
            t: t_len,
            s: s_len,
            d,
            heads: spec.heads,
            widths,
            offsets,
            dropout: spec.dropout.filter(|&(p, _)| p > 0.0),
        };
        let (out, weights) = attention_forward(&dims, [q.0.data(), k.0.data(), v.0.data()], spec);
        let needs = inputs.iter().any(|t| t.requires_grad());
        Tensor::from_op(out, Shape::of(&[batch, t_len, d]), needs, || {
            Op::Attention {
                q: q.0.clone(),
                k: k.0.clone(),
                v: v.0.clone(),
                dims,
                weights: Arc::from(weights),
            }
        })
    }
}

/// Output `[B, T, d]` and the attention weights `[B, H, T, S]` (before dropout).
fn attention_forward(
    dims: &AttnDims,
    data: [&[f32]; 3],
    spec: &AttentionSpec<'_>,
) -> (Vec<f32>, Vec<f32>) {
    let AttnDims {
        batch,
        t,
        s,
        d,
        heads,
        ..
    } = *dims;
    let hd = dims.hd();
    let scale = dims.scale();
    let mask = spec.mask.map(|m| m.data());
    let mut out = crate::pool::take(batch * t * d);
    let mut weights = crate::pool::take(batch * heads * t * s);
    let item = |b: usize, out: &mut [f32], w: &mut [f32]| {
        let mut scratch = vec![0.0f32; if dims.dropout.is_some() { t * s } else { 0 }];
        for h in 0..heads {
            let wh = &mut w[h * t * s..(h + 1) * t * s];
            gemm(
                MatMut::from_row_major_slice_mut(wh, t, s),
                Accum::Replace,
                head(data[0], dims, 0, b, h),
                head(data[1], dims, 1, b, h).transpose(),
            );
            crate::simd::softmax::scaled_softmax(wh, s, scale, mask);
            let base = (b * heads + h) * t * s;
            let a = dropped(wh, &mut scratch, dims.dropout, base);
            let dst = MatMut::from_row_major_slice_mut(out, t, d).subcols_mut(h * hd, hd);
            gemm(
                dst,
                Accum::Replace,
                MatRef::from_row_major_slice(a, t, s),
                head(data[2], dims, 2, b, h),
            );
        }
    };
    if t * d > 0 && heads * t * s > 0 {
        if dims.parallel() {
            out.par_chunks_mut(t * d)
                .zip(weights.par_chunks_mut(heads * t * s))
                .enumerate()
                .for_each(|(b, (o, w))| item(b, o, w));
        } else {
            out.chunks_mut(t * d)
                .zip(weights.chunks_mut(heads * t * s))
                .enumerate()
                .for_each(|(b, (o, w))| item(b, o, w));
        }
    } else {
        out.fill(0.0);
    }
    (out, weights)
}

/// Gradients for q, k, v (in that order; an input passed several times gets one buffer
/// holding the sum, returned at its first position and `None` at the others).
pub(crate) fn attention_backward(
    inputs: [&Tensor; 3],
    dims: &AttnDims,
    weights: &[f32],
    g: &[f32],
) -> [Option<Vec<f32>>; 3] {
    let AttnDims {
        batch,
        t,
        s,
        d,
        heads,
        ..
    } = *dims;
    let hd = dims.hd();
    let scale = dims.scale();
    // Which gradient buffer each of q, k, v writes into.
    let mut slot = [0usize, 1, 2];
    for i in 1..3 {
        for j in 0..i {
            if inputs[i].id() == inputs[j].id() {
                slot[i] = slot[j];
                break;
            }
        }
    }
    // When the column ranges written into every buffer tile its rows exactly (a packed
    // [B, T, 3d] projection, or distinct [B, T, d] inputs), every gradient value is written
    // by exactly one head product: those can overwrite an uninitialised buffer. Otherwise
    // the buffers start at zero and every product adds.
    let tiles = t * s * d > 0
        && (0..3).filter(|&i| slot[i] == i).all(|i| {
            let mut ranges: Vec<(usize, usize)> = (0..3)
                .filter(|&j| slot[j] == i)
                .map(|j| (dims.offsets[j], dims.offsets[j] + d))
                .collect();
            ranges.sort_unstable();
            let mut end = 0;
            for (a, b) in ranges {
                if a != end {
                    return false;
                }
                end = b;
            }
            end == dims.widths[i]
        });
    let accum = if tiles { Accum::Replace } else { Accum::Add };
    let mut bufs: Vec<Option<Vec<f32>>> = (0..3)
        .map(|i| {
            (slot[i] == i).then(|| {
                if tiles {
                    crate::pool::take(inputs[i].numel())
                } else {
                    crate::pool::zeros(inputs[i].numel())
                }
            })
        })
        .collect();
    let data = [inputs[0].data(), inputs[1].data(), inputs[2].data()];
    // Per batch item, the chunk of every distinct buffer.
    let chunk_len = |i: usize| dims.rows(i) * dims.widths[i];
    let mut per_item: Vec<[Option<&mut [f32]>; 3]> =
        (0..batch).map(|_| [None, None, None]).collect();
    for (i, buf) in bufs.iter_mut().enumerate() {
        if let Some(buf) = buf {
            for (b, c) in buf.chunks_mut(chunk_len(i).max(1)).enumerate().take(batch) {
                per_item[b][i] = Some(c);
            }
        }
    }
    let item = |b: usize, grads: &mut [Option<&mut [f32]>; 3]| {
        let n = t * s;
        let mut drop_scratch = vec![0.0f32; if dims.dropout.is_some() { n } else { 0 }];
        let mut dw = vec![0.0f32; n];
        let g_item = &g[b * t * d..(b + 1) * t * d];
        for h in 0..heads {
            let base = (b * heads + h) * n;
            let w = &weights[base..base + n];
            let gh = MatRef::from_row_major_slice(g_item, t, d).subcols(h * hd, hd);
            // dV_h += A^T dO_h.
            let a = dropped(w, &mut drop_scratch, dims.dropout, base);
            {
                let gv = grads[slot[2]].as_deref_mut().expect("buffer of v");
                let dst = MatMut::from_row_major_slice_mut(gv, s, dims.widths[2])
                    .subcols_mut(dims.offsets[2] + h * hd, hd);
                gemm(
                    dst,
                    accum,
                    MatRef::from_row_major_slice(a, t, s).transpose(),
                    gh,
                );
            }
            // dA = dO_h V_h^T, through dropout, then the softmax Jacobian and the scale.
            gemm(
                MatMut::from_row_major_slice_mut(&mut dw, t, s),
                Accum::Replace,
                gh,
                head(data[2], dims, 2, b, h).transpose(),
            );
            if let Some((p, seed)) = dims.dropout {
                DropMask::new(seed, p).apply_in_place(base, &mut dw);
            }
            for (dr, wr) in dw.chunks_exact_mut(s).zip(w.chunks_exact(s)) {
                let dot: f32 = dr.iter().zip(wr).map(|(a, b)| a * b).sum();
                for (x, &y) in dr.iter_mut().zip(wr) {
                    *x = y * (*x - dot) * scale;
                }
            }
            let ds = MatRef::from_row_major_slice(&dw, t, s);
            // dQ_h += dS K_h; dK_h += dS^T Q_h.
            {
                let gq = grads[slot[0]].as_deref_mut().expect("buffer of q");
                let dst = MatMut::from_row_major_slice_mut(gq, t, dims.widths[0])
                    .subcols_mut(dims.offsets[0] + h * hd, hd);
                gemm(dst, accum, ds, head(data[1], dims, 1, b, h));
            }
            {
                let gk = grads[slot[1]].as_deref_mut().expect("buffer of k");
                let dst = MatMut::from_row_major_slice_mut(gk, s, dims.widths[1])
                    .subcols_mut(dims.offsets[1] + h * hd, hd);
                gemm(dst, accum, ds.transpose(), head(data[0], dims, 0, b, h));
            }
        }
    };
    if t * s * d > 0 {
        if dims.parallel() {
            per_item
                .par_iter_mut()
                .enumerate()
                .for_each(|(b, grads)| item(b, grads));
        } else {
            per_item
                .iter_mut()
                .enumerate()
                .for_each(|(b, grads)| item(b, grads));
        }
    }
    drop(per_item);
    let mut it = bufs.into_iter();
    [
        it.next().flatten(),
        it.next().flatten(),
        it.next().flatten(),
    ]
}
