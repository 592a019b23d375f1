//! The training path's attention softmax: `softmax(scale * scores + mask)` per row.

/// `softmax(scale * scores + mask)` over every row of `s` scores, in place (`mask` is laid
/// out as `scores`).
pub(crate) fn scaled_softmax(scores: &mut [f32], s: usize, scale: f32, mask: Option<&[f32]>) {
    if s == 0 {
        return;
    }
    super::dispatch(ScaledSoftmax {
        scores,
        s,
        scale,
        mask,
    })
}

/// The kernel of [`scaled_softmax`], a [`pulp::WithSimd`] so that the whole loop, exponentials included, is inlined into the
/// AVX2 or AVX-512 entry point (a closure this size would stay a separate baseline-SSE function).
struct ScaledSoftmax<'a> {
    scores: &'a mut [f32],
    s: usize,
    scale: f32,
    mask: Option<&'a [f32]>,
}

impl pulp::WithSimd for ScaledSoftmax<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let ScaledSoftmax {
            scores,
            s,
            scale,
            mask,
        } = self;
        for (row, r) in scores.chunks_exact_mut(s).enumerate() {
            r.iter_mut().for_each(|x| *x *= scale);
            if let Some(m) = mask {
                r.iter_mut()
                    .zip(&m[row * s..(row + 1) * s])
                    .for_each(|(x, m)| *x += m);
            }
            crate::fused::softmax_row(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::{values, SIZES};
    use super::super::{supported_levels, with_level};
    use super::*;

    #[test]
    fn scaled_softmax_matches_f64_on_awkward_widths() {
        for s in SIZES.into_iter().filter(|&s| s > 0) {
            let rows = 3;
            let x: Vec<f32> = values(rows * s, s as u64).iter().map(|v| 8.0 * v).collect();
            let mask: Vec<f32> = (0..rows * s)
                .map(|i| if i % 5 == 3 { f32::NEG_INFINITY } else { 0.0 })
                .collect();
            for with_mask in [false, true] {
                let m = with_mask.then_some(&mask[..]);
                for level in supported_levels() {
                    let mut got = x.clone();
                    with_level(level, || scaled_softmax(&mut got, s, 0.5, m));
                    for r in 0..rows {
                        let z: Vec<f64> = (0..s)
                            .map(|j| {
                                0.5 * x[r * s + j] as f64 + m.map_or(0.0, |m| m[r * s + j] as f64)
                            })
                            .collect();
                        let max = z.iter().fold(f64::NEG_INFINITY, |a, b| a.max(*b));
                        if max == f64::NEG_INFINITY {
                            continue; // a fully masked row: no reference value
                        }
                        let total: f64 = z.iter().map(|v| (v - max).exp()).sum();
                        for j in 0..s {
                            let want = (z[j] - max).exp() / total;
                            let o = got[r * s + j] as f64;
                            assert!(
                                (o - want).abs() <= 1e-6,
                                "{level:?} s {s} [{r},{j}]: {o} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
