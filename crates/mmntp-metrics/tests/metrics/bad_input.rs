//! Malformed input is a typed error naming where it is, never a panic.

use mmntp_metrics::*;

fn cfg() -> EvalConfig {
    EvalConfig {
        time: TimeGrid {
            step_s: 0.5,
            steps: 2,
        },
        horizons_s: vec![0.5, 1.0],
        ..EvalConfig::default()
    }
}

fn good_mode(probability: f64) -> Mode {
    Mode::from_positions(
        probability,
        vec![Position::new(0.0, 1.0), Position::new(0.0, 2.0)],
    )
}

fn truth() -> GroundTruth {
    GroundTruth::new(vec![Position::new(0.0, 1.0), Position::new(0.0, 2.0)])
}

fn eval_one(pred: Prediction, truth: GroundTruth) -> MetricsError {
    evaluate("m", &[pred], &[truth], &cfg()).unwrap_err()
}

#[test]
fn a_prediction_with_zero_modes() {
    let ok = Prediction::new(vec![good_mode(1.0)]);
    let err = evaluate(
        "m",
        &[ok, Prediction::new(vec![])],
        &[truth(), truth()],
        &cfg(),
    )
    .unwrap_err();
    assert!(
        matches!(err, MetricsError::NoModes { at } if at.sample == Some(1)),
        "{err}"
    );
    assert!(err.to_string().contains("sample 1"));
}

#[test]
fn mismatched_step_counts() {
    let short = Mode::from_positions(1.0, vec![Position::new(0.0, 1.0)]);
    let err = eval_one(Prediction::new(vec![short]), truth());
    assert!(
        matches!(
            err,
            MetricsError::StepCountMismatch {
                found: 1,
                expected: 2,
                what: "positions",
                ..
            }
        ),
        "{err}"
    );
    let err = eval_one(
        Prediction::new(vec![good_mode(1.0)]),
        GroundTruth::new(vec![Position::new(0.0, 1.0); 3]),
    );
    assert!(matches!(
        err,
        MetricsError::StepCountMismatch {
            found: 3,
            what: "true positions",
            ..
        }
    ));
    let err = eval_one(
        Prediction::new(vec![good_mode(1.0)]),
        truth().with_manoeuvres(vec![Manoeuvre::LaneKeep]),
    );
    assert!(matches!(
        err,
        MetricsError::StepCountMismatch {
            what: "true manoeuvres",
            ..
        }
    ));
}

#[test]
fn nan_anywhere_is_reported_with_its_place() {
    let mut m = good_mode(1.0);
    m.positions[1].long = f64::NAN;
    let err = eval_one(Prediction::new(vec![m]), truth());
    match err {
        MetricsError::NotFinite { at, field, .. } => {
            assert_eq!((at.sample, at.mode, at.step), (Some(0), Some(0), Some(1)));
            assert_eq!(field, "predicted long");
        }
        other => panic!("unexpected {other}"),
    }
    let mut t = truth();
    t.positions[0].lat = f64::INFINITY;
    assert!(matches!(
        eval_one(Prediction::new(vec![good_mode(1.0)]), t),
        MetricsError::NotFinite {
            field: "true lat",
            ..
        }
    ));
    assert!(matches!(
        eval_one(Prediction::new(vec![good_mode(f64::NAN)]), truth()),
        MetricsError::NotFinite {
            field: "probability",
            ..
        }
    ));
}

