//! Cross-check against an independent numpy computation (`fixtures/make_reference_case.py`)
//! on a random 6-sample, 3-mode, 25-step case: minRMSE in both conventions and both mode
//! choices (the whole-trajectory one as the reference code's `calc_minRMSE` does it),
//! minADE, minFDE and meanNLL from displacement Gaussians.

use std::collections::BTreeMap;

use mmntp_metrics::*;
use serde::Deserialize;

#[derive(Deserialize)]
struct FixtureMode {
    probability: f64,
    displacements: Vec<StepGaussian>,
}

#[derive(Deserialize)]
struct PerK {
    cumulative: Vec<f64>,
    #[serde(default)]
    at_horizon: Vec<f64>,
    #[serde(default)]
    min_ade: Vec<f64>,
    #[serde(default)]
    min_fde: Vec<f64>,
}

#[derive(Deserialize)]
struct Expected {
    per_horizon: BTreeMap<usize, PerK>,
    whole_trajectory: BTreeMap<usize, PerK>,
    mean_nll: Vec<f64>,
}

#[derive(Deserialize)]
struct Fixture {
    predictions: Vec<Vec<FixtureMode>>,
    truths: Vec<GroundTruth>,
    expected: Expected,
}

fn load() -> (Vec<Prediction>, Vec<GroundTruth>, Expected) {
    let text = include_str!("../fixtures/reference_case.json");
    let f: Fixture = serde_json::from_str(text).unwrap();
    let preds = f
        .predictions
        .iter()
        .map(|modes| {
            Prediction::new(
                modes
                    .iter()
                    .map(|m| Mode::from_displacement_gaussians(m.probability, &m.displacements))
                    .collect(),
            )
        })
        .collect();
    (preds, f.truths, f.expected)
}

fn close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-9 * (1.0 + w.abs()),
            "{what}: {g} vs numpy {w}"
        );
    }
}

#[test]
fn matches_numpy_per_horizon() {
    let (preds, truths, expected) = load();
    let e = evaluate("m", &preds, &truths, &EvalConfig::default()).unwrap();
    for (&k, want) in &expected.per_horizon {
        close(
            e.min_rmse(Convention::Cumulative, k).unwrap(),
            &want.cumulative,
            "cumulative",
        );
        close(
            e.min_rmse(Convention::AtHorizon, k).unwrap(),
            &want.at_horizon,
            "at_horizon",
        );
        close(&e.displacement.min_ade[k - 1], &want.min_ade, "minADE");
        close(&e.displacement.min_fde[k - 1], &want.min_fde, "minFDE");
    }
    close(e.mean_nll.as_ref().unwrap(), &expected.mean_nll, "meanNLL");
}

#[test]
fn matches_the_reference_whole_trajectory_choice() {
    let (preds, truths, expected) = load();
    let config = EvalConfig {
        mode_choice: ModeChoice::WholeTrajectory,
        ..EvalConfig::default()
    };
    let e = evaluate("m", &preds, &truths, &config).unwrap();
    for (&k, want) in &expected.whole_trajectory {
        close(
            e.min_rmse(Convention::Cumulative, k).unwrap(),
            &want.cumulative,
            "whole trajectory",
        );
    }
}
