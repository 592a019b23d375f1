//! Forward-only building blocks on row-major f32 slices for the inference path (the SIMD
//! kernels among them live in [`mmntp_tensor::simd`]).
//!
//! These are inference kernels, not a second autograd: no graph, no gradients, buffers owned
//! by the caller so that the autoregressive loop allocates nothing per step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
pub(crate) use mmntp_tensor::simd::{add_layer_norm, attention, dot, AttentionInputs};
use mmntp_tensor::simd::{linear_few_rows, FEW_ROWS};

/// `out[rows, n_out] = x[rows, n_in] * w[n_out, n_in]^T + b` (PyTorch `Linear` layout).
///
/// Up to [`FEW_ROWS`] rows (the decoder's per-step tokens, one target's encoder) go through
/// the few-row kernel on one thread; faer's packing costs more than it saves there. Not for
/// narrow inputs (the encoder's 18 features): the kernel's per-output reduction would cost
/// as much as the dot product.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear(
    out: &mut [f32],
    x: &[f32],
    rows: usize,
    w: &[f32],
    b: &[f32],
    n_out: usize,
    n_in: usize,
    par: Par,
) {
    if rows <= FEW_ROWS && n_in >= 64 {
        // Large enough to pay for a fork (one target's encoder projections, the manoeuvre
        // generator): each thread takes half the outputs, i.e. half the weight rows.
        if par.degree() > 1 && n_out >= 2 && rows * n_in * n_out >= 1 << 20 {
            let half = n_out / 2;
            let (wa, wb) = w.split_at(half * n_in);
            let (ba, bb) = b.split_at(half);
            let mut right = vec![0.0; rows * (n_out - half)];
            let out = &mut out[..rows * n_out];
            let mut left = vec![0.0; rows * half];
            rayon::join(
                || linear_few_rows(&mut left, x, rows, wa, ba, half, n_in),
                || linear_few_rows(&mut right, x, rows, wb, bb, n_out - half, n_in),
            );
            for ((row, l), r) in out
                .chunks_exact_mut(n_out)
                .zip(left.chunks_exact(half))
                .zip(right.chunks_exact(n_out - half))
            {
                row[..half].copy_from_slice(l);
                row[half..].copy_from_slice(r);
            }
        } else {
            linear_few_rows(out, x, rows, w, b, n_out, n_in);
        }
        return;
    }
    let out = &mut out[..rows * n_out];
    let lhs = MatRef::from_row_major_slice(&x[..rows * n_in], rows, n_in);
    let rhs = MatRef::from_row_major_slice(w, n_out, n_in).transpose();
    matmul(
        MatMut::from_row_major_slice_mut(out, rows, n_out),
        Accum::Replace,
        lhs,
        rhs,
        1.0f32,
        par,
    );
    for row in out.chunks_exact_mut(n_out) {
        for (o, bias) in row.iter_mut().zip(b) {
            *o += bias;
        }
    }
}

/// In-place ReLU.
pub(crate) fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Sinusoidal positional encoding table `[max_len, d]`, computed in f32 as the PyTorch module.
pub(crate) fn positional_encoding(max_len: usize, d: usize) -> Vec<f32> {
    let mut pe = vec![0.0f32; max_len * d];
    let scale = -(10000.0f32).ln() / d as f32;
    for pos in 0..max_len {
        for i in (0..d).step_by(2) {
            let angle = pos as f32 * (i as f32 * scale).exp();
            pe[pos * d + i] = angle.sin();
            pe[pos * d + i + 1] = angle.cos();
        }
    }
    pe
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_uses_the_pytorch_weight_layout() {
        // w = [[1, 2], [3, 4], [5, 6]] (out 3, in 2), x = [1, -1], b = [0.5, 0, 0]:
        // out = [1-2+0.5, 3-4, 5-6] = [-0.5, -1, -1].
        let mut out = [0.0; 3];
        linear(
            &mut out,
            &[1.0, -1.0],
            1,
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            &[0.5, 0.0, 0.0],
            3,
            2,
            Par::Seq,
        );
        assert_eq!(out, [-0.5, -1.0, -1.0]);
    }

    #[test]
    fn linear_split_over_two_threads_equals_one_thread() {
        // 3 x 1024 x 343 = 1,053,696 multiply-adds: past the fork threshold; the odd width
        // gives the halves 171 and 172 outputs. Each output is the same dot product on
        // either path, so the results are bitwise equal; faer's path (rows past FEW_ROWS)
        // is the independent reference.
        let (rows, n_in, n_out) = (3, 1024, 343);
        let x: Vec<f32> = (0..rows * n_in)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) / 8.0)
            .collect();
        let w: Vec<f32> = (0..n_out * n_in)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) / 16.0)
            .collect();
        let b: Vec<f32> = (0..n_out).map(|i| i as f32 / 100.0).collect();
        let (mut one, mut two) = (vec![0.0; rows * n_out], vec![0.0; rows * n_out]);
        linear(&mut one, &x, rows, &w, &b, n_out, n_in, Par::Seq);
        linear(&mut two, &x, rows, &w, &b, n_out, n_in, Par::rayon(2));
        assert_eq!(one, two);
        let rows_many = FEW_ROWS + 1;
        let x_many: Vec<f32> = x.iter().cycle().take(rows_many * n_in).copied().collect();
        let mut faer_out = vec![0.0; rows_many * n_out];
        linear(
            &mut faer_out,
            &x_many,
            rows_many,
            &w,
            &b,
            n_out,
            n_in,
            Par::Seq,
        );
        for (a, f) in one.iter().zip(&faer_out) {
            // Products are multiples of 1/128 with |x w| <= 30/128, so every partial sum is a
            // multiple of 1/128 below 240 in magnitude: exact in f32 (2^15 steps of 1/128,
            // fewer than 2^24) in any order. The bias is then one rounding on both paths.
            assert_eq!(a, f);
        }
    }

    #[test]
    fn positional_encoding_matches_the_formula() {
        let pe = positional_encoding(3, 4);
        // pos 1, i = 2: angle = 1 * 10000^(-2/4) = 0.01.
        assert!((pe[4 + 2] - 0.01f32.sin()).abs() < 1e-7);
        assert!((pe[4 + 3] - 0.01f32.cos()).abs() < 1e-7);
        assert_eq!(pe[0..4], [0.0, 1.0, 0.0, 1.0]);
    }
}
