//! Central-difference gradient checking shared by the integration tests.
#![allow(dead_code)]

use mmntp_tensor::Tensor;
use proptest::prelude::*;

/// Values and shape of one checked input.
pub type Input = (Vec<f32>, Vec<usize>);

/// Relative perturbation for the central difference. The forward runs in f32, so a step much
/// smaller than this drowns in rounding; much larger and the O(eps^2) truncation shows.
pub const EPS: f32 = 1e-2;

/// Checks the gradient of `f` w.r.t. every input against a central difference.
///
/// The scalar being differentiated is `L = sum_i r_i f(x)_i` with fixed pseudo-random
/// weights `r` (so every output element and its position matter); `L` is accumulated in f64
/// from the f32 forward, and the step actually taken (`(x+h) - (x-h)` after f32 rounding) is
/// the denominator.
pub fn check_grad(
    inputs: &[(Vec<f32>, Vec<usize>)],
    f: impl Fn(&[Tensor]) -> Tensor,
) -> Result<(), TestCaseError> {
    check_grad_tol(inputs, 1e-3, 1e-2, f)
}

pub fn check_grad_tol(
    inputs: &[(Vec<f32>, Vec<usize>)],
    abs_tol: f64,
    rel_tol: f64,
    f: impl Fn(&[Tensor]) -> Tensor,
) -> Result<(), TestCaseError> {
    let params: Vec<Tensor> = inputs
        .iter()
        .map(|(d, s)| Tensor::param(d.clone(), s))
        .collect();
    let out = f(&params);
    let weights = Tensor::rand_uniform(out.shape(), -1.0, 1.0, 0xC0FFEE);
    let grads = out.backward_with(&weights);
    let r = weights.to_vec();
    let loss = |xs: &[Tensor]| -> f64 {
        f(xs)
            .data()
            .iter()
            .zip(&r)
            .map(|(&o, &w)| o as f64 * w as f64)
            .sum()
    };
    for (i, (data, shape)) in inputs.iter().enumerate() {
        let analytic = grads
            .get(&params[i])
            .map(|g| g.to_vec())
            .unwrap_or_else(|| vec![0.0; data.len()]);
        prop_assert_eq!(analytic.len(), data.len());
        let with = |d: Vec<f32>| -> Vec<Tensor> {
            params
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    if k == i {
                        Tensor::new(d.clone(), shape)
                    } else {
                        p.clone()
                    }
                })
                .collect()
        };
        // Central difference with the step `h` actually taken after f32 rounding.
        let central = |j: usize, h: f32| -> f64 {
            let mut plus = data.clone();
            plus[j] += h;
            let mut minus = data.clone();
            minus[j] -= h;
            let step = plus[j] as f64 - minus[j] as f64;
            (loss(&with(plus)) - loss(&with(minus))) / step
        };
        for j in 0..data.len() {
            let h = EPS * data[j].abs().max(1.0);
            // Richardson extrapolation of two central differences cancels the O(h^2) term,
            // so strongly curved functions (the NLL near |rho| = 0.8 with small sigmas) are
            // checked to O(h^4) without a step so small that f32 rounding dominates.
            let numeric = (4.0 * central(j, h / 2.0) - central(j, h)) / 3.0;
            let a = analytic[j] as f64;
            prop_assert!(
                (a - numeric).abs() <= abs_tol + rel_tol * numeric.abs(),
                "input {} element {}: analytic {} vs numeric {} (input shape {:?})",
                i,
                j,
                a,
                numeric,
                shape
            );
        }
    }
    Ok(())
}

/// Shapes of rank in `ranks` with dims in 1..=max_dim.
pub fn shape(
    ranks: std::ops::RangeInclusive<usize>,
    max_dim: usize,
) -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(1..=max_dim, ranks)
}

/// Values uniform in `[lo, hi]` for a shape.
pub fn values(shape: &[usize], lo: f32, hi: f32) -> impl Strategy<Value = Vec<f32>> {
    let n: usize = shape.iter().product();
    prop::collection::vec(lo..=hi, n)
}

/// A tensor (values, shape) with the given rank range.
pub fn tensor(
    ranks: std::ops::RangeInclusive<usize>,
    max_dim: usize,
    lo: f32,
    hi: f32,
) -> impl Strategy<Value = (Vec<f32>, Vec<usize>)> {
    shape(ranks, max_dim).prop_flat_map(move |s| (values(&s, lo, hi), Just(s)))
}

/// Values kept at least `gap` away from 0 (for relu, division, log of |x|).
pub fn away_from_zero(v: Vec<f32>, gap: f32) -> Vec<f32> {
    v.into_iter()
        .map(|x| {
            if x.abs() < gap {
                if x < 0.0 {
                    x - gap
                } else {
                    x + gap
                }
            } else {
                x
            }
        })
        .collect()
}

/// 24 proptest cases, or `PROPTEST_CASES` for a longer hunt (`PROPTEST_CASES=2000 cargo test
/// -p mmntp-tensor --test tensor gradcheck::`).
pub fn proptest_config() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|c| c.parse().ok())
            .unwrap_or(24),
        ..ProptestConfig::default()
    }
}
