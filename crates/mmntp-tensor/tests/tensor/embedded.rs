//! `Tensor::embedded_projection` against the composed `linear -> add -> dropout -> linear`,
//! an f64 reference with a derived rounding bound, and central differences.

use crate::common;

use common::check_grad;
use mmntp_tensor::{no_grad, EmbeddedProjection, Tensor};
use proptest::prelude::*;

/// One problem: features `u [b, t, k]`, embedding `[d, k]`, `[d]`, positions `[t + 1, d]`
/// (one spare row: the op must use only the first `t`), projection `[n, d]`, `[n]`.
#[derive(Clone, Debug)]
struct Case {
    b: usize,
    t: usize,
    k: usize,
    d: usize,
    n: usize,
    dropout: Option<(f32, u64)>,
    /// Which of `w_emb, b_emb, w, b` are parameters.
    trainable: [bool; 4],
    seed: u64,
}

impl Case {
    fn u(&self) -> Tensor {
        Tensor::rand_uniform(&[self.b, self.t, self.k], -1.0, 1.0, self.seed)
    }
    fn positions(&self) -> Tensor {
        Tensor::rand_uniform(&[self.t + 1, self.d], -1.0, 1.0, self.seed ^ 1)
    }
    /// `w_emb, b_emb, w, b`.
    fn weights(&self) -> [Tensor; 4] {
        let shapes = [
            vec![self.d, self.k],
            vec![self.d],
            vec![self.n, self.d],
            vec![self.n],
        ];
        let mut i = 0;
        shapes.map(|s| {
            let t = Tensor::rand_uniform(&s, -1.0, 1.0, self.seed ^ (10 + i as u64));
            i += 1;
            if self.trainable[i - 1] {
                t.to_param()
            } else {
                t
            }
        })
    }
    fn output_weights(&self) -> Tensor {
        Tensor::rand_uniform(&[self.b, self.t, self.n], -1.0, 1.0, self.seed ^ 99)
    }
    fn tokens(&self) -> usize {
        self.b * self.t
    }
}

/// The op under test or its composition from primitives.
type Projection = fn(&Tensor, &Tensor, &[Tensor], Option<(f32, u64)>) -> Tensor;

fn folded(u: &Tensor, pe: &Tensor, w: &[Tensor], dropout: Option<(f32, u64)>) -> Tensor {
    u.embedded_projection(&EmbeddedProjection {
        embedding_weight: &w[0],
        embedding_bias: &w[1],
        positions: pe,
        dropout,
        weight: &w[2],
        bias: &w[3],
    })
}

fn composed(u: &Tensor, pe: &Tensor, w: &[Tensor], dropout: Option<(f32, u64)>) -> Tensor {
    let z = u.linear(&w[0], &w[1]).add(&pe.narrow(0, 0, u.dim(1)));
    let x = match dropout {
        Some((p, seed)) => z.dropout(p, seed),
        None => z,
    };
    x.linear(&w[2], &w[3])
}

/// Forward values and the gradients of `L = sum r * y` for `w_emb, b_emb, w, b`, in f64.
///
/// With `abs` every input is replaced by its absolute value and every entry is kept (scaled):
/// the result bounds the magnitude of every product either implementation sums (the fold's
/// `A u_t` includes the dropped entries before subtracting them), so it scales the rounding
/// bound of [`tolerance`].
fn reference(case: &Case, mask: &[f32], r: &[f32], abs: bool) -> [Vec<f64>; 5] {
    let (u, pe, w) = (case.u(), case.positions(), case.weights());
    let f = |x: f32| if abs { (x as f64).abs() } else { x as f64 };
    let (u, pe) = (u.data(), pe.data());
    let (we, be, wp, bp) = (w[0].data(), w[1].data(), w[2].data(), w[3].data());
    let Case { t, k, d, n, .. } = *case;
    let scale = case.dropout.map_or(1.0, |(p, _)| 1.0 / (1.0 - p as f64));
    let keep = |i: usize, j: usize| if abs { scale } else { mask[i * d + j] as f64 };
    let mut y = vec![0.0; case.tokens() * n];
    let (mut dwe, mut dbe) = (vec![0.0; d * k], vec![0.0; d]);
    let (mut dw, mut db) = (vec![0.0; n * d], vec![0.0; n]);
    for tok in 0..case.tokens() {
        let pos = tok % t;
        let x: Vec<f64> = (0..d)
            .map(|j| {
                let z: f64 = (0..k)
                    .map(|l| f(u[tok * k + l]) * f(we[j * k + l]))
                    .sum::<f64>()
                    + f(be[j])
                    + f(pe[pos * d + j]);
                keep(tok, j) * z
            })
            .collect();
        for i in 0..n {
            let ri = f(r[tok * n + i]);
            y[tok * n + i] = (0..d).map(|j| f(wp[i * d + j]) * x[j]).sum::<f64>() + f(bp[i]);
            db[i] += ri;
            for j in 0..d {
                dw[i * d + j] += ri * x[j];
            }
        }
        for j in 0..d {
            let dz = keep(tok, j)
                * (0..n)
                    .map(|i| f(wp[i * d + j]) * f(r[tok * n + i]))
                    .sum::<f64>();
            dbe[j] += dz;
            for l in 0..k {
                dwe[j * k + l] += dz * f(u[tok * k + l]);
            }
        }
    }
    [y, dwe, dbe, dw, db]
}

