//! The linear baseline on the synthetic highway, fitted as `mmntp train` fits it: it beats
//! constant velocity on the test split (the issue measured 0.87 m against 2.07 m with numpy
//! on the main job's data), and its residual Gaussian is roughly calibrated there.

use mmntp_cli::glue;
use mmntp_data::{prepare, PrepareConfig, SimulationConfig};
use mmntp_metrics::{evaluate, Convention, EvalConfig, NormalEquations, DEFAULT_LAMBDAS};

#[test]
fn linear_beats_constant_velocity_on_the_synthetic_test_split() {
    let config = SimulationConfig {
        seed: 21,
        minutes: 3.0,
        ..SimulationConfig::default()
    };
    let recording = mmntp_data::simulate(&config, "01").unwrap().recording;
    let mut prepare_config = PrepareConfig::default();
    prepare_config.split.balance = false;
    let dataset = prepare(std::slice::from_ref(&recording), &prepare_config).unwrap();
    let (train, val, test) = (&dataset.train, &dataset.val, &dataset.test);
    assert!(train.len() > 1000 && !val.is_empty() && !test.is_empty());

    let normal = NormalEquations::accumulate(glue::linear_layout(train), train.len(), |w| {
        glue::linear_sample(train, w)
    })
    .unwrap();
    let baseline = normal
        .select(&DEFAULT_LAMBDAS, val.len(), |w| glue::linear_sample(val, w))
        .unwrap();

    let indices: Vec<usize> = (0..test.len()).collect();
    let truths: Vec<_> = indices
        .iter()
        .map(|&w| glue::ground_truth(test, w).unwrap())
        .collect();
    let linear: Vec<_> = indices
        .iter()
        .map(|&w| glue::linear_prediction(&baseline, test, w).unwrap())
        .collect();
    let cv: Vec<_> = indices
        .iter()
        .map(|&w| glue::constant_velocity(test, w))
        .collect();
    let eval_config = EvalConfig::default();
    let l = evaluate("Linear", &linear, &truths, &eval_config).unwrap();
    let c = evaluate("CV", &cv, &truths, &eval_config).unwrap();
    let at_5s = |e: &mmntp_metrics::Evaluation| e.min_rmse(Convention::Cumulative, 1).unwrap()[4];
    eprintln!(
        "{} test windows: minRMSE-1 < 5 s Linear {:.3} m, CV {:.3} m; lambda {:e}; Linear \
         coverage at 5 s {:.1} % / {:.1} %",
        test.len(),
        at_5s(&l),
        at_5s(&c),
        baseline.lambda,
        100.0 * l.coverage.as_ref().unwrap().within_1_sigma[4],
        100.0 * l.coverage.as_ref().unwrap().within_2_sigma[4],
    );
    assert!(
        at_5s(&l) < 0.8 * at_5s(&c),
        "Linear {} m vs CV {} m",
        at_5s(&l),
        at_5s(&c)
    );
    // The residual Gaussian comes from the validation split, so on the test split its
    // 2-sigma ellipse holds most truths (heavy tails from lane changes allowed for).
    let coverage = l.coverage.as_ref().unwrap();
    assert!(
        coverage.within_2_sigma.iter().all(|&s| s > 0.6),
        "{coverage:?}"
    );
    assert!(l.mean_nll.as_ref().unwrap().iter().all(|v| v.is_finite()));
}
