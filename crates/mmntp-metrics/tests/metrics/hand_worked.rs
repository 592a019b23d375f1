//! Every metric on a case small enough to work by hand; the derivation sits next to each
//! expected number.

use approx::assert_abs_diff_eq;
use mmntp_metrics::*;

const EPS: f64 = 1e-12;

/// A 1 s step grid with `steps` steps and horizons 1..=steps s, so step t is horizon t+1.
fn config(steps: usize) -> EvalConfig {
    EvalConfig {
        time: TimeGrid { step_s: 1.0, steps },
        horizons_s: (1..=steps).map(|h| h as f64).collect(),
        ..EvalConfig::default()
    }
}

fn p(lat: f64, long: f64) -> Position {
    Position::new(lat, long)
}

fn mode(probability: f64, positions: &[(f64, f64)]) -> Mode {
    Mode::from_positions(
        probability,
        positions.iter().map(|&(a, b)| p(a, b)).collect(),
    )
}

/// Two samples, two modes, two 1 s steps; both truths are (0, 10), (0, 20).
///
/// Sample A: mode a (p 0.3) at (0, 10), (0, 24): squared errors [0, 16], distances [0, 4];
///           mode b (p 0.7) at (1, 10), (1, 20): squared errors [1, 1],  distances [1, 1].
///           Ranked by probability: b, then a.
/// Sample B: mode a (p 0.6) at (0, 12), (0, 20): squared errors [4, 0], distances [2, 0];
///           mode b (p 0.4) at (0, 10), (0, 23): squared errors [0, 9], distances [0, 3].
///           Ranked: a, then b.
fn two_by_two() -> (Vec<Prediction>, Vec<GroundTruth>) {
    let truth = GroundTruth::new(vec![p(0.0, 10.0), p(0.0, 20.0)]);
    let a = Prediction::new(vec![
        mode(0.3, &[(0.0, 10.0), (0.0, 24.0)]),
        mode(0.7, &[(1.0, 10.0), (1.0, 20.0)]),
    ]);
    let b = Prediction::new(vec![
        mode(0.6, &[(0.0, 12.0), (0.0, 20.0)]),
        mode(0.4, &[(0.0, 10.0), (0.0, 23.0)]),
    ]);
    (vec![a, b], vec![truth.clone(), truth])
}

#[test]
fn modes_are_ranked_by_probability_with_ties_by_index() {
    let pred = Prediction::new(vec![
        mode(0.2, &[(0.0, 0.0)]),
        mode(0.4, &[(0.0, 0.0)]),
        mode(0.2, &[(0.0, 0.0)]),
        mode(0.2, &[(0.0, 0.0)]),
    ]);
    assert_eq!(pred.modes_by_probability(), vec![1, 0, 2, 3]);
}

#[test]
fn min_rmse_k1_uses_the_most_probable_mode_only() {
    let (preds, truths) = two_by_two();
    let e = evaluate("m", &preds, &truths, &config(2)).unwrap();
    // K = 1 is mode b in A, mode a in B.
    // Cumulative, 1 s: sqrt((1 + 4) / (2 samples * 1 step)) = sqrt(2.5)
    //             2 s: sqrt(((1+1) + (4+0)) / (2 * 2))     = sqrt(1.5)
    let cum = e.min_rmse(Convention::Cumulative, 1).unwrap();
    assert_abs_diff_eq!(cum[0], 2.5f64.sqrt(), epsilon = EPS);
    assert_abs_diff_eq!(cum[1], 1.5f64.sqrt(), epsilon = EPS);
    // At horizon, 1 s: sqrt((1 + 4) / 2) = sqrt(2.5); 2 s: sqrt((1 + 0) / 2) = sqrt(0.5).
    let at = e.min_rmse(Convention::AtHorizon, 1).unwrap();
    assert_abs_diff_eq!(at[0], 2.5f64.sqrt(), epsilon = EPS);
    assert_abs_diff_eq!(at[1], 0.5f64.sqrt(), epsilon = EPS);
}

