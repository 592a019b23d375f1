//! Accuracy and calibration of checkpoints on a prepared dataset's split, next to constant
//! velocity and a ridge regression, with every model input normalised by the checkpoint's own
//! statistics (so a synthetic-trained model can be scored on real windows).
//!
//! ```text
//! cargo run --release -p mmntp-cli --example calibration -- \
//!     --data DATASET [--split test|val|train|all] [--ridge-from TRAIN_DATASET] [--max N] CK...
//! ```
//!
//! Per model: cumulative minRMSE-1 and minRMSE-N (< 5 s, m), the mixture meanNLL at 5 s
//! (nats, mean over steps up to 5 s and windows, as the metrics compute it), and for the most
//! probable mode at 1, 3 and 5 s the share of truths inside its position Gaussian's 1-sigma
//! and 2-sigma ellipses (squared Mahalanobis distance <= 1, <= 4; 39.3 % and 86.5 % when
//! calibrated) and the median squared Mahalanobis distance. The ridge regression (`Linear`)
//! maps the normalised 15 x 18 features and the 15 x 2 history (m) of the training split of
//! `--ridge-from` (default: `--data`) to the 25 positions, with the normalisation of the
//! first checkpoint.

use std::path::PathBuf;

use mmntp_cli::glue;
use mmntp_data::{Dataset, Split, Statistics, WindowSet};
use mmntp_metrics::sample::mixture_nll_per_step;
use mmntp_nn::{load_checkpoint, Normalisation, Predictor};

/// Steps of the 1, 3 and 5 s horizons (0-based, 5 Hz).
const HORIZONS: [usize; 3] = [4, 14, 24];

fn statistics(n: &Normalisation) -> Statistics {
    let mut s = Statistics {
        input_min: [0.0; mmntp_data::FEATURES],
        input_max: [0.0; mmntp_data::FEATURES],
        target_min: n.target_min,
        target_max: n.target_max,
    };
    s.input_min.copy_from_slice(&n.input_min);
    s.input_max.copy_from_slice(&n.input_max);
    s
}

fn truth_positions(windows: &WindowSet, w: usize) -> Vec<[f64; 2]> {
    let mut p = [0.0f64; 2];
    windows
        .target(w)
        .chunks_exact(2)
        .map(|d| {
            p[0] += d[0] as f64;
            p[1] += d[1] as f64;
            p
        })
        .collect()
}

/// Ridge features: normalised inputs, the history in metres and a constant.
fn ridge_features(windows: &WindowSet, normalised: &[f32], w: usize) -> Vec<f64> {
    let n = windows.observed * mmntp_data::FEATURES;
    normalised[w * n..(w + 1) * n]
        .iter()
        .chain(windows.history(w))
        .map(|&v| v as f64)
        .chain(std::iter::once(1.0))
        .collect()
}

