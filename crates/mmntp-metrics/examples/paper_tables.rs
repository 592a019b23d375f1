//! Prints the paper's tables for a toy test set: synthetic highway futures (lane keeping and
//! lane changes to both sides), the CV baseline and two hand-made "models" that hedge
//! between manoeuvres. Shows how any predictor plugs in.
//!
//! `cargo run -p mmntp-metrics --example paper_tables [-- out_dir]`

use mmntp_metrics::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const LANE: f64 = 3.5;

/// A lateral lane-change profile: 0 before `start`, a smooth step of `LANE` over 4 s.
fn lateral(t: f64, start: f64, direction: f64) -> f64 {
    let u = ((t - start) / 4.0).clamp(0.0, 1.0);
    direction * LANE * (3.0 * u * u - 2.0 * u * u * u)
}

fn main() -> Result<()> {
    let time = TimeGrid::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut truths, mut cv, mut n3, mut n6) = (vec![], vec![], vec![], vec![]);
    for _ in 0..600 {
        let speed = rng.gen_range(20.0..35.0);
        let accel = rng.gen_range(-0.5..0.5);
        let class = Manoeuvre::ALL[rng.gen_range(0..3)];
        let direction = match class {
            Manoeuvre::LaneKeep => 0.0,
            Manoeuvre::RightLaneChange => -1.0,
            Manoeuvre::LeftLaneChange => 1.0,
        };
        let start = rng.gen_range(-1.0..2.0);
        let at = |t: f64, dir: f64, a: f64| {
            Position::new(lateral(t, start, dir), speed * t + 0.5 * a * t * t)
        };
        let steps: Vec<f64> = (1..=time.steps).map(|n| n as f64 * time.step_s).collect();
        let positions: Vec<_> = steps.iter().map(|&t| at(t, direction, accel)).collect();
        let labels = steps
            .iter()
            .map(|&t| {
                if direction != 0.0 && t < start + 4.0 {
                    class
                } else {
                    Manoeuvre::LaneKeep
                }
            })
            .collect();
        let sv = VehicleBox::new(Position::new(LANE, 30.0), VehicleSize::new(4.5, 1.9));
        truths.push(
            GroundTruth::new(positions)
                .with_manoeuvres(labels)
                .with_surrounding(VehicleSize::new(4.5, 1.9), vec![vec![sv]; time.steps])
                .with_road(RoadBounds::Constant(LateralBounds::new(
                    -1.5 * LANE,
                    1.5 * LANE,
                ))),
        );
        // CV from the last observed 0.2 s displacement (the lateral velocity before start).
        let v_lat = (lateral(0.0, start, direction) - lateral(-0.2, start, direction)) / 0.2;
        cv.push(constant_velocity(
            Velocity {
                lat: v_lat,
                long: speed,
            },
            &time,
        ));
        // A model: one mode per manoeuvre hypothesis, most weight on the true one.
        let model = |n_modes: usize, rng: &mut ChaCha8Rng| {
            let hypotheses = [
                (0.0, 0.0),
                (1.0, 0.0),
                (-1.0, 0.0),
                (0.0, 0.4),
                (0.0, -0.4),
                (1.0, 0.4),
            ];
            let truth_index = [0, 2, 1][class.label() as usize];
            let mut weights: Vec<f64> = (0..n_modes).map(|_| rng.gen_range(0.1..1.0)).collect();
            if truth_index < n_modes {
                weights[truth_index] += 0.4;
            }
            let total: f64 = weights.iter().sum();
            let modes = hypotheses[..n_modes]
                .iter()
                .zip(&weights)
                .map(|(&(dir, a), w)| {
                    let mut previous = Position::ORIGIN;
                    let steps_g: Vec<_> = steps
                        .iter()
                        .map(|&t| {
                            let p = at(t, dir, a);
                            let d = Position::new(p.lat - previous.lat, p.long - previous.long);
                            previous = p;
                            StepGaussian {
                                mean: d,
                                covariance: Covariance::new(0.08, 0.25, 0.05),
                            }
                        })
                        .collect();
                    let m = if dir > 0.0 {
                        Manoeuvre::LeftLaneChange
                    } else if dir < 0.0 {
                        Manoeuvre::RightLaneChange
                    } else {
                        Manoeuvre::LaneKeep
                    };
                    Mode::from_displacement_gaussians(w / total, &steps_g)
                        .with_manoeuvres(vec![m; time.steps])
                })
                .collect();
            Prediction::new(modes)
        };
        n3.push(model(3, &mut rng));
        n6.push(model(6, &mut rng));
    }

    let config = EvalConfig::default();
    let evaluations = vec![
        evaluate("CV", &cv, &truths, &config)?,
        evaluate("toy-N3", &n3, &truths, &config)?,
        evaluate("toy-N6", &n6, &truths, &config)?,
    ];
    let subset = balance_by_manoeuvre(&truths, 42)?;
    let balanced_truths = subset.select(&truths);
    let balanced = vec![
        evaluate("toy-N3", &subset.select(&n3), &balanced_truths, &config)?,
        evaluate("toy-N6", &subset.select(&n6), &balanced_truths, &config)?,
    ];
    let report = Report::new(evaluations).with_balanced(balanced);
    println!("{}", report.render_text());
    if let Some(dir) = std::env::args().nth(1) {
        let files = report.write_to_dir(std::path::Path::new(&dir))?;
        println!("wrote {files:?}");
    }
    Ok(())
}