#[test]
fn min_rmse_k2_picks_the_best_mode_per_horizon() {
    let (preds, truths) = two_by_two();
    let e = evaluate("m", &preds, &truths, &config(2)).unwrap();
    // Cumulative, 1 s: A min(b 1, a 0) = 0 (a); B min(a 4, b 0) = 0 (b) -> 0.
    //             2 s: A min(b 1+1, a 0+16) = 2 (b); B min(a 4+0, b 0+9) = 4 (a)
    //                  -> sqrt((2 + 4) / 4) = sqrt(1.5): the best mode switches with the horizon.
    let cum = e.min_rmse(Convention::Cumulative, 2).unwrap();
    assert_abs_diff_eq!(cum[0], 0.0, epsilon = EPS);
    assert_abs_diff_eq!(cum[1], 1.5f64.sqrt(), epsilon = EPS);
    // At horizon, 2 s: A min(b 1, a 16) = 1; B min(a 0, b 9) = 0 -> sqrt(1 / 2).
    // Same modes as the cumulative choice, but a different number: point vs pooled error.
    let at = e.min_rmse(Convention::AtHorizon, 2).unwrap();
    assert_abs_diff_eq!(at[0], 0.0, epsilon = EPS);
    assert_abs_diff_eq!(at[1], 0.5f64.sqrt(), epsilon = EPS);
}

#[test]
fn whole_trajectory_choice_reuses_one_mode_for_every_horizon() {
    let (preds, truths) = two_by_two();
    let cfg = EvalConfig {
        mode_choice: ModeChoice::WholeTrajectory,
        ..config(2)
    };
    let e = evaluate("m", &preds, &truths, &cfg).unwrap();
    // K = 2, total squared error over both steps: A b 2 < a 16 -> b; B a 4 < b 9 -> a.
    // Cumulative 1 s then uses b in A (1) and a in B (4): sqrt(5 / 2), not the per-horizon 0.
    let cum = e.min_rmse(Convention::Cumulative, 2).unwrap();
    assert_abs_diff_eq!(cum[0], 2.5f64.sqrt(), epsilon = EPS);
    assert_abs_diff_eq!(cum[1], 1.5f64.sqrt(), epsilon = EPS);
}

#[test]
fn min_ade_min_fde_and_miss_rate() {
    let (preds, truths) = two_by_two();
    let cfg = EvalConfig {
        miss_threshold_m: 1.0,
        ..config(2)
    };
    let e = evaluate("m", &preds, &truths, &cfg).unwrap();
    let d = &e.displacement;
    // K = 1: ADE 1 s: A b 1, B a 2 -> 1.5; 2 s: A b (1+1)/2 = 1, B a (2+0)/2 = 1 -> 1.
    assert_abs_diff_eq!(d.min_ade[0][0], 1.5, epsilon = EPS);
    assert_abs_diff_eq!(d.min_ade[0][1], 1.0, epsilon = EPS);
    // K = 2: ADE 1 s: A min(1, 0), B min(2, 0) -> 0; 2 s: A min(b 1, a 2) = 1,
    //        B min(a 1, b 1.5) = 1 -> 1.
    assert_abs_diff_eq!(d.min_ade[1][0], 0.0, epsilon = EPS);
    assert_abs_diff_eq!(d.min_ade[1][1], 1.0, epsilon = EPS);
    // K = 1: FDE 2 s: A b 1, B a 0 -> 0.5. K = 2: A min(1, 4) = 1, B min(0, 3) = 0 -> 0.5.
    assert_abs_diff_eq!(d.min_fde[0][1], 0.5, epsilon = EPS);
    assert_abs_diff_eq!(d.min_fde[1][1], 0.5, epsilon = EPS);
    // Miss (FDE > 1 m, strictly), K = 1, 1 s: A FDE exactly 1 is not a miss, B 2 is -> 0.5.
    assert_abs_diff_eq!(d.miss_rate[0][0], 0.5, epsilon = EPS);
    // K = 2, 1 s: both 0 -> no misses.
    assert_abs_diff_eq!(d.miss_rate[1][0], 0.0, epsilon = EPS);
}

