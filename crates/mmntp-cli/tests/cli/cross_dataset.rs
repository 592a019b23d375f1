//! A checkpoint used on data other than its training data: `mmntp evaluate` and `mmntp predict`
//! must normalise every input with the checkpoint's statistics (issue 12 item 1). Checked
//! against an independent answer: each window predicted on its own through `Predictor`, its raw
//! features normalised here by hand.
//!
//! The checkpoint holds random weights (no training: the normalisation is under test, not the
//! model) and the statistics of a dataset simulated with 4 m lanes and free flow; it is
//! scored on a dataset simulated with 3.5 m lanes, two lanes and a 25 m/s limit, whose
//! statistics differ (lane width is constant in both, at different values).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use mmntp_cli::glue;
use mmntp_data::{prepare, Dataset, PrepareConfig, SimulationConfig, WindowSet, FEATURES};
use mmntp_metrics::{evaluate, Convention, EvalConfig, Position, Results};
use mmntp_nn::{save_checkpoint, Checkpoint, ModelConfig, Normalisation, ParamStore, Predictor};

use crate::common;
use common::{mmntp, s};

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    /// The other recordings (highD files) and their prepared dataset.
    other_recordings: PathBuf,
    other_dir: PathBuf,
    other: Dataset,
    /// Trained-on statistics (the first dataset's), random weights.
    checkpoint: PathBuf,
    ckpt: Checkpoint,
}

/// Simulates recording `01` into `dir` and prepares the files as written (read back, so that
/// `mmntp predict` on the files sees the same numbers as the dataset).
fn simulated(dir: &Path, config: &SimulationConfig) -> Dataset {
    mmntp_data::write_synthetic(dir, "01", config).unwrap();
    let recording = mmntp_data::read_highd(dir, "01").unwrap();
    prepare(&[recording], &PrepareConfig::default()).unwrap()
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let own = simulated(
            &root.join("own"),
            &SimulationConfig {
                seed: 5,
                minutes: 1.5,
                ..SimulationConfig::default()
            },
        );
        let other_recordings = root.join("other");
        let other = simulated(
            &other_recordings,
            &SimulationConfig {
                seed: 9,
                minutes: 1.5,
                lanes_per_direction: 2,
                lane_width: 3.5,
                speed_limit: Some(25.0),
                ..SimulationConfig::default()
            },
        );
        let other_dir = root.join("other_dataset");
        other.save(&other_dir).unwrap();
        let config = ModelConfig {
            d_model: 16,
            heads: 2,
            ff: 16,
            man_hidden: 16,
            modes: 3,
            ..ModelConfig::small()
        };
        let checkpoint = root.join("own.safetensors");
        save_checkpoint(
            &checkpoint,
            &config,
            &glue::normalisation(&own.statistics),
            &ParamStore::init(&config, 11),
        )
        .unwrap();
        let ckpt = mmntp_nn::load_checkpoint(&checkpoint).unwrap();
        Fixture {
            _dir: dir,
            root,
            other_recordings,
            other_dir,
            other,
            checkpoint,
            ckpt,
        }
    })
}

/// Min-max normalisation written out here, independently of the data crate and the glue: a
/// channel constant in training (`max == min`) is 0.
fn by_hand(x: f32, min: f32, max: f32) -> f32 {
    if max > min {
        (x - min) / (max - min)
    } else {
        0.0
    }
}

/// Window `w`'s model inputs normalised by hand with `norm`.
fn inputs_by_hand(windows: &WindowSet, w: usize, norm: &Normalisation) -> (Vec<f32>, [f32; 2]) {
    let raw = windows.input(w);
    assert_eq!(raw.len(), windows.observed * FEATURES);
    let inputs = raw
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            by_hand(
                x,
                norm.input_min[i % FEATURES],
                norm.input_max[i % FEATURES],
            )
        })
        .collect();
    let h = windows.history(w);
    let (dl, dg) = (h[h.len() - 2], h[h.len() - 1]);
    let last = [
        by_hand(dl, norm.target_min[0], norm.target_max[0]),
        by_hand(dg, norm.target_min[1], norm.target_max[1]),
    ];
    (inputs, last)
}

