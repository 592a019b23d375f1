//! Properties that must hold for any input.

use mmntp_metrics::*;
use proptest::prelude::*;

const STEPS: usize = 10;

fn config() -> EvalConfig {
    EvalConfig {
        time: TimeGrid {
            step_s: 0.5,
            steps: STEPS,
        },
        horizons_s: vec![1.0, 2.5, 5.0],
        ..EvalConfig::default()
    }
}

fn positions() -> impl Strategy<Value = Vec<Position>> {
    prop::collection::vec((-10.0..10.0f64, -50.0..50.0f64), STEPS)
        .prop_map(|v| v.into_iter().map(|(a, b)| Position::new(a, b)).collect())
}

/// 1 to 4 samples of 1 to 5 modes each (the same N for all), random probabilities.
fn test_set() -> impl Strategy<Value = (Vec<Prediction>, Vec<GroundTruth>)> {
    (1usize..=5, 1usize..=4).prop_flat_map(|(n_modes, n_samples)| {
        let sample = (
            prop::collection::vec((0.01..1.0f64, positions()), n_modes),
            positions(),
        );
        prop::collection::vec(sample, n_samples).prop_map(|samples| {
            let mut preds = Vec::new();
            let mut truths = Vec::new();
            for (modes, truth) in samples {
                let total: f64 = modes.iter().map(|(w, _)| w).sum();
                preds.push(Prediction::new(
                    modes
                        .into_iter()
                        .map(|(w, ps)| Mode::from_positions(w / total, ps))
                        .collect(),
                ));
                truths.push(GroundTruth::new(truth));
            }
            (preds, truths)
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn min_rmse_never_increases_with_k((preds, truths) in test_set()) {
        let e = evaluate("m", &preds, &truths, &config()).unwrap();
        for convention in Convention::ALL {
            for k in 2..=e.n_modes {
                let (fewer, more) = (e.min_rmse(convention, k - 1).unwrap(), e.min_rmse(convention, k).unwrap());
                prop_assert_eq!(fewer.len(), more.len());
                for (a, b) in fewer.iter().zip(more) {
                    prop_assert!(b <= a, "{convention:?} K={k}: {b} > {a}");
                }
            }
        }
        for k in 2..=e.n_modes {
            prop_assert_eq!(e.displacement.min_fde[k - 2].len(), e.displacement.min_fde[k - 1].len());
            prop_assert_eq!(e.displacement.min_ade[k - 2].len(), e.displacement.min_ade[k - 1].len());
            for (a, b) in e.displacement.min_fde[k - 2].iter().zip(&e.displacement.min_fde[k - 1]) {
                prop_assert!(b <= a);
            }
            for (a, b) in e.displacement.min_ade[k - 2].iter().zip(&e.displacement.min_ade[k - 1]) {
                prop_assert!(b <= a);
            }
        }
    }

    #[test]
    fn k_equal_one_is_the_rmse_of_the_most_probable_mode((preds, truths) in test_set()) {
        let e = evaluate("m", &preds, &truths, &config()).unwrap();
        // Direct computation for the last horizon (all STEPS steps), cumulative.
        let mut sse = 0.0;
        prop_assert_eq!(preds.len(), truths.len());
        for (p, t) in preds.iter().zip(&truths) {
            let best = &p.modes[p.modes_by_probability()[0]];
            prop_assert_eq!((best.positions.len(), t.positions.len()), (STEPS, STEPS));
            sse += best.positions.iter().zip(&t.positions).map(|(a, b)| a.distance_sq(*b)).sum::<f64>();
        }
        let expected = (sse / (preds.len() * STEPS) as f64).sqrt();
        let got = e.min_rmse(Convention::Cumulative, 1).unwrap()[2];
        prop_assert!((got - expected).abs() <= 1e-9 * (1.0 + expected));
    }

    #[test]
    fn a_perfect_narrow_gaussian_has_a_very_negative_mean_nll(
        truth in positions(),
        sigma in 1e-4..1e-2f64,
        rho in -0.9..0.9f64,
    ) {
        let steps: Vec<_> = truth
            .iter()
            .map(|&mean| StepGaussian { mean, covariance: Covariance::new(sigma, sigma, rho) })
            .collect();
        let pred = Prediction::new(vec![Mode::from_position_gaussians(1.0, &steps)]);
        let e = evaluate("m", &[pred], &[GroundTruth::new(truth)], &config()).unwrap();
        // At the mean: nll = ln(2 pi sigma^2 sqrt(1 - rho^2)) <= ln(2 pi 1e-4) = -7.37.
        let expected = (2.0 * std::f64::consts::PI * sigma * sigma * (1.0 - rho * rho).sqrt()).ln();
        for v in e.mean_nll.unwrap() {
            prop_assert!(v < -7.0);
            prop_assert!((v - expected).abs() < 1e-9);
        }
    }

    #[test]
    fn cv_scores_zero_on_constant_velocity_truth(
        v_lat in -3.0..3.0f64,
        v_long in 0.0..45.0f64,
        step_s in prop::sample::select(vec![0.1, 0.2, 0.5]),
    ) {
        let time = TimeGrid { step_s, steps: 25 };
        let truth: Vec<_> = (1..=25).map(|n| Position::new(v_lat * step_s * n as f64, v_long * step_s * n as f64)).collect();
        // The CV input is the last observed displacement, as a tracker would give it.
        let cv = constant_velocity_from_displacement(Position::new(v_lat * step_s, v_long * step_s), step_s, &time);
        let config = EvalConfig {
            time,
            horizons_s: vec![step_s, 10.0 * step_s, 25.0 * step_s],
            ..EvalConfig::default()
        };
        let e = evaluate("CV", &[cv], &[GroundTruth::new(truth)], &config).unwrap();
        for convention in Convention::ALL {
            for v in e.min_rmse(convention, 1).unwrap() {
                prop_assert!(v.abs() < 1e-9, "{v}");
            }
        }
        prop_assert!(e.displacement.miss_rate[0].iter().all(|&m| m == 0.0));
    }

    #[test]
    fn results_are_independent_of_mode_order((preds, truths) in test_set()) {
        // Reversing the modes changes nothing when probabilities are distinct (ties are
        // broken by index, so only then does order matter).
        let distinct = preds.iter().all(|p| {
            let mut ps: Vec<f64> = p.modes.iter().map(|m| m.probability).collect();
            ps.sort_by(f64::total_cmp);
            ps.windows(2).all(|w| w[0] != w[1])
        });
        prop_assume!(distinct);
        let reversed: Vec<_> = preds
            .iter()
            .map(|p| Prediction::new(p.modes.iter().rev().cloned().collect()))
            .collect();
        let a = evaluate("m", &preds, &truths, &config()).unwrap();
        let b = evaluate("m", &reversed, &truths, &config()).unwrap();
        prop_assert_eq!(a.displacement, b.displacement);
        prop_assert_eq!(a.div, b.div);
    }
}

#[test]
fn parallel_and_sequential_sums_agree_exactly() {
    // More samples than one chunk, so the rayon split matters; the result must not depend on
    // the thread count.
    let time = TimeGrid {
        step_s: 0.5,
        steps: STEPS,
    };
    let mut preds = Vec::new();
    let mut truths = Vec::new();
    for s in 0..1000 {
        let f = s as f64;
        let truth: Vec<_> = (1..=STEPS)
            .map(|n| Position::new((f * 0.37).sin(), n as f64 * (10.0 + f % 7.0)))
            .collect();
        let modes = (0..3)
            .map(|m| {
                let ps = truth
                    .iter()
                    .map(|p| {
                        Position::new(p.lat + m as f64 * 0.3, p.long * (1.0 + 0.01 * m as f64))
                    })
                    .collect();
                Mode::from_positions([0.5, 0.3, 0.2][m], ps)
            })
            .collect();
        preds.push(Prediction::new(modes));
        truths.push(GroundTruth::new(truth));
    }
    let config = EvalConfig {
        time,
        horizons_s: vec![1.0, 5.0],
        ..EvalConfig::default()
    };
    // An explicit 4-thread pool, so the split happens on a 1- or 2-core machine too.
    let parallel = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap()
        .install(|| evaluate("m", &preds, &truths, &config).unwrap());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let sequential = pool.install(|| evaluate("m", &preds, &truths, &config).unwrap());
    assert_eq!(parallel, sequential);
}