#[test]
fn div_with_overlapping_and_separate_modes() {
    let cfg = config(1);
    // Sample 1, ranked m0 (0.5), m1 (0.3), m2 (0.2) at (0, 0), (1.5, 4.9), (0, 5):
    //   m0-m1: |1.5| < 2 and |4.9| < 5 -> overlap; m0-m2: |5| is not < 5 -> apart;
    //   m1-m2: |1.5| < 2 and |0.1| < 5 -> overlap.
    //   div_2 = 1 - 2/2 = 0;  div_3 = 1 - (2 * 2 unordered) / 6 = 1/3.
    let s1 = Prediction::new(vec![
        mode(0.5, &[(0.0, 0.0)]),
        mode(0.3, &[(1.5, 4.9)]),
        mode(0.2, &[(0.0, 5.0)]),
    ]);
    // Sample 2, lanes apart: (0, 0), (3.5, 0), (-3.5, 0): no overlaps, div_2 = div_3 = 1.
    let s2 = Prediction::new(vec![
        mode(0.2, &[(0.0, 0.0)]),
        mode(0.5, &[(3.5, 0.0)]),
        mode(0.3, &[(-3.5, 0.0)]),
    ]);
    let truth = GroundTruth::new(vec![p(0.0, 0.0)]);
    let e = evaluate("m", &[s1.clone(), s2], &[truth.clone(), truth], &cfg).unwrap();
    // Means over the two samples: div_2 = (0 + 1) / 2, div_3 = (1/3 + 1) / 2 = 2/3.
    assert_abs_diff_eq!(e.div_k(2).unwrap()[0], 0.5, epsilon = EPS);
    assert_abs_diff_eq!(e.div_k(3).unwrap()[0], 2.0 / 3.0, epsilon = EPS);
    assert!(e.div_k(1).is_none());
    // The per-sample helper agrees.
    let th = OverlapThresholds::default();
    assert_abs_diff_eq!(
        sample::diversity(&s1, 3, 0, &th).unwrap(),
        1.0 / 3.0,
        epsilon = EPS
    );
}

#[test]
fn collision_exactly_at_a_box_edge_does_not_count() {
    // TV 4 m x 2 m; SV 6 m x 2 m centred at (0, 10). Boxes overlap iff
    // |d_long| < (4 + 6) / 2 = 5 and |d_lat| < (2 + 2) / 2 = 2.
    let tv = VehicleSize::new(4.0, 2.0);
    let sv = VehicleBox::new(p(0.0, 10.0), VehicleSize::new(6.0, 2.0));
    // Sample 1: SV at both steps.
    //   mode A: (0, 5) -> |d_long| = 5 exactly: touching, no collision; step 2 (0, 0) far.
    //   mode B: (0, 5.5) -> |d_long| = 4.5 < 5: collision at step 1.
    let s1 = Prediction::new(vec![
        mode(0.5, &[(0.0, 5.0), (0.0, 0.0)]),
        mode(0.5, &[(0.0, 5.5), (0.0, 0.0)]),
    ]);
    let t1 = GroundTruth::new(vec![p(0.0, 0.0), p(0.0, 0.0)])
        .with_surrounding(tv, vec![vec![sv], vec![sv]]);
    // Sample 2: SV absent at step 1, present at step 2.
    //   mode C: step 1 (0, 10) where the SV is absent -> nothing; step 2 (2, 10):
    //           |d_lat| = 2 exactly: touching, no collision.
    //   mode D: step 2 (1, 12): |d_lat| 1 < 2, |d_long| 2 < 5 -> collision at step 2.
    let s2 = Prediction::new(vec![
        mode(0.5, &[(0.0, 10.0), (2.0, 10.0)]),
        mode(0.5, &[(0.0, 0.0), (1.0, 12.0)]),
    ]);
    let t2 = GroundTruth::new(vec![p(0.0, 0.0), p(0.0, 0.0)])
        .with_surrounding(tv, vec![vec![], vec![sv]]);
    assert_eq!(sample::first_collision_step(&s1.modes[0], &t1), None);
    assert_eq!(sample::first_collision_step(&s1.modes[1], &t1), Some(0));
    assert_eq!(sample::first_collision_step(&s2.modes[0], &t2), None);
    assert_eq!(sample::first_collision_step(&s2.modes[1], &t2), Some(1));
    let e = evaluate("m", &[s1, s2], &[t1, t2], &config(2)).unwrap();
    // Up to 1 s: only B of 4 modes -> 0.25; up to 2 s: B and D -> 0.5.
    assert_eq!(e.collision_rate.unwrap(), vec![0.25, 0.5]);
    assert!(e.offroad_rate.is_none());
}