/// Windows scored by the evaluate runs below (evenly spaced, as `--max-samples` picks them).
const SAMPLES: usize = 60;

fn scored(n: usize) -> Vec<usize> {
    let k = SAMPLES.min(n);
    (0..k).map(|i| i * n / k).collect()
}

/// minRMSE-1 (cumulative) and meanNLL per horizon of `ckpt` on windows `indices` of `windows`,
/// each window predicted alone from `inputs(w)`.
fn one_by_one(
    ckpt: &Checkpoint,
    windows: &WindowSet,
    indices: &[usize],
    inputs: impl Fn(usize) -> (Vec<f32>, [f32; 2]),
) -> (Vec<f64>, Vec<f64>) {
    let predictor = Predictor::new(ckpt, 1);
    let mut preds = Vec::new();
    let mut truths = Vec::new();
    for &w in indices {
        let (x, last) = inputs(w);
        let p = predictor.predict(&x, &[last]).unwrap();
        assert_eq!(p.len(), 1);
        preds.push(glue::metrics_prediction(&p[0], &ckpt.normalisation).unwrap());
        truths.push(glue::ground_truth(windows, w).unwrap());
    }
    let e = evaluate("M", &preds, &truths, &EvalConfig::default()).unwrap();
    (
        e.min_rmse(Convention::Cumulative, 1).unwrap().to_vec(),
        e.mean_nll.unwrap(),
    )
}

fn row(results: &Results, table: &str, k: Option<usize>, c: Option<Convention>) -> Vec<f64> {
    let name = glue::model_name(&fixture().ckpt.config);
    results
        .find(table, &name, k, c)
        .unwrap_or_else(|| panic!("no {table} row for {name}"))
        .value
        .clone()
}

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
            "{what}: {a:?} vs {b:?}"
        );
    }
}

#[test]
fn the_two_datasets_have_different_statistics() {
    let f = fixture();
    let own = &f.ckpt.normalisation;
    let other = &f.other.statistics;
    // Lane width (feature 2) is constant in both, at 4.0 and 3.5 m.
    assert_eq!(own.input_min[2], own.input_max[2]);
    assert_eq!(other.input_min[2], other.input_max[2]);
    assert!((own.input_min[2] - other.input_min[2]).abs() > 0.4);
    let differing = (0..FEATURES)
        .filter(|&i| {
            own.input_min[i] != other.input_min[i] || own.input_max[i] != other.input_max[i]
        })
        .count();
    assert!(differing >= 5, "only {differing} features differ");
}

