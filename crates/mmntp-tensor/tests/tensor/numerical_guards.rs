//! Numerical guards (issue #7): the bivariate NLL for tiny sigmas and |rho| close to 1, and
//! softmax, log-softmax and cross-entropy for logits around 1e4, stay finite and correct,
//! values and gradients.

use mmntp_tensor::{Reduction, Tensor, NLL_RHO_MAX, NLL_SIGMA_MIN};

/// NLL and its gradient for one element `(mu_x, mu_y, sigma_x, sigma_y, rho)` at `(x, y)`.
fn nll(params: [f32; 5], target: [f32; 2]) -> (f32, Vec<f32>) {
    let p = Tensor::param(params.to_vec(), &[1, 5]);
    let y = Tensor::new(target.to_vec(), &[1, 2]);
    let loss = p.bivariate_nll(&y).sum(&[0], false);
    let grads = loss.backward();
    let g = grads.get(&p).expect("gradient of the params").to_vec();
    (loss.to_vec()[0], g)
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

#[test]
fn nll_at_a_tiny_sigma_is_the_clamped_closed_form() {
    // sigma 1e-9 is floored to 1e-6; target on the mean, rho 0: z = 0, so
    // nll = ln(2 pi) + 2 ln(1e-6) = 1.837877 - 27.631021 = -25.793144.
    let (v, g) = nll([0.0, 0.0, 1e-9, 1e-9, 0.0], [0.0, 0.0]);
    let expected = LN_2PI + 2.0 * (NLL_SIGMA_MIN).ln();
    assert!((v as f64 - expected).abs() < 1e-4, "{v} vs {expected}");
    assert!(g.iter().all(|x| x.is_finite()), "{g:?}");
    // Off the mean by 1e-6 m in x at sigma 1e-6: z = 1, nll grows by exactly 1/2.
    let (v1, g1) = nll([0.0, 0.0, 1e-9, 1e-9, 0.0], [1e-6, 0.0]);
    assert!(((v1 - v) as f64 - 0.5).abs() < 1e-3, "{v1} - {v}");
    assert!(g1.iter().all(|x| x.is_finite()), "{g1:?}");
    // Zero and negative sigmas are the same floor, not a NaN or -inf.
    for s in [0.0, -3.0] {
        let (vz, gz) = nll([0.0, 0.0, s, s, 0.0], [0.0, 0.0]);
        assert_eq!(vz, v, "sigma {s}");
        assert!(gz.iter().all(|x| x.is_finite()), "sigma {s}: {gz:?}");
    }
}

#[test]
fn nll_as_rho_approaches_one_stays_finite_and_continuous() {
    // On the mean with unit sigmas: nll = ln(2 pi) + 0.5 ln(1 - rho^2). For rho at or past
    // the clamp 1 - 1e-6 the log term is 0.5 ln((1e-6)(2 - 1e-6)) = 0.5 (-13.122363)
    // = -6.561181, so nll = -4.723304 for rho = 1 - 1e-6, 1, 1.5 alike.
    let q = (1.0 - NLL_RHO_MAX) * (1.0 + NLL_RHO_MAX);
    let at_clamp = LN_2PI + 0.5 * q.ln();
    for rho in [0.999_999_f32, 1.0, 1.5, -1.0, -0.999_999] {
        let (v, g) = nll([0.0, 0.0, 1.0, 1.0, rho], [0.0, 0.0]);
        assert!(
            v.is_finite() && g.iter().all(|x| x.is_finite()),
            "rho {rho}"
        );
        // f32 1 - 1e-6 rounds to 0.99999899..., within 1e-3 of the clamp's log term.
        assert!(
            (v as f64 - at_clamp).abs() < 0.05,
            "rho {rho}: {v} vs {at_clamp}"
        );
    }
    // A target along the correlation direction (dx = dy = 1, rho -> 1): z = 2 - 2 rho
    // vanishes as fast as q, so z / 2q -> 1/(1 + rho) = 1/2: finite, no cancellation blow-up.
    // nll = ln(2 pi) + 0.5 ln q + (2 - 2 rho) / (2 q).
    let rho = 0.9999_f64;
    let q = (1.0 - rho) * (1.0 + rho);
    let expected = LN_2PI + 0.5 * q.ln() + (2.0 - 2.0 * rho) / (2.0 * q);
    let (v, _) = nll([0.0, 0.0, 1.0, 1.0, rho as f32], [1.0, 1.0]);
    assert!((v as f64 - expected).abs() < 1e-3, "{v} vs {expected}");
}

#[test]
fn nan_parameters_are_not_hidden_by_the_guards() {
    let (v, _) = nll([0.0, 0.0, f32::NAN, 1.0, 0.0], [0.0, 0.0]);
    assert!(v.is_nan());
}

#[test]
fn softmax_and_log_softmax_of_logits_near_1e4_are_exact() {
    // [1e4, 1e4 + 1, 1e4 + 2] is [0, 1, 2] shifted: softmax [0.0900306, 0.2447285, 0.6652410]
    // and log-softmax [-2.4076059, -1.4076059, -0.4076059] (ln of those).
    let x = Tensor::new(vec![1e4, 1e4 + 1.0, 1e4 + 2.0], &[1, 3]);
    let p = x.softmax().to_vec();
    let expected = [0.090_030_57, 0.244_728_47, 0.665_240_96];
    assert_eq!(p.len(), expected.len());
    for (a, b) in p.iter().zip(expected) {
        assert!((a - b).abs() < 1e-6, "{p:?}");
    }
    let lp = x.log_softmax().to_vec();
    assert_eq!(lp.len(), 3);
    for (a, b) in lp.iter().zip([-2.407_606, -1.407_606, -0.407_606]) {
        assert!((a - b).abs() < 1e-5, "{lp:?}");
    }
    // Far apart: [1e4, -1e4] is a one-hot softmax and log-softmax [0, -2e4], not NaN.
    let x = Tensor::new(vec![1e4, -1e4], &[1, 2]);
    assert_eq!(x.softmax().to_vec(), vec![1.0, 0.0]);
    assert_eq!(x.log_softmax().to_vec(), vec![0.0, -2e4]);
}

#[test]
fn cross_entropy_of_logits_near_1e4_has_finite_values_and_gradients() {
    // Target class 0 with logits [1e4, 1e4 + 2, 1e4]: loss = -log softmax_0
    // = ln(1 + e^2 + 1) = ln(9.389056) = 2.239513; gradient softmax - onehot =
    // [0.106507 - 1, 0.786986, 0.106507].
    let x = Tensor::param(vec![1e4, 1e4 + 2.0, 1e4], &[1, 3]);
    let loss = x.cross_entropy(&[0], None, Reduction::Mean);
    assert!(
        (loss.to_vec()[0] - 2.239_513).abs() < 1e-4,
        "{:?}",
        loss.to_vec()
    );
    let grads = loss.backward();
    let g = grads.get(&x).unwrap().to_vec();
    // The backward pass exponentiates `x - lse` with `lse` stored in f32, so near 1e4 it
    // carries half an ulp of the logits (5e-4) into the exponent: 1e-3 relative at most.
    assert_eq!(g.len(), 3);
    for (a, b) in g.iter().zip([0.106_507 - 1.0, 0.786_986, 0.106_507]) {
        assert!((a - b).abs() < 1e-3, "{g:?}");
    }
    // The wrong class by 2e4: loss 2e4, gradient [-1, 1], no overflow to inf or NaN.
    let x = Tensor::param(vec![-1e4, 1e4], &[1, 2]);
    let loss = x.cross_entropy(&[0], None, Reduction::Mean);
    assert_eq!(loss.to_vec(), vec![2e4]);
    let grads = loss.backward();
    assert_eq!(grads.get(&x).unwrap().to_vec(), vec![-1.0, 1.0]);
}