#[test]
fn offroad_when_the_centre_leaves_the_outermost_markings() {
    let road = RoadBounds::Constant(LateralBounds::new(-2.0, 6.0));
    // Mode on the left marking exactly (lat 6) stays on the road; 6.5 at step 2 leaves it.
    let pred = Prediction::new(vec![
        mode(0.5, &[(6.0, 1.0), (6.0, 2.0)]),
        mode(0.5, &[(5.0, 1.0), (6.5, 2.0)]),
    ]);
    let truth = GroundTruth::new(vec![p(0.0, 1.0), p(0.0, 2.0)]).with_road(road);
    assert_eq!(
        sample::first_offroad_step(&pred.modes[0], truth.road.as_ref().unwrap()),
        None
    );
    assert_eq!(
        sample::first_offroad_step(&pred.modes[1], truth.road.as_ref().unwrap()),
        Some(1)
    );
    // Per-step bounds: the road narrows to [-2, 5.5] at step 1, so mode 0 (lat 6) is off there.
    let narrowing = RoadBounds::PerStep(vec![
        LateralBounds::new(-2.0, 5.5),
        LateralBounds::new(-2.0, 6.0),
    ]);
    let truth2 = GroundTruth::new(vec![p(0.0, 1.0), p(0.0, 2.0)]).with_road(narrowing);
    let e = evaluate("m", &[pred.clone(), pred], &[truth, truth2], &config(2)).unwrap();
    // Up to 1 s: sample 2 mode 0 only -> 1 of 4; up to 2 s: + mode 1 in both samples -> 3 of 4.
    assert_eq!(e.offroad_rate.unwrap(), vec![0.25, 0.75]);
}

#[test]
fn mean_nll_closed_form_one_mode_one_step() {
    // sigma_lat 1, sigma_long 2, rho 0.5; error (1, 2):
    //   z = 1/1 + 4/4 - 2 * 0.5 * (1 * 2) / (1 * 2) = 1
    //   nll = ln(2 pi * 1 * 2 * sqrt(0.75)) + 1 / (2 * 0.75)
    //       = ln(10.882796) + 0.666667 = 2.387183 + 0.666667 = 3.053850
    let g = StepGaussian {
        mean: p(0.0, 0.0),
        covariance: Covariance::new(1.0, 2.0, 0.5),
    };
    let pred = Prediction::new(vec![Mode::from_position_gaussians(1.0, &[g])]);
    let truth = GroundTruth::new(vec![p(1.0, 2.0)]);
    let e = evaluate("m", &[pred], &[truth], &config(1)).unwrap();
    let expected = (2.0 * std::f64::consts::PI * 2.0 * 0.75f64.sqrt()).ln() + 1.0 / 1.5;
    assert_abs_diff_eq!(expected, 3.053850, epsilon = 1e-6);
    assert_abs_diff_eq!(e.mean_nll.unwrap()[0], expected, epsilon = 1e-12);
}

#[test]
fn mean_nll_mixes_all_modes_by_probability() {
    // Two unit Gaussians (rho 0), p 0.5 each, truth at the origin; means (0, 0) and (0, 2):
    //   densities 1/(2 pi) and e^-2/(2 pi); mixture (1 + e^-2) / (4 pi)
    //   nll = ln(4 pi) - ln(1 + e^-2) = 2.531024 - 0.126928 = 2.404096
    let c = Covariance::new(1.0, 1.0, 0.0);
    let pred = Prediction::new(vec![
        Mode::from_position_gaussians(
            0.5,
            &[StepGaussian {
                mean: p(0.0, 0.0),
                covariance: c,
            }],
        ),
        Mode::from_position_gaussians(
            0.5,
            &[StepGaussian {
                mean: p(0.0, 2.0),
                covariance: c,
            }],
        ),
    ]);
    let e = evaluate(
        "m",
        &[pred],
        &[GroundTruth::new(vec![p(0.0, 0.0)])],
        &config(1),
    )
    .unwrap();
    let expected = (4.0 * std::f64::consts::PI).ln() - (1.0 + (-2.0f64).exp()).ln();
    assert_abs_diff_eq!(expected, 2.404096, epsilon = 1e-6);
    assert_abs_diff_eq!(e.mean_nll.unwrap()[0], expected, epsilon = 1e-12);
}

#[test]
fn a_mode_of_probability_zero_does_not_change_mean_nll() {
    // p = (1, 0): the mixture is the first Gaussian alone; ln 0 = -inf must not poison the
    // log-sum-exp. Unit Gaussian at the truth: nll = ln(2 pi).
    let c = Covariance::new(1.0, 1.0, 0.0);
    let pred = Prediction::new(vec![
        Mode::from_position_gaussians(
            1.0,
            &[StepGaussian {
                mean: p(0.0, 0.0),
                covariance: c,
            }],
        ),
        Mode::from_position_gaussians(
            0.0,
            &[StepGaussian {
                mean: p(0.0, 1.0),
                covariance: c,
            }],
        ),
    ]);
    let e = evaluate(
        "m",
        &[pred],
        &[GroundTruth::new(vec![p(0.0, 0.0)])],
        &config(1),
    )
    .unwrap();
    assert_abs_diff_eq!(
        e.mean_nll.unwrap()[0],
        (2.0 * std::f64::consts::PI).ln(),
        epsilon = 1e-12
    );
}