#[test]
fn evaluate_on_other_data_equals_predicting_each_window_alone() {
    let f = fixture();
    let test = &f.other.test;
    assert!(test.len() >= SAMPLES, "{} test windows", test.len());
    let json = f.root.join("eval_other.json");
    let out = mmntp(&[
        "evaluate",
        "--data",
        s(&f.other_dir),
        "--checkpoint",
        s(&f.checkpoint),
        "--max-samples",
        &SAMPLES.to_string(),
        "--threads",
        "1",
        "--json",
        s(&json),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let results = Results::from_json(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rmse = row(&results, "minRMSE", Some(1), Some(Convention::Cumulative));
    let nll = row(&results, "meanNLL", None, None);

    let indices = scored(test.len());
    let norm = &f.ckpt.normalisation;
    let (want_rmse, want_nll) =
        one_by_one(&f.ckpt, test, &indices, |w| inputs_by_hand(test, w, norm));
    close(&rmse, &want_rmse, "minRMSE-1");
    close(&nll, &want_nll, "meanNLL");

    // The test can fail: inputs normalised with the scored dataset's own statistics (what
    // `evaluate` did before) give other numbers.
    let theirs = glue::normalisation(&f.other.statistics);
    let (mixed, _) = one_by_one(&f.ckpt, test, &indices, |w| {
        inputs_by_hand(test, w, &theirs)
    });
    assert_eq!(mixed.len(), want_rmse.len());
    let gap = mixed
        .iter()
        .zip(&want_rmse)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        gap > 1e-3,
        "the two normalisations agree: {mixed:?} vs {want_rmse:?}"
    );
}

#[test]
fn evaluate_on_recordings_scores_every_window_of_them() {
    let f = fixture();
    // `--format` scores every window of the recordings, no split: as many windows as the
    // three splits of an unbalanced preparation hold together.
    let unbalanced = prepare(
        &[mmntp_data::read_highd(&f.other_recordings, "01").unwrap()],
        &PrepareConfig {
            split: mmntp_data::SplitConfig {
                balance: false,
                ..Default::default()
            },
            ..Default::default()
        },
    )
    .unwrap();
    let all = unbalanced.train.len() + unbalanced.val.len() + unbalanced.test.len();
    let every = mmntp_data::dataset::windows_of(
        &[mmntp_data::read_highd(&f.other_recordings, "01").unwrap()],
        &mmntp_data::WindowConfig::default(),
    )
    .unwrap();
    assert_eq!(every.len(), all);
    let out_dir = f.root.join("eval_recordings");
    let out = mmntp(&[
        "evaluate",
        "--format",
        "highd",
        s(&f.other_recordings),
        "--checkpoint",
        s(&f.checkpoint),
        "--max-samples",
        &SAMPLES.to_string(),
        "--threads",
        "1",
        "--set",
        "other-highway",
        "--out",
        s(&out_dir),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(out_dir.join("tables.txt")).unwrap();
    assert!(
        text.starts_with("set other-highway: every window of 1 recordings"),
        "{}",
        &text[..text.len().min(200)]
    );
    assert!(
        text.contains(&format!(": {SAMPLES} windows")),
        "{}",
        &text[..200]
    );
    let json = std::fs::read_to_string(out_dir.join("results.json")).unwrap();
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    let rows = value["rows"].as_array().unwrap();
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|r| r["set"] == "other-highway"));
    let results = Results::from_json(&json).unwrap();
    let rmse = row(&results, "minRMSE", Some(1), Some(Convention::Cumulative));
    let norm = &f.ckpt.normalisation;
    let indices = scored(every.len());
    let (want, _) = one_by_one(&f.ckpt, &every, &indices, |w| {
        inputs_by_hand(&every, w, norm)
    });
    close(&rmse, &want, "minRMSE-1 on the recordings");
}

/// `mmntp predict --checkpoint CK --format highd OTHER --frame F --vehicle V` into `name` in
/// the fixture's folder, its JSON.
fn predict_at(checkpoint: &Path, vehicle: u32, frame: i64, name: &str) -> serde_json::Value {
    let f = fixture();
    let file = f.root.join(name);
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(checkpoint),
        "--format",
        "highd",
        s(&f.other_recordings),
        "--frame",
        &frame.to_string(),
        "--vehicle",
        &vehicle.to_string(),
        "--out",
        s(&file),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap()
}

#[test]
fn predict_at_a_window_equals_the_prediction_of_that_window() {
    let f = fixture();
    let test = &f.other.test;
    let norm = &f.ckpt.normalisation;
    let predictor = Predictor::new(&f.ckpt, 1);
    let mut checked = 0;
    for w in scored(test.len()).into_iter().step_by(20) {
        let (vehicle, frame) = (test.track_id[w], test.last_observed_frame[w]);
        let json = predict_at(&f.checkpoint, vehicle, frame, &format!("predict_{w}.json"));
        let vehicles = json["vehicles"].as_array().unwrap();
        assert_eq!(vehicles.len(), 1);
        assert_eq!(vehicles[0]["vehicle"], vehicle);
        let modes = vehicles[0]["modes"].as_array().unwrap();
        let (x, last) = inputs_by_hand(test, w, norm);
        let want = &predictor.predict(&x, &[last]).unwrap()[0];
        assert_eq!(modes.len(), want.modes.len());
        for (got, want) in modes.iter().zip(&want.modes) {
            assert_eq!(got["output_index"], want.mode);
            let p = got["probability"].as_f64().unwrap();
            assert!(
                (p - want.probability as f64).abs() < 1e-5,
                "window {w}: probability {p} vs {}",
                want.probability
            );
            let positions = got["positions_road_m"].as_array().unwrap();
            assert_eq!(positions.len(), want.positions_m.len());
            for (p, q) in positions.iter().zip(&want.positions_m) {
                for c in 0..2 {
                    let (a, b) = (p[c].as_f64().unwrap(), q[c] as f64);
                    assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
        checked += 1;
    }
    assert!(checked >= 3, "{checked} windows checked");
}

/// The other recordings' highD file's own velocity columns: `(xVelocity, yVelocity)` by
/// `(id, frame)`.
fn file_velocities() -> std::collections::HashMap<(u32, i64), [f64; 2]> {
    let text = std::fs::read_to_string(fixture().other_recordings.join("01_tracks.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (fc, ic, vx, vy) = (col("frame"), col("id"), col("xVelocity"), col("yVelocity"));
    lines
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (
                (c[ic].parse().unwrap(), c[fc].parse().unwrap()),
                [c[vx].parse().unwrap(), c[vy].parse().unwrap()],
            )
        })
        .collect()
}

/// The decoder input of a velocity-anchored model for `vehicle` at `frame`, m per 0.2 s
/// `[lat, long]`, from the file's velocity: towards +x the driver's left is -y (highD's y
/// points down), towards -x it is +y.
fn velocity_anchor(
    velocity: &std::collections::HashMap<(u32, i64), [f64; 2]>,
    vehicle: u32,
    frame: i64,
) -> [f32; 2] {
    let [x_velocity, y_velocity] = velocity[&(vehicle, frame)];
    let sign = if x_velocity > 0.0 { -1.0 } else { 1.0 };
    [
        (sign * y_velocity * 0.2) as f32,
        (x_velocity.abs() * 0.2) as f32,
    ]
}

/// A checkpoint with `anchor = "velocity"`: its decoder input is the recorded velocity at the
/// last observed step times 0.2 s, read here from the highD file itself (`xVelocity` and
/// `yVelocity` of that vehicle at that frame; the simulated carriageway drives towards +x or
/// -x, so the longitudinal speed is |xVelocity| and the lateral one `yVelocity` with the
/// driving direction's sign), not from the data crate. `predict --frame --vehicle`,
/// `evaluate`'s inputs and the trainer's samples must all use it.
#[test]
fn a_velocity_anchored_checkpoint_takes_the_recorded_velocity_everywhere() {
    let f = fixture();
    let config = mmntp_nn::ModelConfig {
        anchor: mmntp_nn::Anchor::Velocity,
        ..f.ckpt.config.clone()
    };
    let path = f.root.join("velocity_anchor.safetensors");
    save_checkpoint(&path, &config, &f.ckpt.normalisation, &f.ckpt.params).unwrap();
    let ckpt = mmntp_nn::load_checkpoint(&path).unwrap();
    assert_eq!(ckpt.config.anchor, mmntp_nn::Anchor::Velocity);
    let norm = &ckpt.normalisation;
    let predictor = Predictor::new(&ckpt, 1);
    let test = &f.other.test;
    let velocity = file_velocities();
    let mut checked = 0;
    let mut differs = 0;
    for w in scored(test.len()).into_iter().step_by(20) {
        let (vehicle, frame) = (test.track_id[w], test.last_observed_frame[w]);
        let anchor = velocity_anchor(&velocity, vehicle, frame);
        let (x, displacement) = inputs_by_hand(test, w, norm);
        let last = [
            by_hand(anchor[0], norm.target_min[0], norm.target_max[0]),
            by_hand(anchor[1], norm.target_min[1], norm.target_max[1]),
        ];
        if (last[1] - displacement[1]).abs() > 1e-4 || (last[0] - displacement[0]).abs() > 1e-4 {
            differs += 1;
        }
        // The trainer's sample.
        let sample = glue::training_sample(
            test,
            &glue::checkpoint_statistics(norm).unwrap(),
            &ckpt.config,
            None,
            w,
        )
        .unwrap();
        for c in 0..2 {
            assert!(
                (sample.history_last[c] - last[c]).abs() < 2e-4,
                "window {w}: trainer's anchor {:?} vs the file's velocity {last:?}",
                sample.history_last
            );
        }
        // evaluate's inputs.
        let (_, model_last) = glue::model_inputs(test, norm, &ckpt.config, &[w]).unwrap();
        assert!((model_last[0][1] - last[1]).abs() < 2e-4);
        // predict from the recording.
        let json = predict_at(&path, vehicle, frame, &format!("predict_velocity_{w}.json"));
        let got = &json["vehicles"][0]["modes"][0]["positions_road_m"];
        let want = &predictor.predict(&x, &[last]).unwrap()[0];
        let top = &want.modes[0].positions_m;
        let got: Vec<[f64; 2]> = got
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        assert_eq!(got.len(), top.len());
        for (a, b) in got.iter().zip(top) {
            for c in 0..2 {
                let b = b[c] as f64;
                assert!(
                    (a[c] - b).abs() < 1e-3 * (1.0 + b.abs()),
                    "window {w}: {a:?} vs {b}"
                );
            }
        }
        checked += 1;
    }
    assert!(checked >= 3, "{checked} windows checked");
    // The test can fail: the velocity differs from the last displacement somewhere.
    assert!(
        differs > 0,
        "the anchors never differ: the test could not tell them apart"
    );
}

/// `distances = "proximity"`: the three longitudinal gaps enter as `10 / (10 + d)`, min-max
/// normalised over the proximities of the checkpoint's range (written out here); every other
/// feature as before. The trainer's samples and evaluate's inputs agree with it.
#[test]
fn proximity_distances_are_normalised_proximities_of_the_gaps() {
    let f = fixture();
    let config = mmntp_nn::ModelConfig {
        distances: mmntp_nn::Distances::Proximity,
        ..f.ckpt.config.clone()
    };
    let norm = &f.ckpt.normalisation;
    let stats = glue::checkpoint_statistics(norm).unwrap();
    let test = &f.other.test;
    let long_gaps = [3, 4, 5]; // long_dist_pv, long_dist_rpv, long_dist_fv (SPEC's order)
    for (i, name) in mmntp_data::FEATURE_NAMES.iter().enumerate() {
        assert_eq!(
            name.starts_with("long_dist"),
            long_gaps.contains(&i),
            "{name}"
        );
    }
    let p = |d: f32| 10.0 / (10.0 + d.max(0.0));
    let mut changed = 0;
    for w in scored(test.len()).into_iter().step_by(10) {
        let (plain, _) = inputs_by_hand(test, w, norm);
        let raw = test.input(w);
        let want: Vec<f32> = plain
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let feature = i % FEATURES;
                if long_gaps.contains(&feature) {
                    let (lo, hi) = (p(norm.input_max[feature]), p(norm.input_min[feature]));
                    by_hand(p(raw[i]), lo, hi)
                } else {
                    x
                }
            })
            .collect();
        changed += want
            .iter()
            .zip(&plain)
            .filter(|(a, b)| (*a - *b).abs() > 1e-3)
            .count();
        let sample = glue::training_sample(test, &stats, &config, None, w).unwrap();
        let (inputs, _) = glue::model_inputs(test, norm, &config, &[w]).unwrap();
        assert_eq!(sample.inputs.len(), want.len());
        for (k, ((a, b), c)) in sample.inputs.iter().zip(&inputs).zip(&want).enumerate() {
            assert!(
                (a - c).abs() < 1e-5 && (b - c).abs() < 1e-5,
                "window {w} input {k}: {a} {b} vs {c}"
            );
        }
    }
    assert!(
        changed > 0,
        "proximity never changed an input: the test could not fail"
    );
}

/// A linear baseline fitted on the other dataset's training split (no validation windows).
fn fitted_baseline() -> mmntp_metrics::LinearBaseline {
    let train = &fixture().other.train;
    mmntp_metrics::LinearBaseline::fit(
        glue::linear_layout(train),
        &[1.0],
        train.len(),
        |w| glue::linear_sample(train, w),
        0,
        |_| unreachable!("no validation windows"),
    )
    .unwrap()
}

/// `prior = "linear"`: every predicted position is the network's plus the linear baseline's
/// position less `(t + 1)` anchors, and the trainer's targets are the true displacements less
/// the baseline's per-step displacement plus the anchor. Checked against the same weights
/// without the prior, the baseline's own `predict` and the anchor from the highD file's
/// velocity, on the three paths: `predict --frame` from the recording, `evaluate`'s
/// [`glue::Forecaster`] on dataset windows, and the trainer's samples.
#[test]
fn a_linear_prior_adds_the_baseline_less_the_anchor_on_every_path() {
    let f = fixture();
    let baseline = fitted_baseline();
    let base_config = mmntp_nn::ModelConfig {
        anchor: mmntp_nn::Anchor::Velocity,
        ..f.ckpt.config.clone()
    };
    let config = mmntp_nn::ModelConfig {
        prior: mmntp_nn::Prior::Linear,
        ..base_config.clone()
    };
    let norm = &f.ckpt.normalisation;
    // The prior must be stored exactly when the config names one.
    let path = f.root.join("linear_prior.safetensors");
    assert!(save_checkpoint(&path, &config, norm, &f.ckpt.params).is_err());
    let json = baseline.to_json().unwrap();
    mmntp_nn::save_checkpoint_with_prior(&path, &config, norm, Some(&json), &f.ckpt.params)
        .unwrap();
    let ckpt = mmntp_nn::load_checkpoint(&path).unwrap();
    assert_eq!(ckpt.prior.as_deref(), Some(json.as_str()));
    let base = Checkpoint {
        config: base_config,
        prior: None,
        ..ckpt.clone()
    };
    let predictor = Predictor::new(&base, 1);
    let forecaster = glue::Forecaster::new(&ckpt, 1).unwrap();
    let stats = glue::checkpoint_statistics(norm).unwrap();
    let velocity = file_velocities();
    let test = &f.other.test;
    let mut checked = 0;
    let mut offset = 0.0f64;
    for w in scored(test.len()).into_iter().step_by(20) {
        let (vehicle, frame) = (test.track_id[w], test.last_observed_frame[w]);
        let anchor = velocity_anchor(&velocity, vehicle, frame);
        let (x, _) = inputs_by_hand(test, w, norm);
        let last = [
            by_hand(anchor[0], norm.target_min[0], norm.target_max[0]),
            by_hand(anchor[1], norm.target_min[1], norm.target_max[1]),
        ];
        let network = &predictor.predict(&x, &[last]).unwrap()[0];
        let linear = baseline
            .predict_positions(glue::linear_window(test, w))
            .unwrap();
        let want: Vec<Vec<[f64; 2]>> = network
            .modes
            .iter()
            .map(|m| {
                m.positions_m
                    .iter()
                    .zip(&linear)
                    .enumerate()
                    .map(|(t, (p, l))| {
                        let k = (t + 1) as f64;
                        [
                            p[0] as f64 + l.lat - k * anchor[0] as f64,
                            p[1] as f64 + l.long - k * anchor[1] as f64,
                        ]
                    })
                    .collect()
            })
            .collect();
        // The test can fail: the prior moves the positions by more than the tolerance.
        for (t, l) in linear.iter().enumerate() {
            let k = (t + 1) as f64;
            offset = offset.max((l.long - k * anchor[1] as f64).abs());
        }
        let near = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() < 2e-3 * (1.0 + b.abs()),
                "window {w}, {what}: {a} vs {b}"
            )
        };
        // evaluate's path.
        let ours = &forecaster.predict_windows(test, &[w]).unwrap()[0];
        assert_eq!(ours.modes.len(), want.len());
        for (m, want) in ours.modes.iter().zip(&want) {
            assert_eq!(m.positions_m.len(), want.len());
            for (p, q) in m.positions_m.iter().zip(want) {
                near(p[0] as f64, q[0], "evaluate lat");
                near(p[1] as f64, q[1], "evaluate long");
            }
        }
        // predict from the recording.
        let json = predict_at(&path, vehicle, frame, &format!("predict_prior_{w}.json"));
        let modes = json["vehicles"][0]["modes"].as_array().unwrap();
        assert_eq!(modes.len(), want.len());
        for (got, want) in modes.iter().zip(&want) {
            let got = got["positions_road_m"].as_array().unwrap();
            for (p, q) in got.iter().zip(want) {
                near(p[0].as_f64().unwrap(), q[0], "predict lat");
                near(p[1].as_f64().unwrap(), q[1], "predict long");
            }
        }
        // The trainer's targets.
        let sample = glue::training_sample(test, &stats, &ckpt.config, Some(&baseline), w).unwrap();
        let mut previous = Position::new(0.0, 0.0);
        assert_eq!(test.target(w).len(), 2 * linear.len());
        for (t, (d, l)) in test.target(w).chunks_exact(2).zip(&linear).enumerate() {
            let residual = [
                d[0] as f64 - (l.lat - previous.lat) + anchor[0] as f64,
                d[1] as f64 - (l.long - previous.long) + anchor[1] as f64,
            ];
            previous = *l;
            for (c, &r) in residual.iter().enumerate() {
                let want = by_hand(r as f32, norm.target_min[c], norm.target_max[c]);
                near(sample.targets[2 * t + c] as f64, want as f64, "target");
            }
        }
        checked += 1;
    }
    assert!(checked >= 3, "{checked} windows checked");
    assert!(
        offset > 0.5,
        "the prior moved no position by more than {offset} m"
    );
}

/// A model with a linear prior (position form, `cv_residual`) whose heads' mean outputs are 0
/// predicts the anchor at every step, so with the prior added its every mode is the
/// baseline's own prediction, checked against `LinearBaseline::predict_positions`.
#[test]
fn a_linear_prior_model_whose_heads_output_zero_predicts_the_baseline() {
    let f = fixture();
    let baseline = fitted_baseline();
    let config = mmntp_nn::ModelConfig {
        traj_nll: mmntp_nn::TrajNll::Position,
        cv_residual: true,
        anchor: mmntp_nn::Anchor::Velocity,
        prior: mmntp_nn::Prior::Linear,
        ..f.ckpt.config.clone()
    };
    // The heads' output channels 0 and 1 are the two mean displacements (SPEC section 7).
    let mut params = ParamStore::init(&config, 4);
    for p in params.iter_mut() {
        if p.name.ends_with("_trajectory_fc.weight") {
            let width = p.shape[1];
            p.data[..2 * width].fill(0.0);
        } else if p.name.ends_with("_trajectory_fc.bias") {
            p.data[..2].fill(0.0);
        }
    }
    let ckpt = Checkpoint {
        config: config.clone(),
        params,
        prior: Some(baseline.to_json().unwrap()),
        ..f.ckpt.clone()
    };
    let test = &f.other.test;
    let indices = scored(test.len());
    let predictions = glue::Forecaster::new(&ckpt, 1)
        .unwrap()
        .predict_windows(test, &indices)
        .unwrap();
    let mut furthest = 0.0f64;
    assert_eq!(predictions.len(), indices.len());
    for (p, &w) in predictions.iter().zip(&indices) {
        let want = baseline
            .predict_positions(glue::linear_window(test, w))
            .unwrap();
        assert_eq!(p.modes.len(), config.modes);
        for m in &p.modes {
            assert_eq!(m.positions_m.len(), want.len());
            for (a, b) in m.positions_m.iter().zip(&want) {
                assert!(
                    (a[0] as f64 - b.lat).abs() < 1e-3 && (a[1] as f64 - b.long).abs() < 1e-3,
                    "window {w}: {a:?} vs {b:?}"
                );
                furthest = furthest.max(b.long.abs());
            }
        }
    }
    assert!(
        furthest > 10.0,
        "the baseline predicted no motion ({furthest} m)"
    );
}

/// `predict --windows FILE` on a checkpoint with a linear prior: with `histories` it gives the
/// positions of `evaluate`'s path for the same windows; without them, or with `--raw`, it
/// fails naming what is missing.
#[test]
fn a_windows_file_needs_histories_for_a_linear_prior() {
    let f = fixture();
    let baseline = fitted_baseline();
    let config = mmntp_nn::ModelConfig {
        prior: mmntp_nn::Prior::Linear,
        ..f.ckpt.config.clone()
    };
    let path = f.root.join("windows_prior.safetensors");
    let json = baseline.to_json().unwrap();
    mmntp_nn::save_checkpoint_with_prior(
        &path,
        &config,
        &f.ckpt.normalisation,
        Some(&json),
        &f.ckpt.params,
    )
    .unwrap();
    let ckpt = mmntp_nn::load_checkpoint(&path).unwrap();
    let test = &f.other.test;
    let indices: Vec<usize> = scored(test.len()).into_iter().step_by(15).collect();
    let rows = |width: usize, data: &[f32]| -> Vec<Vec<f32>> {
        data.chunks_exact(width).map(<[f32]>::to_vec).collect()
    };
    let windows: Vec<_> = indices
        .iter()
        .map(|&w| rows(FEATURES, test.input(w)))
        .collect();
    let last: Vec<[f32; 2]> = indices
        .iter()
        .map(|&w| glue::anchor_displacement(config.anchor, test, w))
        .collect();
    let histories: Vec<_> = indices.iter().map(|&w| rows(2, test.history(w))).collect();
    let run = |name: &str, body: serde_json::Value, raw: bool| {
        let input = f.root.join(format!("{name}.json"));
        std::fs::write(&input, body.to_string()).unwrap();
        let out = f.root.join(format!("{name}.out.json"));
        let mut args = vec![
            "predict",
            "--checkpoint",
            s(&path),
            "--windows",
            s(&input),
            "--out",
            s(&out),
        ];
        if raw {
            args.push("--raw");
        }
        let result = mmntp(&args);
        (result, out)
    };
    let (result, out) = run(
        "prior_windows",
        serde_json::json!({ "windows": windows, "last_displacements": last, "histories": histories }),
        false,
    );
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let want = glue::Forecaster::new(&ckpt, 1)
        .unwrap()
        .predict_windows(test, &indices)
        .unwrap();
    let records = got["predictions"].as_array().unwrap();
    assert_eq!(records.len(), want.len());
    for (record, want) in records.iter().zip(&want) {
        let modes = record["positions_m"].as_array().unwrap();
        assert_eq!(modes.len(), want.modes.len());
        for (got, want) in modes.iter().zip(&want.modes) {
            for (p, q) in got.as_array().unwrap().iter().zip(&want.positions_m) {
                for c in 0..2 {
                    let (a, b) = (p[c].as_f64().unwrap(), q[c] as f64);
                    assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
                }
            }
        }
    }
    let (result, _) = run(
        "prior_windows_no_history",
        serde_json::json!({ "windows": windows, "last_displacements": last }),
        false,
    );
    assert!(!result.status.success());
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("history"), "{err}");
    let (result, _) = run(
        "prior_windows_raw",
        serde_json::json!({ "windows": windows, "last_displacements": last, "histories": histories }),
        true,
    );
    assert!(!result.status.success());
    let err = String::from_utf8_lossy(&result.stderr);
    assert!(err.contains("--raw"), "{err}");
}

