//! The inference path's fused residual add and layer norm.

use pulp::{Simd, WithSimd};

/// `x = LayerNorm(x + residual)` per row of width `d` (biased variance, as PyTorch).
///
/// Vectorised (runtime SIMD dispatch): the decoder normalises three rows per token and step,
/// and a scalar sum of 512 floats is a chain of 512 dependent adds.
pub fn add_layer_norm(
    x: &mut [f32],
    residual: &[f32],
    gamma: &[f32],
    beta: &[f32],
    d: usize,
    eps: f32,
) {
    if d == 0 {
        return;
    }
    super::dispatch(AddLayerNorm {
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

#[cfg(test)]
mod tests {
    use super::super::testing::{cases, values, SIZES};
    use super::super::{supported_levels, with_level};
    use super::*;

    #[test]
    fn layer_norm_of_a_hand_row() {
        // [1, 3] + [0, 0]: mean 2, var 1, normalised [-1, 1] / sqrt(1 + eps).
        for level in supported_levels() {
            let mut x = [1.0, 3.0];
            with_level(level, || {
                add_layer_norm(&mut x, &[0.0, 0.0], &[2.0, 1.0], &[0.0, 0.5], 2, 0.0)
            });
            assert_eq!(x, [-2.0, 1.5], "{level:?}");
        }
    }

    /// Every awkward width on every level against the plain f64 formula (inputs within 20 of
    /// zero: the amplification of the property test below stays under 100).
    #[test]
    fn layer_norm_on_awkward_widths() {
        for d in SIZES.into_iter().filter(|&d| d > 0) {
            let rows = 3;
            let x: Vec<f32> = values(rows * d, d as u64)
                .iter()
                .map(|v| 20.0 * v)
                .collect();
            let res = values(rows * d, 7 + d as u64);
            let g = values(d, 11 + d as u64);
            let b = values(d, 13 + d as u64);
            for level in supported_levels() {
                let mut got = x.clone();
                with_level(level, || add_layer_norm(&mut got, &res, &g, &b, d, 1e-5));
                for r in 0..rows {
                    let span = r * d..(r + 1) * d;
                    let want =
                        layer_norm_reference(&x[span.clone()], &res[span.clone()], &g, &b, 1e-5);
                    for (i, (o, w)) in got[span].iter().zip(&want).enumerate() {
                        let tol = 1e-4 * (d as f64).sqrt() * (1.0 + g[i].abs() as f64);
                        assert!(
                            (*o as f64 - w).abs() <= tol,
                            "{level:?} d {d} row {r} col {i}: {o} vs {w}"
                        );
                    }
                }
            }
        }
        // Width 0: nothing to do, nothing touched.
        add_layer_norm(&mut [], &[], &[], &[], 0, 1e-5);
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
            for level in supported_levels() {
            let mut got = x.clone();
            with_level(level, || add_layer_norm(&mut got, &res, &g, &b, d, eps));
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
                        "{:?} row {} col {}: {} vs {} (tolerance {})", level, r, i, o, w, tol
                    );
                }
            }
            }
        }
    }
}