#[test]
fn per_sample_helpers_do_not_panic_on_unvalidated_input() {
    let short = mode(1.0, &[(0.0, 0.0)]);
    let truth = GroundTruth::new(vec![p(0.0, 0.0), p(0.0, 1.0)]);
    let road = RoadBounds::PerStep(vec![LateralBounds::new(-1.0, 1.0)]);
    let far = mode(1.0, &[(0.0, 0.0), (5.0, 0.0)]);
    // Step 1 has no bounds: it cannot be judged, so it is not off-road.
    assert_eq!(sample::first_offroad_step(&far, &road), None);
    let two = Prediction::new(vec![short.clone(), mode(0.0, &[(0.0, 0.0)])]);
    assert_eq!(
        sample::diversity(&two, 2, 5, &OverlapThresholds::default()),
        None
    );
    let cov = Mode {
        position_covariances: Some(vec![Covariance::new(1.0, 1.0, 0.0)]),
        ..short
    };
    assert_eq!(
        sample::mixture_nll_per_step(&Prediction::new(vec![cov]), &truth),
        None
    );
}

#[test]
fn mean_nll_is_stable_when_a_mode_is_astronomically_unlikely() {
    // Mode 0: sigma 1 mm, 100 m away: log density ~ -5e9, exp underflows to 0 in f64.
    // Mode 1: unit Gaussian at the truth, p 0.5: nll = -ln(0.5 / (2 pi)) = ln(4 pi).
    let pred = Prediction::new(vec![
        Mode::from_position_gaussians(
            0.5,
            &[StepGaussian {
                mean: p(0.0, 100.0),
                covariance: Covariance::new(1e-3, 1e-3, 0.0),
            }],
        ),
        Mode::from_position_gaussians(
            0.5,
            &[StepGaussian {
                mean: p(0.0, 0.0),
                covariance: Covariance::new(1.0, 1.0, 0.0),
            }],
        ),
    ]);
    let e = evaluate(
        "m",
        &[pred],
        &[GroundTruth::new(vec![p(0.0, 0.0)])],
        &config(1),
    )
    .unwrap();
    assert_abs_diff_eq!(
        e.mean_nll.unwrap()[0],
        (4.0 * std::f64::consts::PI).ln(),
        epsilon = 1e-12
    );
}

#[test]
fn mean_nll_averages_steps_up_to_each_horizon() {
    // Unit Gaussians, one mode; truth off by 0 at step 1 and by 2 m long at step 2:
    //   nll_1 = ln(2 pi); nll_2 = ln(2 pi) + 4/2 = ln(2 pi) + 2.
    //   horizon 1: ln(2 pi); horizon 2: (2 ln(2 pi) + 2) / 2 = ln(2 pi) + 1.
    let c = Covariance::new(1.0, 1.0, 0.0);
    let g = |lat, long| StepGaussian {
        mean: p(lat, long),
        covariance: c,
    };
    let pred = Prediction::new(vec![Mode::from_position_gaussians(
        1.0,
        &[g(0.0, 1.0), g(0.0, 2.0)],
    )]);
    let truth = GroundTruth::new(vec![p(0.0, 1.0), p(0.0, 4.0)]);
    let nll = evaluate("m", &[pred], &[truth], &config(2))
        .unwrap()
        .mean_nll
        .unwrap();
    let l2pi = (2.0 * std::f64::consts::PI).ln();
    assert_abs_diff_eq!(nll[0], l2pi, epsilon = 1e-12);
    assert_abs_diff_eq!(nll[1], l2pi + 1.0, epsilon = 1e-12);
}

