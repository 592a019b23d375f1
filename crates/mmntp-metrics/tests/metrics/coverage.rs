//! The Coverage (calibration) metric: truths placed at known Mahalanobis distances give the
//! exact shares, and truths drawn from the predicted Gaussians give 39.3 % and 86.5 %.

use mmntp_metrics::results::{COVERAGE, MEDIAN_MAHALANOBIS_SQ};
use mmntp_metrics::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 25;

/// A mode with the same covariance at every step, mean `(0.25 t, 6 t)` at step `t` (exact
/// in binary, so truth minus mean is exact too).
fn mode(probability: f64, cov: Covariance) -> Mode {
    let steps: Vec<StepGaussian> = (0..STEPS)
        .map(|t| StepGaussian {
            mean: Position::new(0.25 * t as f64, 6.0 * t as f64),
            covariance: cov,
        })
        .collect();
    Mode::from_position_gaussians(probability, &steps)
}

/// The truth at offset `(d_lat, d_long)` from that mean at every step.
fn truth(d_lat: f64, d_long: f64) -> GroundTruth {
    GroundTruth::new(
        (0..STEPS)
            .map(|t| Position::new(0.25 * t as f64 + d_lat, 6.0 * t as f64 + d_long))
            .collect(),
    )
}

#[test]
fn truths_at_known_distances_give_the_exact_shares() {
    // sigma_lat 2, sigma_long 0.5, rho 0: offset (2a, 0.5b) has d^2 = a^2 + b^2.
    let cov = Covariance::new(2.0, 0.5, 0.0);
    let ab = [
        (0.5, 0.0), // 0.25
        (0.0, 0.9), // 0.81
        (1.0, 0.0), // 1.00: on the 1-sigma ellipse, counted inside
        (1.2, 0.0), // 1.44
        (0.0, 1.5), // 2.25
        (2.0, 0.0), // 4.00: on the 2-sigma ellipse, inside
        (1.5, 1.5), // 4.50
        (3.0, 0.0), // 9.00
    ];
    let truths: Vec<GroundTruth> = ab.iter().map(|&(a, b)| truth(2.0 * a, 0.5 * b)).collect();
    // The most probable mode is scored; a second mode sitting on every truth must not count.
    let predictions: Vec<Prediction> = truths
        .iter()
        .map(|t| {
            let mut exact = Mode::from_positions(0.3, t.positions.clone());
            exact.position_covariances = Some(vec![Covariance::new(0.01, 0.01, 0.0); STEPS]);
            Prediction::new(vec![exact, mode(0.7, cov)])
        })
        .collect();
    let e = evaluate("M", &predictions, &truths, &EvalConfig::default()).unwrap();
    let c = e.coverage.as_ref().expect("covariances give coverage");
    for j in 0..5 {
        assert_eq!(c.within_1_sigma[j], 3.0 / 8.0, "horizon {j}");
        assert_eq!(c.within_2_sigma[j], 6.0 / 8.0, "horizon {j}");
        // Even count: the mean of the two middle values, (1.44 + 2.25) / 2.
        assert!((c.median_mahalanobis_sq[j] - 1.845).abs() < 1e-12);
    }

    // Correlated: sigma_lat 1, sigma_long 2, rho 0.6, so d^2 = (dx^2 + dy^2 - 1.2 dx dy) / 0.64
    // with dx = d_lat, dy = d_long / 2. Offsets chosen so that ignoring rho would classify
    // every one of them differently.
    let cov = Covariance::new(1.0, 2.0, 0.6);
    let offsets = [
        (0.8, 1.6, 0.8),  // (0.64 + 0.64 - 0.768) / 0.64; without rho 1.28
        (0.8, -1.6, 3.2), // (1.28 + 0.768) / 0.64;        without rho 1.28
        (1.2, -2.4, 7.2), // (2.88 + 1.728) / 0.64;        without rho 2.88
    ];
    for &(dl, dg, d2) in &offsets {
        let m = cov.mahalanobis_sq(Position::ORIGIN, Position::new(dl, dg));
        assert!((m - d2).abs() < 1e-12, "{m} vs {d2}");
    }
    let truths: Vec<GroundTruth> = offsets.iter().map(|&(a, b, _)| truth(a, b)).collect();
    let predictions = vec![Prediction::new(vec![mode(1.0, cov)]); 3];
    let e = evaluate("M", &predictions, &truths, &EvalConfig::default()).unwrap();
    let c = e.coverage.unwrap();
    assert_eq!(c.within_1_sigma, vec![1.0 / 3.0; 5]);
    assert_eq!(c.within_2_sigma, vec![2.0 / 3.0; 5]);
    assert!(c
        .median_mahalanobis_sq
        .iter()
        .all(|m| (m - 3.2).abs() < 1e-12));
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[test]
fn truths_drawn_from_the_predicted_gaussians_are_covered_as_a_chi_squared_says() {
    let n = 6000;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut predictions = Vec::with_capacity(n);
    let mut truths = Vec::with_capacity(n);
    for _ in 0..n {
        // Each sample its own Gaussian per step, correlated.
        let covs: Vec<Covariance> = (0..STEPS)
            .map(|_| {
                Covariance::new(
                    rng.gen_range(0.2..3.0),
                    rng.gen_range(0.2..3.0),
                    rng.gen_range(-0.8..0.8),
                )
            })
            .collect();
        let means: Vec<Position> = (0..STEPS)
            .map(|t| Position::new(rng.gen_range(-1.0..1.0), 6.0 * t as f64))
            .collect();
        let positions = means
            .iter()
            .zip(&covs)
            .map(|(m, c)| {
                // x = mean + L u, L the Cholesky factor of the covariance.
                let (u1, u2) = (normal(&mut rng), normal(&mut rng));
                Position::new(
                    m.lat + c.sigma_lat * u1,
                    m.long + c.sigma_long * (c.rho * u1 + (1.0 - c.rho * c.rho).sqrt() * u2),
                )
            })
            .collect();
        let steps: Vec<StepGaussian> = means
            .iter()
            .zip(&covs)
            .map(|(&mean, &covariance)| StepGaussian { mean, covariance })
            .collect();
        predictions.push(Prediction::new(vec![Mode::from_position_gaussians(
            1.0, &steps,
        )]));
        truths.push(GroundTruth::new(positions));
    }
    let e = evaluate("M", &predictions, &truths, &EvalConfig::default()).unwrap();
    let c = e.coverage.as_ref().unwrap();
    let se = |p: f64| (p * (1.0 - p) / n as f64).sqrt();
    for j in 0..5 {
        for (share, p) in [
            (c.within_1_sigma[j], CALIBRATED_1_SIGMA),
            (c.within_2_sigma[j], CALIBRATED_2_SIGMA),
        ] {
            assert!(
                (share - p).abs() <= 3.0 * se(p),
                "horizon {j}: {share} vs {p} (3 SE = {})",
                3.0 * se(p)
            );
        }
        // d^2 is exponential with mean 2: the median's standard error is
        // 1 / (2 f(m) sqrt(n)) with density f(m) = 1/4 at the median.
        let median_se = 1.0 / (0.5 * (n as f64).sqrt());
        assert!(
            (c.median_mahalanobis_sq[j] - CALIBRATED_MEDIAN_MAHALANOBIS_SQ).abs()
                <= 3.0 * median_se
        );
    }
    // The constants themselves: P(chi2_2 <= r^2) = 1 - exp(-r^2 / 2).
    assert!((CALIBRATED_1_SIGMA - (1.0 - (-0.5f64).exp())).abs() < 1e-15);
    assert!((CALIBRATED_2_SIGMA - (1.0 - (-2.0f64).exp())).abs() < 1e-15);

    // Tables and results.json.
    let report = Report::new(vec![e.clone()]);
    let results = report.results();
    for sigma in [1, 2] {
        let row = results.find_coverage("M", sigma).unwrap();
        assert_eq!(row.table, COVERAGE);
        assert_eq!(row.unit, "%");
        assert_eq!(row.horizon_s, vec![1.0, 3.0, 5.0]);
        let expected: Vec<f64> = [0, 2, 4]
            .iter()
            .map(|&j| 100.0 * c.within(sigma).unwrap()[j])
            .collect();
        assert_eq!(row.value, expected);
    }
    let median = results
        .rows
        .iter()
        .find(|r| r.table == MEDIAN_MAHALANOBIS_SQ)
        .unwrap();
    assert_eq!(median.value.len(), 3);
    let json = results.to_json().unwrap();
    assert!(json.contains("\"sigma\": 1") && json.contains("\"sigma\": 2"));
    assert_eq!(Results::from_json(&json).unwrap(), results);
    let text = report.render_text();
    assert!(text.contains("Coverage (calibration)"), "{text}");
    assert!(text.contains("39.3 %") && text.contains("86.5 %"));
    let line = text
        .lines()
        .find(|l| l.starts_with("M") && l.contains("in 2-sigma (%)"))
        .unwrap();
    assert!(line.contains(&format!("{:.2}", 100.0 * c.within_2_sigma[0])));
}

#[test]
fn models_without_covariances_have_no_coverage() {
    let cv = constant_velocity(
        Velocity {
            lat: 0.0,
            long: 30.0,
        },
        &TimeGrid::default(),
    );
    let t = truth(0.0, 0.0);
    let e = evaluate("CV", &[cv], &[t], &EvalConfig::default()).unwrap();
    assert!(e.coverage.is_none());
    let report = Report::new(vec![e]);
    assert!(!report.render_text().contains("Coverage"));
    assert!(report.results().rows.iter().all(|r| r.table != COVERAGE));
}
