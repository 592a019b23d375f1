//! `mmntp evaluate --predictions`: mmntp's own predictions exported to the prediction file
//! (NPZ and JSON) are scored to the numbers `--checkpoint` gives, and `--per-sample` rows
//! agree with the tables' means.

use crate::common;

use common::{mmntp, s, tiny_run};
use mmntp_cli::predictions::PredictionArrays;
use mmntp_metrics::Results;

fn results(path: &std::path::Path) -> Results {
    Results::from_json(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Every row of `a` for model `x` equals the row of `b` for model `y` (values within
/// `rel`, everything else exactly).
fn same_rows(r: &Results, x: &str, y: &str, rel: f64) {
    let of = |m: &str| -> Vec<_> { r.rows.iter().filter(|row| row.model == m).collect() };
    let (a, b) = (of(x), of(y));
    assert!(a.len() > 20, "{x}: {} rows", a.len());
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(&b) {
        assert_eq!(
            (
                &p.table,
                p.k,
                p.convention,
                p.manoeuvre,
                &p.test_set,
                p.sigma
            ),
            (
                &q.table,
                q.k,
                q.convention,
                q.manoeuvre,
                &q.test_set,
                q.sigma
            )
        );
        assert_eq!(p.n_samples, q.n_samples);
        assert_eq!(p.value.len(), q.value.len());
        for (u, v) in p.value.iter().zip(&q.value) {
            let ok = (u.is_nan() && v.is_nan()) || (u - v).abs() <= rel * u.abs().max(1e-12);
            assert!(ok, "{} {:?}: {x} {u} vs {y} {v}", p.table, p.k);
        }
    }
}

#[test]
fn exported_predictions_score_as_the_checkpoint() {
    let run = tiny_run(11);
    let dir = run.root.clone();
    // mmntp's predictions of the test split, as `evaluate` makes them.
    let dataset =
        mmntp_data::Dataset::load_splits(&run.dataset, &[mmntp_data::Split::Test]).unwrap();
    let test = &dataset.test;
    let ckpt = mmntp_nn::load_checkpoint(&run.checkpoint).unwrap();
    let indices: Vec<usize> = (0..test.len()).collect();
    let (flat, last) =
        mmntp_cli::glue::model_inputs(test, &ckpt.normalisation, &ckpt.config, &indices).unwrap();
    let preds = mmntp_nn::Predictor::new(&ckpt, 1)
        .predict(&flat, &last)
        .unwrap();
    let mut arrays = PredictionArrays::from_model(&preds).unwrap();
    let npz = dir.join("exported.npz");
    let file = std::fs::File::create(&npz).unwrap();
    arrays.write_npz(file).unwrap();
    // The JSON form with its rows reversed and `windows` saying so.
    arrays.model = Some("FromJson".into());
    let n = arrays.samples;
    let reverse =
        |v: &[f64], k: usize| -> Vec<f64> { v.chunks(k).rev().flatten().copied().collect() };
    let m = arrays.modes;
    let t = arrays.steps;
    let reversed = PredictionArrays {
        windows: Some((0..n).rev().collect()),
        probabilities: reverse(&arrays.probabilities, m),
        means: reverse(&arrays.means, m * t * 2),
        covariances: arrays.covariances.as_ref().map(|c| reverse(c, m * t * 4)),
        manoeuvres: arrays
            .manoeuvres
            .as_ref()
            .map(|l| l.chunks(m * t).rev().flatten().copied().collect()),
        ..arrays.clone()
    };
    let json = dir.join("exported.json");
    std::fs::write(&json, reversed.to_json().unwrap()).unwrap();

    let both = dir.join("both.json");
    let per_sample = dir.join("per-sample.csv");
    let out = mmntp(&[
        "evaluate",
        "--data",
        s(&run.dataset),
        "--checkpoint",
        s(&run.checkpoint),
        "--predictions",
        s(&npz),
        s(&json),
        "--json",
        s(&both),
        "--per-sample",
        s(&per_sample),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("exported") && text.contains("FromJson"),
        "{text}"
    );
    let r = results(&both);
    let model = r
        .rows
        .iter()
        .map(|row| row.model.clone())
        .find(|m| m != "CV" && m != "exported" && m != "FromJson")
        .expect("the checkpoint's rows");
    // The file holds the f32 outputs; only the covariance's round trip through a matrix
    // (rho = cov / (sigma sigma)) can move the last bits.
    same_rows(&r, &model, "exported", 1e-12);
    same_rows(&r, &model, "FromJson", 1e-12);

    // Per-sample rows: one per model and window; their mean min-over-modes FDE is the
    // table's minFDE-N at 5 s, computed by the metrics crate from the same predictions.
    let csv = std::fs::read_to_string(&per_sample).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], mmntp_cli::scoring::PER_SAMPLE_HEADER);
    assert_eq!(lines.len(), 1 + 4 * test.len());
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for name in ["exported", model.as_str()] {
        let fde: Vec<f64> = lines[1..]
            .iter()
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| f[0] == name)
            .map(|f| f[col("min_fde_m")].parse().unwrap())
            .collect();
        assert_eq!(fde.len(), test.len());
        let mean = fde.iter().sum::<f64>() / fde.len() as f64;
        let row = r
            .find(mmntp_metrics::results::MIN_FDE, name, Some(m), None)
            .unwrap_or_else(|| panic!("minFDE-{m} of {name}"));
        let at5 = *row.value.last().unwrap();
        assert!((mean - at5).abs() < 1e-9 * at5.max(1.0), "{mean} vs {at5}");
    }

    // A file that leaves a scored window out is refused, naming it.
    let partial = PredictionArrays {
        windows: Some(vec![0]),
        samples: 1,
        probabilities: arrays.probabilities[..m].to_vec(),
        means: arrays.means[..m * t * 2].to_vec(),
        covariances: arrays.covariances.as_ref().map(|c| c[..m * t * 4].to_vec()),
        manoeuvres: arrays.manoeuvres.as_ref().map(|l| l[..m * t].to_vec()),
        ..arrays.clone()
    };
    let bad = dir.join("partial.json");
    std::fs::write(&bad, partial.to_json().unwrap()).unwrap();
    let out = mmntp(&[
        "evaluate",
        "--data",
        s(&run.dataset),
        "--predictions",
        s(&bad),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("partial.json") && err.contains("no prediction for scored window 1"),
        "{err}"
    );
}