/// Rounding allowance per unit of magnitude. Every value either implementation produces is a
/// sum of products computed through chains of f32 roundings; the longest chain (the fold's
/// `dW_emb`: `U^T dy` over the tokens, `W^T` of that over `n`, then one dot of length `n`
/// per dropped entry summed over up to all tokens, then `k` more terms; the forward's
/// `[A; P]` over `d`, then `k` features and up to `d` dropped entries) has fewer than
/// `2 (tokens + n + d + k + t) + 16` roundings. Each rounding perturbs a partial sum by at
/// most `eps/2` of a quantity bounded by the magnitude, so `|computed - exact|` is at most
/// that many `eps` times the magnitude (the standard `gamma_m` bound, with margin).
fn tolerance(case: &Case) -> f64 {
    let chain = 2 * (case.tokens() + case.n + case.d + case.k + case.t) + 16;
    chain as f64 * f32::EPSILON as f64
}

/// Runs `f` on fresh inputs and returns the output and the gradients of `w_emb, b_emb, w, b`
/// (`None` for constants) for the output weights `r`.
fn run(case: &Case, f: Projection) -> (Vec<f32>, [Option<Vec<f32>>; 4]) {
    let w = case.weights();
    let y = f(&case.u(), &case.positions(), &w, case.dropout);
    let grads = y.backward_with(&case.output_weights());
    let g = [0, 1, 2, 3].map(|i| grads.get(&w[i]).map(|g| g.to_vec()));
    (y.to_vec(), g)
}

fn check_case(case: &Case) -> Result<(), TestCaseError> {
    let mask = match case.dropout {
        Some((p, seed)) => Tensor::ones(&[case.b, case.t, case.d])
            .dropout(p, seed)
            .to_vec(),
        None => vec![1.0; case.tokens() * case.d],
    };
    let r = case.output_weights().to_vec();
    let exact = reference(case, &mask, &r, false);
    let magnitude = reference(case, &mask, &r, true);
    let gamma = tolerance(case);
    let names = ["y", "w_emb", "b_emb", "w", "b"];
    for (label, f) in [("folded", folded as Projection), ("composed", composed)] {
        let (y, grads) = run(case, f);
        for (q, value) in std::iter::once(Some(y)).chain(grads).enumerate() {
            let Some(value) = value else {
                prop_assert!(
                    !case.trainable[q - 1],
                    "{label}: no gradient for {}",
                    names[q]
                );
                continue;
            };
            prop_assert!(
                q == 0 || case.trainable[q - 1],
                "{label}: gradient for a constant"
            );
            prop_assert_eq!(value.len(), exact[q].len());
            for (e, &v) in value.iter().enumerate() {
                let err = (v as f64 - exact[q][e]).abs();
                prop_assert!(
                    err <= gamma * magnitude[q][e],
                    "{label} {}[{e}]: {v} vs exact {} (allowed {})",
                    names[q],
                    exact[q][e],
                    gamma * magnitude[q][e]
                );
            }
        }
    }
    Ok(())
}

fn case_strategy() -> impl Strategy<Value = Case> {
    (
        (1usize..3, 1usize..5, 1usize..4, 1usize..7, 1usize..12),
        (any::<bool>(), 0.05f32..0.7, any::<u64>()),
        prop::array::uniform4(any::<bool>()),
        any::<u64>(),
    )
        .prop_map(
            |((b, t, k, d, n), (drop, p, dseed), trainable, seed)| Case {
                b,
                t,
                k,
                d,
                n,
                dropout: drop.then_some((p, dseed)),
                trainable,
                seed,
            },
        )
}

