//! How long one full evaluation takes: 100 000 samples x 6 modes x 25 steps with
//! covariances, manoeuvres, SV boxes and road bounds, i.e. every metric at once.
//!
//! `cargo run --release -p mmntp-metrics --example throughput`

use std::time::Instant;

use mmntp_metrics::*;

fn main() -> Result<()> {
    let time = TimeGrid::default();
    let n_samples = 100_000;
    let (mut preds, mut truths) = (Vec::with_capacity(n_samples), Vec::with_capacity(n_samples));
    for s in 0..n_samples {
        let f = s as f64;
        let truth: Vec<_> = (1..=time.steps)
            .map(|n| Position::new(0.01 * n as f64 * (f * 0.1).sin(), 5.0 * n as f64))
            .collect();
        let modes =
            (0..6)
                .map(|m| {
                    let g: Vec<_> = (0..time.steps)
                        .map(|_| StepGaussian {
                            mean: Position::new(0.02 * (m as f64 - 2.5), 5.0 + 0.05 * m as f64),
                            covariance: Covariance::new(0.1, 0.3, 0.1),
                        })
                        .collect();
                    Mode::from_displacement_gaussians(1.0 / 6.0, &g)
                        .with_manoeuvres(vec![Manoeuvre::ALL[m % 3]; time.steps])
                })
                .collect();
        preds.push(Prediction::new(modes));
        let sv = VehicleBox::new(Position::new(3.5, 40.0), VehicleSize::new(4.5, 1.9));
        truths.push(
            GroundTruth::new(truth)
                .with_manoeuvres(vec![Manoeuvre::LaneKeep; time.steps])
                .with_surrounding(VehicleSize::new(4.5, 1.9), vec![vec![sv; 8]; time.steps])
                .with_road(RoadBounds::Constant(LateralBounds::new(-1.75, 8.75))),
        );
    }
    let start = Instant::now();
    mmntp_metrics::validate::validate(&preds, &truths, time.steps)?;
    let validation = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let e = evaluate("bench", &preds, &truths, &EvalConfig::default())?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{{\"samples\": {n_samples}, \"modes\": 6, \"steps\": {}, \"threads\": {}, \"seconds\": {secs:.3}, \"validation_seconds\": {validation:.3}, \"samples_per_s\": {:.0}, \"minRMSE_1_5s\": {:.4}}}",
        time.steps,
        rayon::current_num_threads(),
        n_samples as f64 / secs,
        e.min_rmse(Convention::Cumulative, 1).unwrap()[4]
    );
    Ok(())
}
