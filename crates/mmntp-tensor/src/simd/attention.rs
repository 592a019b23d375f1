//! The inference path's scaled dot-product attention over row-major slices, and the dot
//! product it (and the decoder's single-query heads) is made of.

use pulp::{Simd, WithSimd};

/// `a . b` over the shorter of the two, in vector lanes with two accumulators (fused
/// multiply-adds where the level has them), the lanes' tail in plain adds.
#[inline(always)]
pub fn dot_with<S: Simd>(simd: S, a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (ah, at) = S::as_simd_f32s(&a[..n]);
    let (bh, bt) = S::as_simd_f32s(&b[..n]);
    let mut acc0 = simd.splat_f32s(0.0);
    let mut acc1 = simd.splat_f32s(0.0);
    let mut pairs_a = ah.chunks_exact(2);
    let mut pairs_b = bh.chunks_exact(2);
    for (x, y) in (&mut pairs_a).zip(&mut pairs_b) {
        acc0 = simd.mul_add_e_f32s(x[0], y[0], acc0);
        acc1 = simd.mul_add_e_f32s(x[1], y[1], acc1);
    }
    if let (Some(x), Some(y)) = (pairs_a.remainder().first(), pairs_b.remainder().first()) {
        acc0 = simd.mul_add_e_f32s(*x, *y, acc0);
    }
    let mut sum = simd.reduce_sum_f32s(simd.add_f32s(acc0, acc1));
    for (x, y) in at.iter().zip(bt) {
        sum += x * y;
    }
    sum
}

/// `a . b` at the dispatched level (see [`dot_with`]). In a loop, prefer a kernel that calls
/// [`dot_with`] inside one dispatch.
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    super::dispatch(Dot { a, b })
}

struct Dot<'a> {
    a: &'a [f32],
    b: &'a [f32],
}

impl WithSimd for Dot<'_> {
    type Output = f32;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> f32 {
        dot_with(simd, self.a, self.b)
    }
}

/// Where the queries, keys and values of one attention call live.
#[derive(Clone, Copy, Debug)]
pub struct AttentionInputs<'a> {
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
pub fn attention(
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
    super::dispatch(Attention {
        out,
        inp,
        rows,
        tq,
        t0,
        causal,
        key_row,
        heads,
        hd,
        scores,
    })
}

struct Attention<'a, 'b, F> {
    out: &'a mut [f32],
    inp: &'a AttentionInputs<'b>,
    rows: usize,
    tq: usize,
    t0: usize,
    causal: bool,
    key_row: F,
    heads: usize,
    hd: usize,
    scores: &'a mut [f32],
}

impl<F: Fn(usize) -> usize> WithSimd for Attention<'_, '_, F> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Attention {
            out,
            inp,
            rows,
            tq,
            t0,
            causal,
            key_row,
            heads,
            hd,
            scores,
        } = self;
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
                        *score = dot_with(simd, qh, kh) * scale;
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
}

#[cfg(test)]
mod tests {
    use super::super::testing::{values, SIZES};
    use super::super::{supported_levels, with_level};
    use super::*;

    #[test]
    fn dot_on_awkward_lengths_matches_f64() {
        for n in SIZES.into_iter().chain([100, 511, 512, 513]) {
            let a = values(n, n as u64 + 1);
            let b = values(n + 3, n as u64 + 2);
            let want: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            let magnitude: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (*x as f64 * *y as f64).abs())
                .sum();
            let tol = (n + 1) as f64 * f64::from(f32::EPSILON) * magnitude;
            for level in supported_levels() {
                // `b` is longer: the product runs over `a`'s length.
                let got = with_level(level, || dot(&a, &b));
                assert!(
                    (got as f64 - want).abs() <= tol,
                    "{level:?} n {n}: {got} vs {want}"
                );
            }
        }
    }

    /// Attention in f64, the textbook formula, for one query row against its keys.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        q: &[f32],
        k: &[f32],
        v: &[f32],
        n_keys: usize,
        stride: usize,
        h: usize,
        hd: usize,
    ) -> Vec<f64> {
        let scale = 1.0 / (hd as f64).sqrt();
        let scores: Vec<f64> = (0..n_keys)
            .map(|s| {
                (0..hd)
                    .map(|j| q[h * hd + j] as f64 * k[s * stride + h * hd + j] as f64)
                    .sum::<f64>()
                    * scale
            })
            .collect();
        let max = scores.iter().fold(f64::NEG_INFINITY, |m, s| m.max(*s));
        let e: Vec<f64> = scores.iter().map(|s| (s - max).exp()).collect();
        let total: f64 = e.iter().sum();
        (0..hd)
            .map(|j| {
                (0..n_keys)
                    .map(|s| e[s] / total * v[s * stride + h * hd + j] as f64)
                    .sum()
            })
            .collect()
    }

    #[test]
    fn attention_matches_the_formula_on_awkward_sizes() {
        for hd in [1, 7, 16, 17, 33] {
            for kv_len in [1, 2, 9, 16, 17] {
                let heads = 2;
                let d = heads * hd;
                let (tq, stride) = (3.min(kv_len), d + 1);
                let q = values(2 * tq * stride, (hd * 100 + kv_len) as u64);
                let k = values(2 * kv_len * stride, 3 + hd as u64);
                let v = values(2 * kv_len * stride, 5 + kv_len as u64);
                let inp = AttentionInputs {
                    q: &q,
                    q_stride: stride,
                    k: &k,
                    v: &v,
                    kv_stride: stride,
                    kv_len,
                };
                for causal in [false, true] {
                    let t0 = kv_len - tq;
                    for level in supported_levels() {
                        let mut out = vec![f32::NAN; 2 * tq * d];
                        let mut scores = vec![0.0; kv_len];
                        // Query row r reads key row 1 - r.
                        with_level(level, || {
                            attention(
                                &mut out,
                                &inp,
                                2,
                                tq,
                                t0,
                                causal,
                                |r| 1 - r,
                                heads,
                                hd,
                                &mut scores,
                            )
                        });
                        for r in 0..2 {
                            for i in 0..tq {
                                let n_keys = if causal { t0 + i + 1 } else { kv_len };
                                let qrow = &q[(r * tq + i) * stride..];
                                let kr = 1 - r;
                                for h in 0..heads {
                                    let want = reference(
                                        qrow,
                                        &k[kr * kv_len * stride..],
                                        &v[kr * kv_len * stride..],
                                        n_keys,
                                        stride,
                                        h,
                                        hd,
                                    );
                                    for (j, w) in want.iter().enumerate() {
                                        let o = out[(r * tq + i) * d + h * hd + j];
                                        assert!((o as f64 - w).abs() <= 1e-5, "{level:?} hd {hd} kv {kv_len} causal {causal}: {o} vs {w}");
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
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