proptest! {
    #![proptest_config(common::proptest_config())]

    /// Values and every gradient of the fold and of the composed ops agree with the exact
    /// (f64) result to the rounding bound, for any subset of trainable tensors.
    #[test]
    fn fold_matches_the_composed_ops_and_the_exact_values(case in case_strategy()) {
        check_case(&case)?;
    }

    #[test]
    fn gradients_match_central_differences(
        b in 1usize..3, t in 1usize..4, k in 1usize..3, d in 1usize..4, n in 1usize..5,
        drop in any::<bool>(), p in 0.1f32..0.6, seed in any::<u64>(),
    ) {
        let case = Case { b, t, k, d, n, dropout: drop.then_some((p, seed)), trainable: [true; 4], seed };
        let inputs: Vec<_> = case.weights().iter().map(|w| (w.to_vec(), w.shape().to_vec())).collect();
        let (u, pe) = (case.u(), case.positions());
        check_grad(&inputs, |w| folded(&u, &pe, w, case.dropout))?;
    }
}

/// Wide enough for the 64- and 8-column blocks and a ragged tail of the dropped-entry
/// kernels, with about 50 dropped entries.
#[test]
fn wide_projection_uses_every_block_width() {
    let case = Case {
        b: 2,
        t: 5,
        k: 3,
        d: 40,
        n: 2 * 64 + 8 + 3,
        dropout: Some((0.15, 77)),
        trainable: [true; 4],
        seed: 5,
    };
    check_case(&case).unwrap();
    let no_bias_grad = Case {
        trainable: [true, false, false, true],
        ..case
    };
    check_case(&no_bias_grad).unwrap();
}

/// The dropped-feature kernels (`simd/dropped.rs`) on every instruction set this CPU has:
/// each meets the f64 reference, and they agree bit for bit (their sums are fixed-width
/// arrays, not vector lanes). `sequential` keeps every op on this thread, where the level is
/// forced.
#[test]
fn every_instruction_set_meets_the_reference_and_agrees() {
    use mmntp_tensor::simd::{supported_levels, with_level};
    let case = Case {
        b: 2,
        t: 5,
        k: 3,
        d: 17,
        n: 64 + 33,
        dropout: Some((0.2, 78)),
        trainable: [true; 4],
        seed: 6,
    };
    let runs: Vec<_> = supported_levels()
        .into_iter()
        .map(|level| {
            with_level(level, || {
                mmntp_tensor::sequential(|| {
                    check_case(&case).unwrap();
                    run(&case, folded)
                })
            })
        })
        .collect();
    for r in &runs[1..] {
        assert_eq!(r, &runs[0]);
    }
}

#[test]
fn zero_dropout_is_no_dropout() {
    let case = Case {
        b: 2,
        t: 3,
        k: 2,
        d: 5,
        n: 7,
        dropout: None,
        trainable: [true; 4],
        seed: 8,
    };
    let (y, g) = run(&case, folded);
    let (y0, g0) = run(
        &Case {
            dropout: Some((0.0, 3)),
            ..case.clone()
        },
        folded,
    );
    assert_eq!(y, y0);
    assert_eq!(g, g0);
}

#[test]
#[should_panic(expected = "require a gradient")]
fn features_that_need_a_gradient_are_refused() {
    let w = [
        Tensor::ones(&[4, 2]),
        Tensor::ones(&[4]),
        Tensor::ones(&[3, 4]),
        Tensor::ones(&[3]),
    ];
    let u = Tensor::param(vec![0.5; 6], &[1, 3, 2]);
    folded(&u, &Tensor::zeros(&[3, 4]), &w, None);
}

#[test]
fn features_with_a_gradient_are_fine_without_recording() {
    let w = [
        Tensor::ones(&[4, 2]),
        Tensor::ones(&[4]),
        Tensor::ones(&[3, 4]),
        Tensor::ones(&[3]),
    ];
    let u = Tensor::param(vec![0.5; 6], &[1, 3, 2]);
    let pe = Tensor::zeros(&[3, 4]);
    let y = no_grad(|| folded(&u, &pe, &w, None));
    // z = 0.5 + 0.5 + 1 = 2 in each of 4 entries; y = 4 * 2 + 1 = 9 for each output.
    assert_eq!(y.to_vec(), vec![9.0; 9]);
}

#[test]
#[should_panic(expected = "do not cover 4 positions")]
fn positions_must_cover_every_token() {
    let w = [
        Tensor::ones(&[4, 2]),
        Tensor::ones(&[4]),
        Tensor::ones(&[3, 4]),
        Tensor::ones(&[3]),
    ];
    folded(&Tensor::ones(&[1, 4, 2]), &Tensor::zeros(&[3, 4]), &w, None);
}
