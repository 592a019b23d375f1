//! Matrix products with a few rows (1-8), the shape of every per-step product of the decoder
//! and of the one-target manoeuvre generator.
//!
//! faer packs its right-hand side for every call; with 1-6 rows that packing costs as much as
//! the product itself (14 % of one-target inference on the paper preset). These kernels read
//! the weight in place, once per block of up to four rows, keeping the block's accumulators in
//! registers (runtime SIMD dispatch, [`super::dispatch`], no unsafe). Each output sums its products
//! in increasing `k` order, with fused multiply-adds where the CPU has them.

use pulp::{Simd, WithSimd};

/// Largest row count these kernels are meant for; callers use faer above it. Measured on the
/// paper's shapes: the `nk` kernel beats faer from 1 row (2-3x for the manoeuvre generator's
/// 7680-wide weight) to 15 (one target's encoder, 1.2-1.4x).
pub const FEW_ROWS: usize = 16;

/// `out[r, :] = bias + x[r, :n_in] w` for `r < rows`, with `w` row-major `[n_in, n_out]`
/// (the `k`-major layout: a pre-transposed `Linear` weight, or a table of output rows),
/// row `r` of `x` at `x[r * x_stride..]` and `out` row-major `[rows, n_out]`. Without a
/// bias the outputs start at zero.
#[allow(clippy::too_many_arguments)]
pub fn rows_times_kn(
    out: &mut [f32],
    x: &[f32],
    x_stride: usize,
    rows: usize,
    w: &[f32],
    n_in: usize,
    n_out: usize,
    bias: Option<&[f32]>,
) {
    assert!(x_stride >= n_in && w.len() >= n_in * n_out && out.len() >= rows * n_out);
    assert!(rows == 0 || x.len() >= (rows - 1) * x_stride + n_in);
    assert!(bias.is_none_or(|b| b.len() >= n_out));
    super::dispatch(Kn {
        out,
        x,
        x_stride,
        rows,
        w,
        n_in,
        n_out,
        bias,
    });
}

/// Where the rows of an `nk` product's operands live.
#[derive(Clone, Copy, Debug)]
pub struct NkOperands<'a> {
    /// Row `r` at `x[r * x_stride..][..n_in]`.
    pub x: &'a [f32],
    pub x_stride: usize,
    /// Output `o`'s weight row at `w[o * w_stride..][..n_in]` (PyTorch `Linear` layout).
    pub w: &'a [f32],
    pub w_stride: usize,
    pub n_in: usize,
}

/// `out[r, o] = bias[o] + x[r, :] . w[o, :]` for `r < rows`, `o < n_out`, `out` row-major
/// `[rows, n_out]`. Weight rows are taken in groups and every block of up to four input rows
/// runs over a group while it sits in cache: each weight row is read from memory once for
/// all rows, the way a memory-bound weight with a few inputs wants.
pub fn rows_times_nk(
    out: &mut [f32],
    rows: usize,
    n_out: usize,
    operands: NkOperands<'_>,
    bias: Option<&[f32]>,
) {
    let NkOperands {
        x,
        x_stride,
        w,
        w_stride,
        n_in,
    } = operands;
    assert!(x_stride >= n_in && w_stride >= n_in && out.len() >= rows * n_out);
    assert!(rows == 0 || x.len() >= (rows - 1) * x_stride + n_in);
    assert!(n_out == 0 || w.len() >= (n_out - 1) * w_stride + n_in);
    assert!(bias.is_none_or(|b| b.len() >= n_out));
    super::dispatch(Nk {
        out,
        rows,
        n_out,
        operands,
        bias,
    });
}

/// [`rows_times_nk`] for a dense `Linear`: `x [rows, n_in]`, `w [n_out, n_in]`.
pub fn linear_few_rows(
    out: &mut [f32],
    x: &[f32],
    rows: usize,
    w: &[f32],
    b: &[f32],
    n_out: usize,
    n_in: usize,
) {
    let operands = NkOperands {
        x,
        x_stride: n_in,
        w,
        w_stride: n_in,
        n_in,
    };
    rows_times_nk(out, rows, n_out, operands, Some(b));
}

struct Kn<'a> {
    out: &'a mut [f32],
    x: &'a [f32],
    x_stride: usize,
    rows: usize,
    w: &'a [f32],
    n_in: usize,
    n_out: usize,
    bias: Option<&'a [f32]>,
}

/// One block of `R` rows of a [`Kn`] product, starting at row `r0`.
#[derive(Clone, Copy)]
struct KnBlock<'a> {
    x: &'a [f32],
    x_stride: usize,
    w: &'a [f32],
    n_in: usize,
    n_out: usize,
    bias: Option<&'a [f32]>,
}