/// Solves `(X^T X + lambda I) B = X^T Y` by Cholesky; returns `B` `[features, outputs]`.
#[allow(clippy::needless_range_loop)]
fn ridge_fit(x: &[Vec<f64>], y: &[Vec<f64>], lambda: f64) -> Vec<Vec<f64>> {
    let (p, q) = (x[0].len(), y[0].len());
    let mut a = vec![vec![0.0f64; p]; p];
    let mut b = vec![vec![0.0f64; q]; p];
    for (xi, yi) in x.iter().zip(y) {
        for i in 0..p {
            if xi[i] == 0.0 {
                continue;
            }
            for j in 0..p {
                a[i][j] += xi[i] * xi[j];
            }
            for k in 0..q {
                b[i][k] += xi[i] * yi[k];
            }
        }
    }
    for (i, row) in a.iter_mut().enumerate() {
        row[i] += lambda;
    }
    // Cholesky a = L L^T in place (lower).
    for j in 0..p {
        let mut d = a[j][j];
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        let d = d.max(1e-12).sqrt();
        a[j][j] = d;
        for i in j + 1..p {
            let mut v = a[i][j];
            for k in 0..j {
                v -= a[i][k] * a[j][k];
            }
            a[i][j] = v / d;
        }
    }
    for k in 0..q {
        let mut z = vec![0.0f64; p];
        for i in 0..p {
            let mut v = b[i][k];
            for j in 0..i {
                v -= a[i][j] * z[j];
            }
            z[i] = v / a[i][i];
        }
        for i in (0..p).rev() {
            let mut v = z[i];
            for j in i + 1..p {
                v -= a[j][i] * b[j][k];
            }
            b[i][k] = v / a[i][i];
        }
    }
    b
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut data, mut split, mut ridge_from, mut max) =
        (None, Some(Split::Test), None, usize::MAX);
    let mut checkpoints = Vec::new();
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--data" => data = Some(PathBuf::from(value()?)),
            "--ridge-from" => ridge_from = Some(PathBuf::from(value()?)),
            "--max" => max = value()?.parse().map_err(|e| format!("--max: {e}"))?,
            "--split" => {
                split = match value()?.as_str() {
                    "train" => Some(Split::Train),
                    "val" => Some(Split::Val),
                    "all" => None,
                    _ => Some(Split::Test),
                }
            }
            _ => checkpoints.push(PathBuf::from(a)),
        }
    }
    let data = data.ok_or("--data DATASET is required")?;
    let ds = Dataset::load_splits(&data, &split.map_or(Split::ALL.to_vec(), |s| vec![s]))
        .map_err(|e| e.to_string())?;
    let windows = &match split {
        Some(Split::Train) => ds.train.clone(),
        Some(Split::Val) => ds.val.clone(),
        Some(Split::Test) => ds.test.clone(),
        None => {
            let mut all = ds.train.clone();
            all.append(ds.val.clone());
            all.append(ds.test.clone());
            all
        }
    };
    let idx = glue::subset(windows.len(), Some(max));
    let truths: Vec<Vec<[f64; 2]>> = idx.iter().map(|&w| truth_positions(windows, w)).collect();
    let tp = windows.predicted;
    println!("{} windows of {} ({:?})", idx.len(), data.display(), split);
    println!(
        "{:<14} {:>7} {:>7} {:>8} | {:>17} {:>17} {:>17} | {:>8} {:>8} {:>8}",
        "model",
        "RMSE-1",
        "RMSE-N",
        "NLL@5s",
        "cov1/cov2 @1s %",
        "cov1/cov2 @3s %",
        "cov1/cov2 @5s %",
        "md2@1s",
        "md2@3s",
        "md2@5s"
    );
    let rmse = |pred: &dyn Fn(usize) -> Vec<[f64; 2]>| -> f64 {
        let mut sq = 0.0;
        for (k, t) in truths.iter().enumerate() {
            let p = pred(k);
            for s in 0..tp {
                sq += (p[s][0] - t[s][0]).powi(2) + (p[s][1] - t[s][1]).powi(2);
            }
        }
        (sq / (truths.len() * tp) as f64).sqrt()
    };
    let cv = rmse(&|k| {
        let [lat, long] = glue::last_displacement(windows, idx[k]);
        (1..=tp)
            .map(|s| [lat as f64 * s as f64, long as f64 * s as f64])
            .collect()
    });
    println!("{:<14} {cv:>7.3}", "CV");
    let mut first_norm = None;
    for ck in &checkpoints {
        let ckpt = load_checkpoint(ck).map_err(|e| e.to_string())?;
        let stats = statistics(&ckpt.normalisation);
        first_norm.get_or_insert_with(|| stats.clone());
        let raw: Vec<f32> = idx
            .iter()
            .flat_map(|&w| windows.input(w).to_vec())
            .collect();
        let normalised = stats.normalised(&raw);
        let last: Vec<[f32; 2]> = idx
            .iter()
            .map(|&w| {
                let v = stats.normalise_targets(&glue::last_displacement(windows, w));
                [v[0], v[1]]
            })
            .collect();
        let predictor = Predictor::new(&ckpt, 2);
        let mut preds = Vec::with_capacity(idx.len());
        let per = windows.observed * mmntp_data::FEATURES;
        for (c, chunk) in last.chunks(256).enumerate() {
            let lo = c * 256;
            preds.extend(
                predictor
                    .predict(&normalised[lo * per..(lo + chunk.len()) * per], chunk)
                    .map_err(|e| e.to_string())?,
            );
        }
        let n = ckpt.config.modes;
        let pos = |k: usize, m: usize| -> Vec<[f64; 2]> {
            preds[k].modes[m]
                .positions_m
                .iter()
                .map(|p| [p[0] as f64, p[1] as f64])
                .collect()
        };
        let r1 = rmse(&|k| pos(k, 0));
        let rn = rmse(&|k| {
            let t = &truths[k];
            (0..n)
                .map(|m| pos(k, m))
                .min_by(|a, b| {
                    let e = |p: &Vec<[f64; 2]>| -> f64 {
                        p.iter()
                            .zip(t)
                            .map(|(p, t)| (p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2))
                            .sum()
                    };
                    e(a).total_cmp(&e(b))
                })
                .expect("at least one mode")
        });
        let mut nll = 0.0;
        let mut d2: Vec<Vec<f64>> = vec![Vec::new(); HORIZONS.len()];
        for (k, &w) in idx.iter().enumerate() {
            let p = glue::metrics_prediction(&preds[k], &ckpt.normalisation)?;
            let truth = glue::ground_truth(windows, w)?;
            let steps = mixture_nll_per_step(&p, &truth).ok_or("no NLL")?;
            nll += steps.iter().sum::<f64>() / steps.len() as f64;
            let top = &preds[k].modes[0];
            for (h, &s) in HORIZONS.iter().enumerate() {
                let [sx, sy, rho] = top.position_covariances_m[s].map(|v| v as f64);
                let dx = (truths[k][s][0] - top.positions_m[s][0] as f64) / sx;
                let dy = (truths[k][s][1] - top.positions_m[s][1] as f64) / sy;
                d2[h].push((dx * dx + dy * dy - 2.0 * rho * dx * dy) / (1.0 - rho * rho));
            }
        }
        let cover = |h: usize, r2: f64| {
            100.0 * d2[h].iter().filter(|&&v| v <= r2).count() as f64 / d2[h].len() as f64
        };
        let name = ck
            .parent()
            .and_then(|p| p.file_name())
            .map_or_else(|| ck.display().to_string(), |n| n.to_string_lossy().into());
        println!(
            "{name:<14} {r1:>7.3} {rn:>7.3} {:>8.2} | {:>8.1}/{:>8.1} {:>8.1}/{:>8.1} {:>8.1}/{:>8.1} | {:>8.2} {:>8.2} {:>8.2}",
            nll / idx.len() as f64,
            cover(0, 1.0),
            cover(0, 4.0),
            cover(1, 1.0),
            cover(1, 4.0),
            cover(2, 1.0),
            cover(2, 4.0),
            median(d2[0].clone()),
            median(d2[1].clone()),
            median(d2[2].clone()),
        );
    }
    if let Some(stats) = first_norm {
        let train_dir = ridge_from.unwrap_or(data.clone());
        let tr = Dataset::load_splits(&train_dir, &[Split::Train]).map_err(|e| e.to_string())?;
        let fit_idx = glue::subset(tr.train.len(), Some(20_000));
        let tr_norm = stats.normalised(&tr.train.inputs);
        let x: Vec<Vec<f64>> = fit_idx
            .iter()
            .map(|&w| ridge_features(&tr.train, &tr_norm, w))
            .collect();
        let y: Vec<Vec<f64>> = fit_idx
            .iter()
            .map(|&w| truth_positions(&tr.train, w).concat())
            .collect();
        let beta = ridge_fit(&x, &y, 1.0);
        let te_norm = stats.normalised(&windows.inputs);
        let linear = rmse(&|k| {
            let f = ridge_features(windows, &te_norm, idx[k]);
            (0..tp)
                .map(|s| {
                    let mut p = [0.0f64; 2];
                    for (ch, v) in p.iter_mut().enumerate() {
                        *v = f.iter().zip(&beta).map(|(x, b)| x * b[s * 2 + ch]).sum();
                    }
                    p
                })
                .collect()
        });
        println!("{:<14} {linear:>7.3}", "Linear");
    }
    Ok(())
}
