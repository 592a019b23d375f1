//! The linear baseline against independent answers: a known linear map it must recover,
//! ordinary least squares computed by a QR decomposition, the displacement/position identity,
//! the residual spread measured directly, and its file's checks.

use mmntp_metrics::{
    HistoryInput, LinearBaseline, LinearLayout, LinearSample, LinearWindow, MetricsError,
    NormalEquations, TargetKind,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Windows stored the data crate's way: raw features, history displacements, target
/// displacements, one `Vec` each per window.
struct Windows {
    features: Vec<Vec<f32>>,
    history: Vec<Vec<f32>>,
    targets: Vec<Vec<f32>>,
}

impl Windows {
    fn len(&self) -> usize {
        self.features.len()
    }

    fn sample(&self, i: usize) -> LinearSample<'_> {
        LinearSample {
            window: self.window(i),
            targets: &self.targets[i],
        }
    }

    fn window(&self, i: usize) -> LinearWindow<'_> {
        LinearWindow {
            features: &self.features[i],
            history: &self.history[i],
        }
    }

    /// The future positions of window `i` (cumulative target displacements).
    fn positions(&self, i: usize) -> Vec<f64> {
        let mut out = Vec::new();
        let (mut lat, mut long) = (0.0, 0.0);
        for d in self.targets[i].chunks_exact(2) {
            lat += d[0] as f64;
            long += d[1] as f64;
            out.extend([lat, long]);
        }
        out
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller.
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

const LAYOUT: LinearLayout = LinearLayout {
    observed: 3,
    features: 2,
    predicted: 4,
    history: HistoryInput::Displacements,
    targets: TargetKind::Positions,
};

/// The design row the baseline reads with displacement history: features then history.
fn raw_row(w: &Windows, i: usize) -> Vec<f64> {
    w.features[i]
        .iter()
        .chain(&w.history[i])
        .map(|&v| v as f64)
        .collect()
}

/// `n` windows whose future positions are `map * row + bias + noise`, with features of very
/// different scales and offsets (like distances of hundreds of metres and unit flags).
fn generate(n: usize, map: &[f64], bias: &[f64], noise: f64, seed: u64) -> Windows {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (ni, no) = (LAYOUT.inputs(), LAYOUT.outputs());
    let mut w = Windows {
        features: Vec::new(),
        history: Vec::new(),
        targets: Vec::new(),
    };
    for _ in 0..n {
        let features: Vec<f32> = (0..LAYOUT.observed * LAYOUT.features)
            .map(|k| {
                if k % 2 == 0 {
                    (300.0 + 50.0 * normal(&mut rng)) as f32
                } else {
                    (0.1 * normal(&mut rng)) as f32
                }
            })
            .collect();
        let history: Vec<f32> = (0..LAYOUT.observed * 2)
            .map(|k| (if k % 2 == 1 { 6.0 } else { 0.0 } + normal(&mut rng)) as f32)
            .collect();
        w.features.push(features);
        w.history.push(history);
        let row = raw_row(&w, w.len() - 1);
        let positions: Vec<f64> = (0..no)
            .map(|o| {
                bias[o]
                    + (0..ni).map(|r| map[o * ni + r] * row[r]).sum::<f64>()
                    + noise * normal(&mut rng)
            })
            .collect();
        // Stored as displacements, as the data crate stores targets.
        let mut targets = Vec::with_capacity(no);
        let mut previous = [0.0f64; 2];
        for p in positions.chunks_exact(2) {
            targets.push((p[0] - previous[0]) as f32);
            targets.push((p[1] - previous[1]) as f32);
            previous = [p[0], p[1]];
        }
        w.targets.push(targets);
    }
    w
}

fn random_map(seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (ni, no) = (LAYOUT.inputs(), LAYOUT.outputs());
    let map = (0..ni * no).map(|_| 0.05 * normal(&mut rng)).collect();
    let bias = (0..no).map(|o| o as f64 * 1.5).collect();
    (map, bias)
}

fn fit(
    layout: LinearLayout,
    lambdas: &[f64],
    train: &Windows,
    val: &Windows,
) -> mmntp_metrics::Result<LinearBaseline> {
    LinearBaseline::fit(
        layout,
        lambdas,
        train.len(),
        |i| train.sample(i),
        val.len(),
        |i| val.sample(i),
    )
}

#[test]
fn a_known_linear_map_plus_noise_is_recovered() {
    let (map, bias) = random_map(1);
    let noise = 0.05;
    let train = generate(4000, &map, &bias, noise, 2);
    let val = generate(1000, &map, &bias, noise, 3);
    let lambdas = [1e-9, 1e-3, 1.0];
    let b = fit(LAYOUT, &lambdas, &train, &val).unwrap();
    assert_eq!(b.validation.len(), 3);
    let best = b
        .validation
        .iter()
        .min_by(|x, y| x.rmse_m.total_cmp(&y.rmse_m))
        .unwrap();
    assert_eq!(b.lambda, best.lambda, "the least validation RMSE is kept");
    // A strong penalty (lambda 1 = the inputs' unit variance) shrinks the map: worse.
    assert!(b.validation[2].rmse_m > 2.0 * b.validation[0].rmse_m);
    // The validation RMSE is the noise (2-D: sqrt(2) sigma per step) within a few percent.
    let expected = noise * 2f64.sqrt();
    assert!(
        (best.rmse_m - expected).abs() < 0.05 * expected,
        "validation RMSE {} vs {expected}",
        best.rmse_m
    );
    // Noise-free fresh windows: the prediction is the map, to a small fraction of the noise.
    let fresh = generate(200, &map, &bias, 0.0, 4);
    let ni = LAYOUT.inputs();
    for i in 0..fresh.len() {
        let predicted = b.predict_positions(fresh.window(i)).unwrap();
        let row = raw_row(&fresh, i);
        for (o, p) in predicted.iter().flat_map(|p| [p.lat, p.long]).enumerate() {
            let truth = bias[o] + (0..ni).map(|r| map[o * ni + r] * row[r]).sum::<f64>();
            assert!(
                (p - truth).abs() < 0.02,
                "window {i} output {o}: {p} vs {truth}"
            );
        }
    }
    // The residual Gaussian is the noise's: sigma per coordinate, uncorrelated.
    for c in &b.residual {
        assert!((c.sigma_lat - noise).abs() < 0.1 * noise, "{c:?}");
        assert!((c.sigma_long - noise).abs() < 0.1 * noise, "{c:?}");
        assert!(c.rho.abs() < 0.1, "{c:?}");
    }
    let prediction = b.predict(fresh.window(0)).unwrap();
    assert_eq!(prediction.modes.len(), 1);
    assert_eq!(prediction.modes[0].probability, 1.0);
    assert_eq!(
        prediction.modes[0].position_covariances.as_deref(),
        Some(&b.residual[..])
    );
}

/// Least squares with an intercept by modified Gram-Schmidt QR of the raw design matrix,
/// in f64: returns `(coefficients [inputs + 1] x outputs, row-major)`.
fn least_squares_qr(rows: &[Vec<f64>], ys: &[Vec<f64>]) -> Vec<f64> {
    let n = rows.len();
    let k = rows[0].len() + 1;
    let m = ys[0].len();
    // Columns of A = [1, x].
    let mut q: Vec<Vec<f64>> = (0..k)
        .map(|c| {
            (0..n)
                .map(|i| if c == 0 { 1.0 } else { rows[i][c - 1] })
                .collect()
        })
        .collect();
    let mut r = vec![0.0; k * k];
    for c in 0..k {
        for p in 0..c {
            let d: f64 = (0..n).map(|i| q[p][i] * q[c][i]).sum();
            r[p * k + c] = d;
            let qp = q[p].clone();
            for (v, u) in q[c].iter_mut().zip(&qp) {
                *v -= d * u;
            }
        }
        let norm = (0..n).map(|i| q[c][i] * q[c][i]).sum::<f64>().sqrt();
        r[c * k + c] = norm;
        q[c].iter_mut().for_each(|v| *v /= norm);
    }
    // R beta = Q' y, back substitution.
    let mut beta = vec![0.0; k * m];
    for o in 0..m {
        let qty: Vec<f64> = (0..k)
            .map(|c| (0..n).map(|i| q[c][i] * ys[i][o]).sum())
            .collect();
        for c in (0..k).rev() {
            let s: f64 = (c + 1..k).map(|j| r[c * k + j] * beta[j * m + o]).sum();
            beta[c * m + o] = (qty[c] - s) / r[c * k + c];
        }
    }
    beta
}

#[test]
fn lambda_zero_is_ordinary_least_squares_by_qr() {
    let (map, bias) = random_map(5);
    // Few windows and a lot of noise, so that the fit is far from the generating map and
    // only the least-squares solution itself can match.
    let train = generate(60, &map, &bias, 2.0, 6);
    let val = generate(10, &map, &bias, 2.0, 7);
    let b = fit(LAYOUT, &[0.0], &train, &val).unwrap();
    let rows: Vec<Vec<f64>> = (0..train.len()).map(|i| raw_row(&train, i)).collect();
    let ys: Vec<Vec<f64>> = (0..train.len()).map(|i| train.positions(i)).collect();
    let beta = least_squares_qr(&rows, &ys);
    let m = LAYOUT.outputs();
    let fresh = generate(20, &map, &bias, 0.0, 8);
    for i in 0..fresh.len() {
        let x = raw_row(&fresh, i);
        let ours: Vec<f64> = b
            .predict_positions(fresh.window(i))
            .unwrap()
            .iter()
            .flat_map(|p| [p.lat, p.long])
            .collect();
        for (o, v) in ours.iter().enumerate() {
            let qr = beta[o]
                + (0..x.len())
                    .map(|c| beta[(c + 1) * m + o] * x[c])
                    .sum::<f64>();
            assert!(
                (v - qr).abs() < 1e-6 * (1.0 + qr.abs()),
                "window {i} output {o}: ridge(0) {v} vs QR {qr}"
            );
        }
    }
    // With a positive lambda the fit is no longer least squares.
    let shrunk = fit(LAYOUT, &[0.5], &train, &val).unwrap();
    let a = b.predict_positions(fresh.window(0)).unwrap();
    let s = shrunk.predict_positions(fresh.window(0)).unwrap();
    assert_eq!(a.len(), s.len());
    assert!(a
        .iter()
        .zip(&s)
        .any(|(a, s)| (a.long - s.long).abs() > 1e-3));
}

#[test]
fn displacement_and_position_targets_give_the_same_predictions() {
    let (map, bias) = random_map(9);
    let train = generate(500, &map, &bias, 0.5, 10);
    let val = generate(200, &map, &bias, 0.5, 11);
    let lambdas = [1e-4, 1e-2];
    let pos = fit(LAYOUT, &lambdas, &train, &val).unwrap();
    let disp_layout = LinearLayout {
        targets: TargetKind::Displacements,
        ..LAYOUT
    };
    let disp = fit(disp_layout, &lambdas, &train, &val).unwrap();
    assert_eq!(pos.lambda, disp.lambda);
    for i in 0..val.len() {
        let a = pos.predict_positions(val.window(i)).unwrap();
        let b = disp.predict_positions(val.window(i)).unwrap();
        for (a, b) in a.iter().zip(&b) {
            assert!((a.lat - b.lat).abs() < 1e-9 && (a.long - b.long).abs() < 1e-9);
        }
    }
    for (a, b) in pos.validation.iter().zip(&disp.validation) {
        assert!((a.rmse_m - b.rmse_m).abs() < 1e-9);
    }
}

#[test]
fn without_validation_the_spread_is_the_training_residuals() {
    let (map, bias) = random_map(12);
    let train = generate(300, &map, &bias, 0.3, 13);
    let none = Windows {
        features: vec![],
        history: vec![],
        targets: vec![],
    };
    for targets in [TargetKind::Positions, TargetKind::Displacements] {
        for history in [HistoryInput::Displacements, HistoryInput::Positions] {
            let layout = LinearLayout {
                targets,
                history,
                ..LAYOUT
            };
            let b = fit(layout, &[1e-3, 1.0], &train, &none).unwrap();
            assert_eq!((b.lambda, b.n_val), (1e-3, 0), "the first lambda");
            // The residuals measured directly on the training windows.
            let p = LAYOUT.predicted;
            let mut m = vec![[0.0f64; 3]; p];
            for i in 0..train.len() {
                let pred = b.predict_positions(train.window(i)).unwrap();
                let truth = train.positions(i);
                for t in 0..p {
                    let dl = truth[2 * t] - pred[t].lat;
                    let dg = truth[2 * t + 1] - pred[t].long;
                    m[t][0] += dl * dl;
                    m[t][1] += dg * dg;
                    m[t][2] += dl * dg;
                }
            }
            let n = train.len() as f64;
            for (t, c) in b.residual.iter().enumerate() {
                let (sl, sg) = ((m[t][0] / n).sqrt(), (m[t][1] / n).sqrt());
                let rho = m[t][2] / n / (sl * sg);
                assert!(
                    (c.sigma_lat - sl).abs() < 1e-9 * (1.0 + sl),
                    "{targets:?} step {t}"
                );
                assert!(
                    (c.sigma_long - sg).abs() < 1e-9 * (1.0 + sg),
                    "{targets:?} step {t}"
                );
                assert!((c.rho - rho).abs() < 1e-7, "{targets:?} step {t}");
            }
        }
    }
}

#[test]
fn constant_columns_are_dropped_and_history_positions_work() {
    let (map, bias) = random_map(14);
    let mut train = generate(400, &map, &bias, 0.1, 15);
    let mut val = generate(100, &map, &bias, 0.1, 16);
    // Feature 1 of every step constant (a lane width that never varies): least squares
    // (lambda 0) must still solve.
    for w in [&mut train, &mut val] {
        for f in &mut w.features {
            for k in (1..f.len()).step_by(2) {
                f[k] = 3.5;
            }
        }
    }
    let layout = LinearLayout {
        history: HistoryInput::Positions,
        ..LAYOUT
    };
    let b = fit(layout, &[0.0], &train, &val).unwrap();
    for k in (1..6).step_by(2) {
        assert_eq!(b.input_scale[k], 0.0, "column {k} is constant");
    }
    assert!(b.validation[0].rmse_m.is_finite());
}

#[test]
fn the_file_round_trips_and_bad_files_are_named() {
    let (map, bias) = random_map(17);
    let train = generate(200, &map, &bias, 0.1, 18);
    let val = generate(50, &map, &bias, 0.1, 19);
    let b = fit(LAYOUT, &[1e-3], &train, &val).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("linear.json");
    b.save(&path).unwrap();
    assert_eq!(LinearBaseline::load(&path).unwrap(), b);
    b.check_layout(3, 2, 4).unwrap();
    assert!(b.check_layout(15, 18, 25).is_err());

    let write = |text: &str| {
        let p = dir.path().join("bad.json");
        std::fs::write(&p, text).unwrap();
        p
    };
    let json: serde_json::Value = serde_json::from_str(&b.to_json().unwrap()).unwrap();
    let mut cases: Vec<(String, &str)> = vec![
        ("{\"rows\": []}".into(), "not a linear-baseline file"),
        ("[1, 2".into(), "not a linear-baseline file"),
    ];
    let mut short = json.clone();
    short["weights"].as_array_mut().unwrap().pop();
    cases.push((short.to_string(), "weights has"));
    let mut version = json.clone();
    version["version"] = 99.into();
    cases.push((version.to_string(), "version 99"));
    let mut improper = json.clone();
    improper["residual"][2]["sigma_lat"] = 0.0.into();
    cases.push((improper.to_string(), "step 2"));
    for (text, needle) in cases {
        let p = write(&text);
        let e = LinearBaseline::load(&p).unwrap_err();
        let message = e.to_string();
        assert!(matches!(e, MetricsError::LinearFile { .. }), "{message}");
        assert!(message.contains("bad.json"), "{message}");
        assert!(message.contains(needle), "{message} lacks {needle:?}");
    }
    let missing = LinearBaseline::load(&dir.path().join("absent.json")).unwrap_err();
    assert!(missing.to_string().contains("absent.json"));

    // Windows of the wrong size or with NaN are errors, not panics.
    let short_features = vec![0.0f32; 5];
    let e = b
        .predict(LinearWindow {
            features: &short_features,
            history: &train.history[0],
        })
        .unwrap_err();
    assert!(e.to_string().contains("5 values"), "{e}");
    let mut nan = train.history[0].clone();
    nan[3] = f32::NAN;
    let e = b
        .predict(LinearWindow {
            features: &train.features[0],
            history: &nan,
        })
        .unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
    // So are training windows, named by index.
    let mut broken = generate(10, &map, &bias, 0.1, 20);
    broken.targets[7][1] = f32::INFINITY;
    let e = NormalEquations::accumulate(LAYOUT, broken.len(), |i| broken.sample(i)).unwrap_err();
    assert!(e.to_string().contains("training window 7"), "{e}");
}