impl WithSimd for Kn<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Self {
            out,
            x,
            x_stride,
            rows,
            w,
            n_in,
            n_out,
            bias,
        } = self;
        let mut r0 = 0;
        while r0 < rows {
            // Register budget (16 vector registers on AVX2): R x V accumulators, V weight
            // vectors shared by the rows, one broadcast input.
            let r = (rows - r0).min(4);
            let blk = KnBlock {
                x: &x[r0 * x_stride..],
                x_stride,
                w,
                n_in,
                n_out,
                bias,
            };
            let o = &mut out[r0 * n_out..(r0 + r) * n_out];
            match r {
                1 => kn_rows::<S, 1, 8>(simd, o, blk),
                2 => kn_rows::<S, 2, 4>(simd, o, blk),
                3 => kn_rows::<S, 3, 3>(simd, o, blk),
                _ => kn_rows::<S, 4, 2>(simd, o, blk),
            }
            r0 += r;
        }
    }
}

/// All columns of `R` rows: tiles of `VMAX` vectors, then one narrower tile for the remaining
/// whole vectors, then the columns past the last whole vector.
#[inline(always)]
fn kn_rows<S: Simd, const R: usize, const VMAX: usize>(simd: S, out: &mut [f32], b: KnBlock) {
    let lanes = S::F32_LANES;
    let whole = b.n_out / lanes;
    let mut v0 = 0;
    while v0 + VMAX <= whole {
        kn_tile::<S, R, VMAX>(simd, out, b, v0 * lanes);
        v0 += VMAX;
    }
    let col = v0 * lanes;
    match whole - v0 {
        0 => {}
        1 => kn_tile::<S, R, 1>(simd, out, b, col),
        2 => kn_tile::<S, R, 2>(simd, out, b, col),
        3 => kn_tile::<S, R, 3>(simd, out, b, col),
        4 => kn_tile::<S, R, 4>(simd, out, b, col),
        5 => kn_tile::<S, R, 5>(simd, out, b, col),
        6 => kn_tile::<S, R, 6>(simd, out, b, col),
        _ => kn_tile::<S, R, 7>(simd, out, b, col),
    }
    for c in whole * lanes..b.n_out {
        for r in 0..R {
            let xr = &b.x[r * b.x_stride..][..b.n_in];
            let mut acc = b.bias.map_or(0.0, |bias| bias[c]);
            for (k, xv) in xr.iter().enumerate() {
                acc = xv.mul_add(b.w[k * b.n_out + c], acc);
            }
            out[r * b.n_out + c] = acc;
        }
    }
}

/// Columns `col..col + V * lanes` of `R` rows.
#[inline(always)]
fn kn_tile<S: Simd, const R: usize, const V: usize>(
    simd: S,
    out: &mut [f32],
    b: KnBlock,
    col: usize,
) {
    let width = V * S::F32_LANES;
    let mut acc = [[simd.splat_f32s(0.0); V]; R];
    if let Some(bias) = b.bias {
        let (bv, _) = S::as_simd_f32s(&bias[col..col + width]);
        for row in acc.iter_mut() {
            row.copy_from_slice(bv);
        }
    }
    let xs: [&[f32]; R] = std::array::from_fn(|r| &b.x[r * b.x_stride..][..b.n_in]);
    for k in 0..b.n_in {
        let (wv, _) = S::as_simd_f32s(&b.w[k * b.n_out + col..][..width]);
        let wv: &[S::f32s; V] = wv.try_into().expect("width is V vectors");
        for (row, xr) in acc.iter_mut().zip(&xs) {
            let xk = simd.splat_f32s(xr[k]);
            for (a, wk) in row.iter_mut().zip(wv) {
                *a = simd.mul_add_f32s(xk, *wk, *a);
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        let (ov, _) = S::as_mut_simd_f32s(&mut out[r * b.n_out + col..][..width]);
        ov.copy_from_slice(row);
    }
}

struct Nk<'a> {
    out: &'a mut [f32],
    rows: usize,
    n_out: usize,
    operands: NkOperands<'a>,
    bias: Option<&'a [f32]>,
}

/// Outputs per group: a multiple of every tile's output count (8, 4, 3, 2), and 24 weight
/// rows of 512 floats (48 KB) stay in L2 while the row blocks pass over them.
const NK_GROUP: usize = 24;

impl WithSimd for Nk<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Self {
            out,
            rows,
            n_out,
            operands,
            bias,
        } = self;
        let mut o0 = 0;
        while o0 < n_out {
            let o1 = (o0 + NK_GROUP).min(n_out);
            let mut r0 = 0;
            while r0 < rows {
                // Register budget (16 vector registers on AVX2): R x O accumulators, R input
                // and O weight vectors.
                let r = (rows - r0).min(4);
                let blk = NkBlock {
                    x: &operands.x[r0 * operands.x_stride..],
                    out_row0: r0,
                    n_out,
                    operands,
                    bias,
                };
                match r {
                    1 => nk_rows::<S, 1, 8>(simd, out, blk, o0..o1),
                    2 => nk_rows::<S, 2, 4>(simd, out, blk, o0..o1),
                    3 => nk_rows::<S, 3, 3>(simd, out, blk, o0..o1),
                    _ => nk_rows::<S, 4, 2>(simd, out, blk, o0..o1),
                }
                r0 += r;
            }
            o0 = o1;
        }
    }
}

