//! Forward-only building blocks on row-major f32 slices for the inference path.
//!
//! These are inference kernels, not a second autograd: no graph, no gradients, buffers owned
//! by the caller so that the autoregressive loop allocates nothing per step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use pulp::{Arch, Simd, WithSimd};

use crate::few_rows::{linear_few_rows, FEW_ROWS};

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

/// `x = LayerNorm(x + residual)` per row of width `d` (biased variance, as PyTorch).
///
/// Vectorised (runtime SIMD dispatch): the decoder normalises three rows per token and step,
/// and a scalar sum of 512 floats is a chain of 512 dependent adds.
pub(crate) fn add_layer_norm(
    x: &mut [f32],
    residual: &[f32],
    gamma: &[f32],
    beta: &[f32],
    d: usize,
    eps: f32,
) {
    Arch::new().dispatch(AddLayerNorm {
        x,
        residual,
        gamma,
        beta,
        d,
        eps,
    });
}

struct AddLayerNorm<'a> {
    x: &'a mut [f32],
    residual: &'a [f32],
    gamma: &'a [f32],
    beta: &'a [f32],
    d: usize,
    eps: f32,
}

impl WithSimd for AddLayerNorm<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Self {
            x,
            residual,
            gamma,
            beta,
            d,
            eps,
        } = self;
        let (gamma, beta) = (&gamma[..d], &beta[..d]);
        for (row, res) in x.chunks_exact_mut(d).zip(residual.chunks_exact(d)) {
            let (rh, rt) = S::as_mut_simd_f32s(row);
            let (sh, st) = S::as_simd_f32s(res);
            let mut acc = simd.splat_f32s(0.0);
            for (v, r) in rh.iter_mut().zip(sh) {
                *v = simd.add_f32s(*v, *r);
                acc = simd.add_f32s(acc, *v);
            }
            let mut sum = simd.reduce_sum_f32s(acc);
            for (v, r) in rt.iter_mut().zip(st) {
                *v += r;
                sum += *v;
            }
            let mean = sum / d as f32;
            let mean_v = simd.splat_f32s(mean);
            let mut acc = simd.splat_f32s(0.0);
            for v in rh.iter() {
                let c = simd.sub_f32s(*v, mean_v);
                acc = simd.mul_add_e_f32s(c, c, acc);
            }
            let mut sq = simd.reduce_sum_f32s(acc);
            for v in rt.iter() {
                sq += (v - mean) * (v - mean);
            }
            let inv = 1.0 / (sq / d as f32 + eps).sqrt();
            let inv_v = simd.splat_f32s(inv);
            let (gh, gt) = S::as_simd_f32s(gamma);
            let (bh, bt) = S::as_simd_f32s(beta);
            for ((v, g), b) in rh.iter_mut().zip(gh).zip(bh) {
                let c = simd.mul_f32s(simd.sub_f32s(*v, mean_v), inv_v);
                *v = simd.mul_add_e_f32s(c, *g, *b);
            }
            for ((v, g), b) in rt.iter_mut().zip(gt).zip(bt) {
                *v = (*v - mean) * inv * g + b;
            }
        }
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

/// Where the queries, keys and values of one attention call live.
pub(crate) struct AttentionInputs<'a> {
    /// Queries, row `(r * tq + i)` at `q[.. * q_stride ..]`, width `d`.
    pub q: &'a [f32],
    pub q_stride: usize,
    /// Keys and values of key-row `kr`, position `s` at `(kr * kv_len + s) * kv_stride`.
    pub k: &'a [f32],
    pub v: &'a [f32],
    pub kv_stride: usize,
    pub kv_len: usize,
}

/// Scaled dot-product attention over `heads` heads of width `hd`.
///
/// Query rows are `rows x tq`; query `(r, i)` sits at sequence position `t0 + i` and uses key
/// row `key_row(r)`. With `causal` it sees keys `0..=t0+i`, otherwise all `kv_len`.
/// Writes `out[(r * tq + i) * d ..]` (width `d = heads * hd`). `scores` needs `kv_len` floats.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention(
    out: &mut [f32],
    inp: &AttentionInputs<'_>,
    rows: usize,
    tq: usize,
    t0: usize,
    causal: bool,
    key_row: impl Fn(usize) -> usize,
    heads: usize,
    hd: usize,
    scores: &mut [f32],
) {
    let d = heads * hd;
    let scale = 1.0 / (hd as f32).sqrt();
    for r in 0..rows {
        let kr = key_row(r);
        for i in 0..tq {
            let n_keys = if causal { t0 + i + 1 } else { inp.kv_len };
            let qrow = &inp.q[(r * tq + i) * inp.q_stride..][..d];
            let orow = &mut out[(r * tq + i) * d..][..d];
            for h in 0..heads {
                let qh = &qrow[h * hd..(h + 1) * hd];
                let mut max = f32::NEG_INFINITY;
                for (s, score) in scores[..n_keys].iter_mut().enumerate() {
                    let kh = &inp.k[(kr * inp.kv_len + s) * inp.kv_stride + h * hd..][..hd];
                    *score = dot(qh, kh) * scale;
                    max = max.max(*score);
                }
                let mut total = 0.0;
                for score in &mut scores[..n_keys] {
                    *score = (*score - max).exp();
                    total += *score;
                }
                let oh = &mut orow[h * hd..(h + 1) * hd];
                oh.fill(0.0);
                for (s, score) in scores[..n_keys].iter().enumerate() {
                    let a = score / total;
                    let vh = &inp.v[(kr * inp.kv_len + s) * inp.kv_stride + h * hd..][..hd];
                    for (o, v) in oh.iter_mut().zip(vh) {
                        *o += a * v;
                    }
                }
            }
        }
    }
}