#[test]
fn displacement_gaussians_sum_to_position_gaussians() {
    // Two steps of displacement N(mean (0.1, 1), sx 1, sy 2, rho 0.5):
    //   position means (0.1, 1), (0.2, 2); variances lat 1, 2; long 4, 8;
    //   covariance 0.5*1*2 = 1 per step, 2 after two; rho_pos = 2 / (sqrt 2 * sqrt 8) = 0.5.
    let d = StepGaussian {
        mean: p(0.1, 1.0),
        covariance: Covariance::new(1.0, 2.0, 0.5),
    };
    let m = Mode::from_displacement_gaussians(1.0, &[d, d]);
    assert_abs_diff_eq!(m.positions[1].lat, 0.2, epsilon = EPS);
    assert_abs_diff_eq!(m.positions[1].long, 2.0, epsilon = EPS);
    let c = m.position_covariances.unwrap()[1];
    assert_abs_diff_eq!(c.sigma_lat, 2f64.sqrt(), epsilon = EPS);
    assert_abs_diff_eq!(c.sigma_long, 8f64.sqrt(), epsilon = EPS);
    assert_abs_diff_eq!(c.rho, 0.5, epsilon = EPS);
    // Mixed correlations: rho -0.5 then 0.5 cancel: rho_pos = 0.
    let d2 = StepGaussian {
        covariance: Covariance::new(1.0, 2.0, -0.5),
        ..d
    };
    let m2 = Mode::from_displacement_gaussians(1.0, &[d2, d]);
    assert_abs_diff_eq!(m2.position_covariances.unwrap()[1].rho, 0.0, epsilon = EPS);
}

#[test]
fn max_acc_takes_the_best_of_the_k_most_probable_modes() {
    use Manoeuvre::*;
    let flat = [(0.0, 0.0); 4];
    // Sample 1: truth LK LK LLC LLC.
    //   mode a (p 0.6) LK LK LK LK     -> 2/4 = 0.5
    //   mode b (p 0.4) LK LLC LLC LLC  -> 3/4 = 0.75   K=1: 0.5, K=2: 0.75
    let s1 = Prediction::new(vec![
        mode(0.6, &flat).with_manoeuvres(vec![LaneKeep; 4]),
        mode(0.4, &flat).with_manoeuvres(vec![
            LaneKeep,
            LeftLaneChange,
            LeftLaneChange,
            LeftLaneChange,
        ]),
    ]);
    let t1 = GroundTruth::new(vec![p(0.0, 0.0); 4]).with_manoeuvres(vec![
        LaneKeep,
        LaneKeep,
        LeftLaneChange,
        LeftLaneChange,
    ]);
    // Sample 2: truth RLC RLC LK LK.
    //   mode a (p 0.3) RLC RLC LK LK -> 1;  mode b (p 0.7) LK x4 -> 0.5.
    //   Ranked b, a: K=1: 0.5, K=2: 1.
    let s2 = Prediction::new(vec![
        mode(0.3, &flat).with_manoeuvres(vec![
            RightLaneChange,
            RightLaneChange,
            LaneKeep,
            LaneKeep,
        ]),
        mode(0.7, &flat).with_manoeuvres(vec![LaneKeep; 4]),
    ]);
    let t2 = GroundTruth::new(vec![p(0.0, 0.0); 4]).with_manoeuvres(vec![
        RightLaneChange,
        RightLaneChange,
        LaneKeep,
        LaneKeep,
    ]);
    let e = evaluate("m", &[s1, s2], &[t1, t2], &config(4)).unwrap();
    // Means: K=1 (0.5 + 0.5)/2 = 0.5; K=2 (0.75 + 1)/2 = 0.875.
    let acc = e.max_acc.unwrap();
    assert_abs_diff_eq!(acc[0], 0.5, epsilon = EPS);
    assert_abs_diff_eq!(acc[1], 0.875, epsilon = EPS);
}

#[test]
fn per_manoeuvre_breakdown_splits_samples_by_their_first_lane_change() {
    use Manoeuvre::*;
    let (preds, mut truths) = two_by_two();
    // Sample A's future: LK then RLC -> class RLC; sample B: LK LK -> class LK.
    truths[0] = truths[0]
        .clone()
        .with_manoeuvres(vec![LaneKeep, RightLaneChange]);
    truths[1] = truths[1].clone().with_manoeuvres(vec![LaneKeep, LaneKeep]);
    let e = evaluate("m", &preds, &truths, &config(2)).unwrap();
    let classes = e.per_manoeuvre.unwrap();
    assert_eq!(
        classes.iter().map(|c| c.n_samples).collect::<Vec<_>>(),
        vec![1, 1, 0]
    );
    // RLC = sample A alone, K=1 (mode b): cumulative 2 s = sqrt((1 + 1) / 2) = 1.
    let rlc = classes[1].displacement.as_ref().unwrap();
    assert_abs_diff_eq!(
        rlc.min_rmse(Convention::Cumulative, 1).unwrap()[1],
        1.0,
        epsilon = EPS
    );
    // LK = sample B alone, K=1 (mode a): at horizon 1 s = sqrt(4) = 2.
    let lk = classes[0].displacement.as_ref().unwrap();
    assert_abs_diff_eq!(
        lk.min_rmse(Convention::AtHorizon, 1).unwrap()[0],
        2.0,
        epsilon = EPS
    );
    assert!(classes[2].displacement.is_none());
}