/// The trainer's early-stopping number (`mmntp_nn::train::min_rmse_1`, minRMSE-1 over the
/// 5 s horizon) is mmntp-metrics' cumulative minRMSE-1 at 5 s on the same windows: two crates,
/// one definition. The windows are the other dataset's, normalised with the checkpoint's
/// statistics, as the trainer's validation samples are.
#[test]
fn the_trainers_validation_metric_is_the_metrics_crates_min_rmse_1() {
    let f = fixture();
    let windows = &f.other.test;
    let indices = scored(windows.len());
    assert!(indices.len() >= 30, "{} windows", indices.len());
    let stats = glue::checkpoint_statistics(&f.ckpt.normalisation).unwrap();
    let samples: Vec<_> = indices
        .iter()
        .map(|&w| glue::training_sample(windows, &stats, &f.ckpt.config, None, w).unwrap())
        .collect();
    let trainer =
        mmntp_nn::train::min_rmse_1(&Predictor::new(&f.ckpt, 1), &f.ckpt.normalisation, &samples)
            .unwrap() as f64;
    let (metrics, _) = one_by_one(&f.ckpt, windows, &indices, |w| {
        inputs_by_hand(windows, w, &f.ckpt.normalisation)
    });
    assert_eq!(EvalConfig::default().horizons_s.last(), Some(&5.0));
    let at_5s = *metrics.last().unwrap();
    assert!(at_5s > 0.1, "{at_5s}");
    assert!(
        (trainer - at_5s).abs() <= 1e-4 * at_5s,
        "trainer {trainer} m, mmntp-metrics {at_5s} m"
    );
}