/// Dot product with 8 independent accumulators so the compiler vectorises it.
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ac, ar) = a.split_at(a.len() / 8 * 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut sum: f32 = acc.iter().sum();
    for (x, y) in ar.iter().zip(br) {
        sum += x * y;
    }
    sum
}

#[cfg(test)]
pub(crate) mod tests {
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
    fn layer_norm_of_a_hand_row() {
        // [1, 3] + [0, 0]: mean 2, var 1, normalised [-1, 1] / sqrt(1 + eps).
        let mut x = [1.0, 3.0];
        add_layer_norm(&mut x, &[0.0, 0.0], &[2.0, 1.0], &[0.0, 0.5], 2, 0.0);
        assert_eq!(x, [-2.0, 1.5]);
    }

    /// LayerNorm of one row in f64, the plain two-pass formula.
    fn layer_norm_reference(x: &[f32], res: &[f32], g: &[f32], b: &[f32], eps: f32) -> Vec<f64> {
        let v: Vec<f64> = x
            .iter()
            .zip(res)
            .map(|(a, r)| *a as f64 + *r as f64)
            .collect();
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / n;
        let inv = 1.0 / (var + eps as f64).sqrt();
        v.iter()
            .zip(g.iter().zip(b))
            .map(|(a, (g, b))| (a - mean) * inv * *g as f64 + *b as f64)
            .collect()
    }

    /// Proptest cases: `PROPTEST_CASES` when set (CI's stress runs), else 64.
    pub(crate) fn cases() -> u32 {
        std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(64)
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(cases()))]

        /// The SIMD layer norm (vector body and scalar tail: widths 1..70 straddle the lane
        /// count) against the f64 formula. The tolerance is a bound, not a guess: f32 sums of
        /// `d` terms are off by at most `d * 2^-24` relative to the sum of magnitudes, which
        /// the centring amplifies by `max |x| / sigma` and the output scales by `|gamma|`
        /// and `|z| <= sqrt(d)`.
        #[test]
        fn simd_layer_norm_matches_the_formula(
            d in 1usize..70,
            rows in 1usize..4,
            seed in proptest::prelude::any::<u64>(),
        ) {
            let mut state = seed | 1;
            let mut next = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            };
            let x: Vec<f32> = (0..rows * d).map(|_| 50.0 * next()).collect();
            let res: Vec<f32> = (0..rows * d).map(|_| 5.0 * next()).collect();
            let g: Vec<f32> = (0..d).map(|_| 2.0 * next()).collect();
            let b: Vec<f32> = (0..d).map(|_| next()).collect();
            let eps = 1e-5;
            let mut got = x.clone();
            add_layer_norm(&mut got, &res, &g, &b, d, eps);
            for r in 0..rows {
                let span = r * d..(r + 1) * d;
                let want = layer_norm_reference(&x[span.clone()], &res[span.clone()], &g, &b, eps);
                let v: Vec<f64> = x[span.clone()].iter().zip(&res[span.clone()])
                    .map(|(a, r)| *a as f64 + *r as f64).collect();
                let mean = v.iter().sum::<f64>() / d as f64;
                let sigma = (v.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / d as f64
                    + eps as f64).sqrt();
                let amplification = 1.0 + v.iter().fold(0.0f64, |m, a| m.max(a.abs())) / sigma;
                for (i, (&o, w)) in got[span].iter().zip(&want).enumerate() {
                    let tol = 1e-5 * (d as f64).sqrt() * (1.0 + g[i].abs() as f64) * amplification
                        + 1e-6 * (1.0 + b[i].abs() as f64);
                    proptest::prop_assert!(
                        (o as f64 - w).abs() <= tol,
                        "row {} col {}: {} vs {} (tolerance {})", r, i, o, w, tol
                    );
                }
            }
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

    #[test]
    fn causal_attention_with_one_key_returns_its_value() {
        // The first query of a causal sequence sees only key 0, so its output is value 0.
        let q = [1.0, 2.0, 3.0, 4.0];
        let k = [0.3, -0.2, 5.0, 1.0];
        let v = [7.0, 8.0, -1.0, 2.0];
        let mut out = [0.0; 4];
        let mut scores = [0.0; 2];
        let inp = AttentionInputs {
            q: &q,
            q_stride: 2,
            k: &k,
            v: &v,
            kv_stride: 2,
            kv_len: 2,
        };
        attention(&mut out, &inp, 1, 2, 0, true, |r| r, 1, 2, &mut scores);
        assert_eq!(&out[..2], &[7.0, 8.0]);
        // Query 1 = [3, 4] sees both keys: scores (3*0.3 - 4*0.2, 15 + 4) / sqrt 2.
        let s = [(0.9f32 - 0.8) / 2f32.sqrt(), 19.0 / 2f32.sqrt()];
        let w1 = 1.0 / (1.0 + (s[0] - s[1]).exp());
        assert!((out[2] - ((1.0 - w1) * 7.0 - w1)).abs() < 1e-5);
    }
}