/// One block of rows of an [`Nk`] product; its row 0 is output row `out_row0`.
#[derive(Clone, Copy)]
struct NkBlock<'a> {
    x: &'a [f32],
    out_row0: usize,
    n_out: usize,
    operands: NkOperands<'a>,
    bias: Option<&'a [f32]>,
}

/// Outputs `outputs` of `R` rows, in groups of `O`, then one at a time.
#[inline(always)]
fn nk_rows<S: Simd, const R: usize, const O: usize>(
    simd: S,
    out: &mut [f32],
    b: NkBlock,
    outputs: std::ops::Range<usize>,
) {
    let mut o0 = outputs.start;
    while o0 + O <= outputs.end {
        nk_tile::<S, R, O>(simd, out, b, o0);
        o0 += O;
    }
    while o0 < outputs.end {
        nk_tile::<S, R, 1>(simd, out, b, o0);
        o0 += 1;
    }
}

/// Outputs `o0..o0 + O` of `R` rows: `R x O` vector accumulators over `k`, reduced at the end.
#[inline(always)]
fn nk_tile<S: Simd, const R: usize, const O: usize>(
    simd: S,
    out: &mut [f32],
    b: NkBlock,
    o0: usize,
) {
    let NkOperands {
        x_stride,
        w,
        w_stride,
        n_in,
        ..
    } = b.operands;
    let mut acc = [[simd.splat_f32s(0.0); O]; R];
    let xs: [(&[S::f32s], &[f32]); R] =
        std::array::from_fn(|r| S::as_simd_f32s(&b.x[r * x_stride..][..n_in]));
    let ws: [(&[S::f32s], &[f32]); O] =
        std::array::from_fn(|o| S::as_simd_f32s(&w[(o0 + o) * w_stride..][..n_in]));
    // Slices of exactly `whole` vectors: the loop below then indexes without bounds checks,
    // which keeps the row pointers in registers (measured: two spills per step otherwise).
    let whole = n_in / S::F32_LANES;
    let xv: [&[S::f32s]; R] = std::array::from_fn(|r| &xs[r].0[..whole]);
    let wv: [&[S::f32s]; O] = std::array::from_fn(|o| &ws[o].0[..whole]);
    for k in 0..whole {
        let wk: [S::f32s; O] = std::array::from_fn(|o| wv[o][k]);
        for (row, xr) in acc.iter_mut().zip(&xv) {
            let xk = xr[k];
            for (a, wv) in row.iter_mut().zip(&wk) {
                *a = simd.mul_add_f32s(xk, *wv, *a);
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (o, a) in row.iter().enumerate() {
            let mut sum = simd.reduce_sum_f32s(*a);
            for (xv, wv) in xs[r].1.iter().zip(ws[o].1) {
                sum = xv.mul_add(*wv, sum);
            }
            out[(b.out_row0 + r) * b.n_out + o0 + o] = sum + b.bias.map_or(0.0, |v| v[o0 + o]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::{cases, values, SIZES};
    use super::super::{supported_levels, with_level};
    use super::*;

    /// `x w` in f64 with `w` `[n_in, n_out]`, and the sum of the products' magnitudes.
    fn reference_kn(
        x: &[f32],
        stride: usize,
        rows: usize,
        w: &[f32],
        n_in: usize,
        n_out: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut out = vec![0.0; rows * n_out];
        let mut magnitude = vec![0.0; rows * n_out];
        for r in 0..rows {
            for c in 0..n_out {
                for k in 0..n_in {
                    let p = x[r * stride + k] as f64 * w[k * n_out + c] as f64;
                    out[r * n_out + c] += p;
                    magnitude[r * n_out + c] += p.abs();
                }
            }
        }
        (out, magnitude)
    }

    /// The classic bound of a recursive f32 sum of `n` terms: `n u` times the sum of their
    /// magnitudes (`u = 2^-24`; a fused multiply-add rounds once per term, a split one twice,
    /// hence the factor 2), the bias being one more term.
    fn tolerance(n_in: usize, magnitude: f64) -> f64 {
        // f32::EPSILON = 2u.
        (n_in + 1) as f64 * f64::from(f32::EPSILON) * magnitude
    }

    #[test]
    fn kn_of_a_hand_product() {
        // x = [[1, 2], [3, -1]], w = [[1, 0, 2], [0.5, 1, -1]] (n_in 2, n_out 3), b = [1, 0, 0]:
        // row 0: [1 + 1 + 1, 2, 2 - 2] = [3, 2, 0]; row 1: [1 + 3 - 0.5, -1, 6 + 1] = [3.5, -1, 7].
        for level in supported_levels() {
            with_level(level, || {
                let mut out = [9.0; 6];
                let w = [1.0, 0.0, 2.0, 0.5, 1.0, -1.0];
                let x = [1.0, 2.0, 3.0, -1.0];
                rows_times_kn(&mut out, &x, 2, 2, &w, 2, 3, Some(&[1.0, 0.0, 0.0]));
                assert_eq!(out, [3.0, 2.0, 0.0, 3.5, -1.0, 7.0], "{level:?}");
                // Same product written as x w^T with w^T = [[1, 0.5], [0, 1], [2, -1]].
                let mut nk = [9.0; 6];
                let wt = [1.0, 0.5, 0.0, 1.0, 2.0, -1.0];
                linear_few_rows(&mut nk, &x, 2, &wt, &[1.0, 0.0, 0.0], 3, 2);
                assert_eq!(nk, out, "{level:?}");
            });
        }
    }

    /// Both layouts on every level against the f64 product; `x` strided by `pad`, the `nk`
    /// weight with its own row padding.
    #[allow(clippy::too_many_arguments)]
    fn check(rows: usize, n_in: usize, n_out: usize, pad: usize, with_bias: bool, seed: u64) {
        let stride = n_in + pad;
        let x = values(rows * stride, seed);
        let w = values(n_in * n_out, seed ^ 0x9e37);
        let b = values(n_out, seed ^ 0x51);
        let (want, magnitude) = reference_kn(&x, stride, rows, &w, n_in, n_out);
        let w_stride = n_in + (pad + 1) % 3;
        let mut wt = vec![f32::NAN; n_out * w_stride];
        for c in 0..n_out {
            for k in 0..n_in {
                wt[c * w_stride + k] = w[k * n_out + c];
            }
        }
        let bias = with_bias.then_some(&b[..]);
        for level in supported_levels() {
            let (got, got_nk) = with_level(level, || {
                let mut got = vec![f32::NAN; rows * n_out];
                rows_times_kn(&mut got, &x, stride, rows, &w, n_in, n_out, bias);
                let mut got_nk = vec![f32::NAN; rows * n_out];
                let operands = NkOperands {
                    x: &x,
                    x_stride: stride,
                    w: &wt,
                    w_stride,
                    n_in,
                };
                rows_times_nk(&mut got_nk, rows, n_out, operands, bias);
                (got, got_nk)
            });
            for i in 0..rows * n_out {
                let bias = if with_bias { b[i % n_out] as f64 } else { 0.0 };
                let want = want[i] + bias;
                let tol = tolerance(n_in, magnitude[i] + bias.abs());
                assert!(
                    (got[i] as f64 - want).abs() <= tol,
                    "{level:?} kn {rows}x{n_in}x{n_out} [{i}]: {} vs {want} (tolerance {tol})",
                    got[i]
                );
                assert!(
                    (got_nk[i] as f64 - want).abs() <= tol,
                    "{level:?} nk {rows}x{n_in}x{n_out} [{i}]: {} vs {want} (tolerance {tol})",
                    got_nk[i]
                );
            }
        }
    }

    /// Every awkward width for the inputs and the outputs (tails of 8- and 16-lane vectors,
    /// every narrower tile), the row counts of every row block and the largest.
    #[test]
    fn few_row_products_on_awkward_sizes() {
        for rows in [0, 1, 2, 3, 4, 5, 7, FEW_ROWS] {
            for n_in in SIZES {
                for n_out in SIZES.into_iter().chain([129, 143]) {
                    check(
                        rows,
                        n_in,
                        n_out,
                        1,
                        true,
                        (rows * 1000 + n_in * 10 + n_out) as u64,
                    );
                }
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(cases()))]

        /// Every row count 1-17 (row blocks of 4, 3, 2, 1), output widths that leave every
        /// narrower tile and a sub-vector tail, a strided `x` (the decoder reads a prefix of
        /// each feature row), with and without bias.
        #[test]
        fn few_row_products_match_the_f64_product(
            rows in 1usize..18,
            n_in in 1usize..40,
            n_out in 1usize..150,
            pad in 0usize..3,
            with_bias in proptest::prelude::any::<bool>(),
            seed in proptest::prelude::any::<u64>(),
        ) {
            check(rows, n_in, n_out, pad, with_bias, seed);
        }
    }
}