#[test]
fn probabilities_must_sum_to_one() {
    let err = eval_one(
        Prediction::new(vec![good_mode(0.5), good_mode(0.3)]),
        truth(),
    );
    assert!(matches!(err, MetricsError::ProbabilitySum { .. }), "{err}");
    let err = eval_one(
        Prediction::new(vec![good_mode(1.5), good_mode(-0.5)]),
        truth(),
    );
    assert!(
        matches!(
            err,
            MetricsError::OutOfRange {
                field: "probability",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn every_prediction_needs_the_same_number_of_modes() {
    let one = Prediction::new(vec![good_mode(1.0)]);
    let two = Prediction::new(vec![good_mode(0.5), good_mode(0.5)]);
    let err = evaluate("m", &[one, two], &[truth(), truth()], &cfg()).unwrap_err();
    assert!(matches!(
        err,
        MetricsError::ModeCountMismatch {
            found: 2,
            expected: 1,
            ..
        }
    ));
}

#[test]
fn degenerate_gaussians() {
    let g = |sigma: f64, rho: f64| StepGaussian {
        mean: Position::new(0.0, 1.0),
        covariance: Covariance::new(sigma, 1.0, rho),
    };
    let err = eval_one(
        Prediction::new(vec![Mode::from_position_gaussians(
            1.0,
            &[g(1.0, 0.0), g(1.0, 1.0)],
        )]),
        truth(),
    );
    assert!(matches!(err, MetricsError::OutOfRange { field: "rho", at, .. } if at.step == Some(1)));
    let err = eval_one(
        Prediction::new(vec![Mode::from_position_gaussians(
            1.0,
            &[g(0.0, 0.0), g(1.0, 0.0)],
        )]),
        truth(),
    );
    assert!(
        matches!(
            err,
            MetricsError::OutOfRange {
                field: "sigma_lat",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn optional_inputs_are_given_everywhere_or_nowhere() {
    let c = Covariance::new(1.0, 1.0, 0.0);
    let with_cov = Mode {
        position_covariances: Some(vec![c, c]),
        ..good_mode(0.5)
    };
    let err = eval_one(Prediction::new(vec![with_cov, good_mode(0.5)]), truth());
    assert!(matches!(
        err,
        MetricsError::PartiallyGiven {
            field: "position_covariances",
            ..
        }
    ));
    let road = RoadBounds::Constant(LateralBounds::new(-1.0, 1.0));
    let p = Prediction::new(vec![good_mode(1.0)]);
    let err = evaluate(
        "m",
        &[p.clone(), p],
        &[truth().with_road(road), truth()],
        &cfg(),
    )
    .unwrap_err();
    assert!(
        matches!(err, MetricsError::PartiallyGiven { field: "road", at, .. } if at.sample == Some(1))
    );
    let bad_road = RoadBounds::Constant(LateralBounds::new(2.0, 1.0));
    let err = eval_one(
        Prediction::new(vec![good_mode(1.0)]),
        truth().with_road(bad_road),
    );
    assert!(matches!(
        err,
        MetricsError::OutOfRange {
            field: "road right bound",
            ..
        }
    ));
}

#[test]
fn horizons_must_be_whole_steps_within_the_prediction() {
    let p = Prediction::new(vec![good_mode(1.0)]);
    for horizons in [vec![0.75], vec![1.5], vec![0.0], vec![f64::NAN]] {
        let config = EvalConfig {
            horizons_s: horizons,
            ..cfg()
        };
        let err = evaluate("m", std::slice::from_ref(&p), &[truth()], &config).unwrap_err();
        assert!(matches!(err, MetricsError::InvalidHorizon { .. }), "{err}");
    }
    let config = EvalConfig {
        horizons_s: vec![1.0, 0.5],
        ..cfg()
    };
    assert!(matches!(
        evaluate("m", &[p], &[truth()], &config).unwrap_err(),
        MetricsError::InvalidConfig(_)
    ));
}

#[test]
fn empty_and_unpaired_sets() {
    assert!(matches!(
        evaluate("m", &[], &[], &cfg()).unwrap_err(),
        MetricsError::NoSamples
    ));
    let p = Prediction::new(vec![good_mode(1.0)]);
    assert!(matches!(
        evaluate("m", &[p], &[truth(), truth()], &cfg()).unwrap_err(),
        MetricsError::SampleCountMismatch {
            predictions: 1,
            truths: 2
        }
    ));
}

#[test]
fn manoeuvre_labels_outside_0_to_2() {
    assert!(matches!(
        Manoeuvre::from_label(3).map_err(MetricsError::from),
        Err(MetricsError::InvalidManoeuvreLabel { label: 3 })
    ));
    assert_eq!(Manoeuvre::from_label(2).unwrap(), Manoeuvre::LeftLaneChange);
}

#[test]
fn surrounding_boxes_without_the_target_size() {
    let mut t = truth();
    t.surrounding = Some(vec![vec![], vec![]]);
    let err = eval_one(Prediction::new(vec![good_mode(1.0)]), t);
    assert!(matches!(err, MetricsError::Missing { .. }), "{err}");
}

#[test]
fn malformed_results_json_is_an_error() {
    assert!(matches!(
        Results::from_json("{\"rows\": [{\"table\": 1}]}"),
        Err(MetricsError::Json(_))
    ));
    assert!(Results::from_json("{\"rows\": [").is_err());
}

#[test]
fn bad_thresholds_in_the_config() {
    let p = Prediction::new(vec![good_mode(1.0)]);
    let mut config = cfg();
    config.overlap.lat_m = f64::NAN;
    assert!(matches!(
        evaluate("m", std::slice::from_ref(&p), &[truth()], &config).unwrap_err(),
        MetricsError::InvalidConfig(_)
    ));
    let config = EvalConfig {
        miss_threshold_m: -1.0,
        ..cfg()
    };
    assert!(matches!(
        evaluate("m", &[p], &[truth()], &config).unwrap_err(),
        MetricsError::InvalidConfig(_)
    ));
}

#[test]
fn a_partial_config_file_takes_defaults_for_the_rest() {
    let config: EvalConfig = serde_json::from_str(r#"{"horizons_s": [1.0, 3.0]}"#).unwrap();
    assert_eq!(config.horizons_s, vec![1.0, 3.0]);
    assert_eq!(config.time, TimeGrid::default());
    assert_eq!(config.miss_threshold_m, 2.0);
    assert_eq!(config.mode_choice, ModeChoice::PerHorizon);
}