#[test]
fn constant_velocity_baseline_extrapolates_the_last_velocity() {
    // 0.2 s steps: last observed displacement (0.1, 6) m in 0.2 s = (0.5, 30) m/s;
    // step 25 (5 s) at (2.5, 150).
    let time = TimeGrid::default();
    let cv = constant_velocity_from_displacement(p(0.1, 6.0), 0.2, &time);
    assert_eq!(cv.modes.len(), 1);
    assert_eq!(cv.modes[0].probability, 1.0);
    let last = cv.modes[0].positions[24];
    assert_abs_diff_eq!(last.lat, 2.5, epsilon = 1e-9);
    assert_abs_diff_eq!(last.long, 150.0, epsilon = 1e-9);
    // A CV-only evaluation has no meanNLL, maxACC or div.
    let truth = GroundTruth::new(cv.modes[0].positions.clone());
    let e = evaluate("CV", &[cv], &[truth], &EvalConfig::default()).unwrap();
    assert!(e.mean_nll.is_none() && e.max_acc.is_none() && e.div.is_empty());
}

#[test]
fn balancing_keeps_the_smallest_class_size_of_every_class() {
    use Manoeuvre::*;
    // 5 LK, 2 RLC, 3 LLC -> 2 of each, every RLC kept.
    let classes = [
        LaneKeep,
        RightLaneChange,
        LaneKeep,
        LeftLaneChange,
        LaneKeep,
        LeftLaneChange,
        LaneKeep,
        RightLaneChange,
        LeftLaneChange,
        LaneKeep,
    ];
    let b = balance_classes(&classes, 7);
    assert_eq!(b.available, [5, 2, 3]);
    assert_eq!(b.per_class, 2);
    assert_eq!(b.indices.len(), 6);
    assert!(b.indices.windows(2).all(|w| w[0] < w[1]));
    assert!(b.indices.contains(&1) && b.indices.contains(&7));
    for class in Manoeuvre::ALL {
        assert_eq!(
            b.indices.iter().filter(|&&i| classes[i] == class).count(),
            2
        );
    }
    // Seeded: the same seed gives the same subset; some other seed picks other LK samples.
    assert_eq!(balance_classes(&classes, 7), b);
    assert!((0..20).any(|seed| balance_classes(&classes, seed).indices != b.indices));
    // A class absent from the set is left out instead of emptying the subset.
    let no_llc = [LaneKeep, LaneKeep, RightLaneChange];
    let b2 = balance_classes(&no_llc, 1);
    assert_eq!((b2.per_class, b2.indices.len()), (1, 2));
}

#[test]
fn balancing_ground_truths_needs_their_labels() {
    let t = GroundTruth::new(vec![p(0.0, 0.0)]);
    let err = balance_by_manoeuvre(
        &[t.clone().with_manoeuvres(vec![Manoeuvre::LaneKeep]), t],
        0,
    )
    .unwrap_err();
    assert!(matches!(err, MetricsError::Missing { at, .. } if at.sample == Some(1)));
}

