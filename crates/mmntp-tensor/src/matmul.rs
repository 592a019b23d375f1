//! Matrix products through faer, on zero-copy row-major views of tensor storage.
//!
//! A product is `op(A) · op(B)` where `op` is the identity or a transpose (a free stride
//! swap in faer). Batched products loop over the leading dims; when one side is a shared
//! weight (no batch dims) and the other is not transposed, the batch is folded into the
//! rows and the product is one large GEMM.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Below this many multiply-adds a product runs on the calling thread: thread hand-off
/// costs more than it saves (about 256^3).
pub(crate) const PAR_MIN_FLOPS: usize = 256 * 256 * 256;

/// A batch of small products (each below [`PAR_MIN_FLOPS`]) is split across rayon threads
/// above this many multiply-adds in total (e.g. attention over `[B*H]` heads).
pub(crate) const PAR_BATCH_MIN_FLOPS: usize = 1 << 18;

/// One operand of a (batched) product: stored row-major as `rows x cols` per batch item.
#[derive(Clone, Copy)]
pub(crate) struct Operand<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub trans: bool,
    /// False when the same matrix is used for every batch item (a shared weight).
    pub batched: bool,
}

impl<'a> Operand<'a> {
    fn logical(&self) -> (usize, usize) {
        if self.trans {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }

    fn view(&self, b: usize) -> MatRef<'a, f32> {
        let size = self.rows * self.cols;
        let start = if self.batched { b * size } else { 0 };
        let m = MatRef::from_row_major_slice(&self.data[start..start + size], self.rows, self.cols);
        if self.trans {
            m.transpose()
        } else {
            m
        }
    }

    fn folded(&self, batch: usize) -> Operand<'a> {
        Operand {
            rows: self.rows * batch,
            batched: false,
            ..*self
        }
    }
}

/// `dst (+)= op(lhs) · op(rhs)` for one matrix pair.
#[inline]
fn gemm(dst: &mut [f32], accumulate: bool, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let (m, k) = (lhs.nrows(), lhs.ncols());
    let n = rhs.ncols();
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    let par = if m * n * k >= PAR_MIN_FLOPS && crate::tensor::parallel_allowed() {
        Par::rayon(0)
    } else {
        Par::Seq
    };
    let out = MatMut::from_row_major_slice_mut(dst, m, n);
    let accum = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(out, accum, lhs, rhs, 1.0f32, par);
}

/// `dst (+)= op(lhs) · op(rhs)` over `batch` items. `dst` is batched (`batch x m x n`) or,
/// when `dst_batched` is false, one `m x n` matrix summed over the batch (weight gradients).
pub(crate) fn batched_gemm(
    dst: &mut [f32],
    dst_batched: bool,
    accumulate: bool,
    batch: usize,
    lhs: Operand<'_>,
    rhs: Operand<'_>,
) {
    let (m, _) = lhs.logical();
    let (_, n) = rhs.logical();
    // Fold the batch into rows: [B*m, k] · W for a shared weight W.
    if dst_batched && lhs.batched && !lhs.trans && !rhs.batched {
        let l = lhs.folded(batch);
        gemm(dst, accumulate, l.view(0), rhs.view(0));
        return;
    }
    // Weight gradient: sum_b A_b^T · G_b = A_flat^T · G_flat.
    if !dst_batched && lhs.batched && rhs.batched && lhs.trans && !rhs.trans {
        gemm(
            dst,
            accumulate,
            lhs.folded(batch).view(0),
            rhs.folded(batch).view(0),
        );
        return;
    }
    let out_size = m * n;
    let (k, _) = rhs.logical();
    let item_flops = m * n * k;
    if dst_batched
        && batch > 1
        && out_size > 0
        && item_flops < PAR_MIN_FLOPS
        && batch * item_flops >= PAR_BATCH_MIN_FLOPS
        && crate::tensor::parallel_allowed()
    {
        dst.par_chunks_mut(out_size)
            .enumerate()
            .for_each(|(b, slot)| gemm(slot, accumulate, lhs.view(b), rhs.view(b)));
        return;
    }
    for b in 0..batch {
        let (slot, acc) = if dst_batched {
            (&mut dst[b * out_size..(b + 1) * out_size], accumulate)
        } else {
            (&mut dst[..out_size], accumulate || b > 0)
        };
        gemm(slot, acc, lhs.view(b), rhs.view(b));
    }
    if batch == 0 && !dst_batched && !accumulate {
        dst.fill(0.0);
    }
}