#[test]
fn step_balancing_keeps_every_lane_change_and_lane_keeps_until_the_steps_match() {
    use Manoeuvre::*;
    // Four-step samples: two lane changes with 3 and 2 LC steps (5 LC, 3 LK steps), four
    // pure lane keeps. LK 3 < LC 5: one lane keep (LK 7 >= 5) and no more, so 3 samples,
    // LK steps 7, RLC 3, LLC 2.
    let lc_a = vec![LaneKeep, RightLaneChange, RightLaneChange, RightLaneChange];
    let lc_b = vec![LaneKeep, LaneKeep, LeftLaneChange, LeftLaneChange];
    let lk = vec![LaneKeep; 4];
    let labels = [lk.clone(), lc_a, lk.clone(), lk.clone(), lc_b, lk];
    let b = balance_steps(&labels, 11);
    assert_eq!(b.rule, BalanceRule::Steps);
    assert_eq!(b.available, [4, 1, 1]);
    assert_eq!(b.steps, [7, 3, 2]);
    assert_eq!(b.indices.len(), 3);
    assert!(b.indices.contains(&1) && b.indices.contains(&4));
    assert!(b.indices.windows(2).all(|w| w[0] < w[1]));
    // Three lane changes of one step each and two lane keeps: the rules part. The LC
    // samples alone hold 9 LK steps against 3 LC steps, so the step rule keeps them and no
    // lane keep; the class rule keeps one sample of each class (an RLC, the LLC, an LK).
    let one = |m| vec![LaneKeep, LaneKeep, LaneKeep, m];
    let labels = [
        one(RightLaneChange),
        one(LeftLaneChange),
        one(RightLaneChange),
        vec![LaneKeep; 4],
        vec![LaneKeep; 4],
    ];
    let truths: Vec<GroundTruth> = labels
        .iter()
        .map(|l| GroundTruth::new(vec![p(0.0, 0.0); 4]).with_manoeuvres(l.clone()))
        .collect();
    let steps = balance_test_set(&truths, BalanceRule::Steps, 0).unwrap();
    let classes = balance_test_set(&truths, BalanceRule::Classes, 0).unwrap();
    assert_eq!(steps.indices, [0, 1, 2]);
    assert_eq!(steps.steps, [9, 2, 1]);
    // Classes: the smallest class (LLC) has 1 sample, so 1 LK, 1 RLC, 1 LLC.
    assert_eq!(classes.per_class, 1);
    assert_eq!(classes.indices.len(), 3);
    assert!(classes.indices.contains(&1));
    assert_eq!(
        classes
            .indices
            .iter()
            .filter(|&&i| labels[i].iter().all(|&m| m == LaneKeep))
            .count(),
        1
    );
    assert_ne!(steps.indices, classes.indices);
}

#[test]
fn collision_and_offroad_count_the_top_3_modes_by_default_or_all_on_request() {
    // TV 4 m x 2 m, SV 6 m x 2 m at (0, 10); a mode at (0, 10) collides, one at (0, 0) does
    // not. Road [-2, 2]: a mode at lat 3.5 is off the road.
    // Sample 1: probabilities 0.4, 0.3, 0.2, 0.1; only the least probable collides and only
    // the third leaves the road. Sample 2: only the most probable collides; none leaves.
    // Top 3: collisions (0 + 1) / (2 * 3) = 1/6, off-road (1 + 0) / 6 = 1/6.
    // All 4: collisions (1 + 1) / (2 * 4) = 1/4, off-road 1 / 8.
    let tv = VehicleSize::new(4.0, 2.0);
    let sv = VehicleBox::new(p(0.0, 10.0), VehicleSize::new(6.0, 2.0));
    let s1 = Prediction::new(vec![
        mode(0.4, &[(0.0, 0.0)]),
        mode(0.3, &[(0.0, 0.0)]),
        mode(0.2, &[(3.5, 0.0)]),
        mode(0.1, &[(0.0, 10.0)]),
    ]);
    let s2 = Prediction::new(vec![
        mode(0.1, &[(0.0, 0.0)]),
        mode(0.4, &[(0.0, 10.0)]),
        mode(0.3, &[(0.0, 0.0)]),
        mode(0.2, &[(0.0, 0.0)]),
    ]);
    let truth = GroundTruth::new(vec![p(0.0, 0.0)])
        .with_surrounding(tv, vec![vec![sv]])
        .with_road(RoadBounds::Constant(LateralBounds::new(-2.0, 2.0)));
    let truths = [truth.clone(), truth];
    let preds = [s1, s2];
    let top3 = evaluate("m", &preds, &truths, &config(1)).unwrap();
    assert_eq!(
        top3.config.plausibility_modes,
        PlausibilityModes::Top(3),
        "the reference's top 3 is the default"
    );
    assert_abs_diff_eq!(top3.collision_rate.unwrap()[0], 1.0 / 6.0, epsilon = EPS);
    assert_abs_diff_eq!(top3.offroad_rate.unwrap()[0], 1.0 / 6.0, epsilon = EPS);
    let all_config = EvalConfig {
        plausibility_modes: PlausibilityModes::All,
        ..config(1)
    };
    let all = evaluate("m", &preds, &truths, &all_config).unwrap();
    assert_abs_diff_eq!(all.collision_rate.unwrap()[0], 0.25, epsilon = EPS);
    assert_abs_diff_eq!(all.offroad_rate.unwrap()[0], 0.125, epsilon = EPS);
}
