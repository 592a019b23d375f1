//! The experiment commands end to end through the `mmntp` binary, on a 2-minute synthetic
//! recording and a tiny model (d 16, 2 heads, one epoch on 64 windows), plus the glue's frame
//! conventions checked against the recording itself.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use mmntp_cli::glue;
use mmntp_data::{
    prepare, Dataset, DrivingDirection, PrepareConfig, SimulationConfig, SourceFormat,
};

use crate::common;
use common::{mmntp, s, simulate_prepare_train};

const TINY_CONFIG: &str = "\
[model]
d_model = 16
heads = 2
ff = 32
man_hidden = 32
modes = 3

[training]
epochs = 1
batch_size = 16
warmup_steps = 10
threads = 1
max_train_samples = 64
max_val_samples = 32
";

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    recordings: PathBuf,
    dataset: PathBuf,
    run: PathBuf,
}

fn ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
}

/// Builds the dataset with the data crate (not the CLI's data commands) and trains the tiny
/// model once for all tests.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let recordings = root.join("recordings");
        let config = SimulationConfig {
            seed: 5,
            minutes: 2.0,
            ..SimulationConfig::default()
        };
        let trained = simulate_prepare_train(
            &root,
            &recordings,
            &config,
            TINY_CONFIG,
            &["--name", "Tiny-N3", "--seed", "3"],
        );
        let dataset = &trained.dataset;
        assert!(!dataset.train.is_empty() && !dataset.val.is_empty() && !dataset.test.is_empty());
        Fixture {
            _dir: dir,
            root,
            recordings,
            dataset: trained.dataset_dir,
            run: trained.run,
        }
    })
}

#[test]
fn train_writes_checkpoints_and_the_training_curve() {
    let f = fixture();
    for file in [
        "best.safetensors",
        "last.safetensors",
        "last.train.safetensors",
        "metrics.csv",
        "run.json",
        "linear.json",
    ] {
        assert!(f.run.join(file).is_file(), "{file} missing");
    }
    let csv = std::fs::read_to_string(f.run.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "epoch,step,train_loss,train_trajectory_nll,train_manoeuvre_loss,val_min_rmse_1_5s_m,lr,seconds"
    );
    assert_eq!(lines.len(), 2, "one epoch, one row: {csv}");
    let cells: Vec<f64> = lines[1].split(',').map(|c| c.parse().unwrap()).collect();
    assert_eq!(cells.len(), 8, "{csv}");
    // 64 windows in batches of 16: 4 optimiser steps in epoch 1.
    assert_eq!((cells[0], cells[1]), (1.0, 4.0));
    assert!(cells[2].is_finite() && cells[5] > 0.0 && cells[6] > 0.0);
    // The parts: a cross-entropy sum is positive, and the two add up to the loss.
    let (total, trajectory, manoeuvre) = (cells[2], cells[3], cells[4]);
    assert!(manoeuvre > 0.0 && trajectory.is_finite(), "{csv}");
    assert!(
        (trajectory + manoeuvre - total).abs() <= 1e-5 * total.abs().max(1.0),
        "parts {trajectory} + {manoeuvre} against the loss {total}"
    );
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.run.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["name"], "Tiny-N3");
    assert_eq!(info["model"]["d_model"], 16);
    assert_eq!(info["model"]["heads"], 2);
    // The effective configuration, as --print-config prints it: the small preset's protocol
    // under the file's keys, with the paper's losses by default.
    assert_eq!(info["preset"], "small");
    let config = &info["config"];
    assert_eq!(config["training"]["epochs"], 1);
    assert_eq!(config["training"]["patience"], 5);
    assert_eq!(config["training"]["lr_decay"], "inverse_sqrt");
    assert_eq!(config["model"]["d_model"], 16);
    assert_eq!(config["model"]["time_loss"], "paper");
    assert_eq!(config["model"]["traj_reduction"], "sum");
    assert_eq!(config["model"]["change_time_decoding"], "reference");
}

/// `mmntp train --print-config` with these arguments: its standard output.
fn print_config(f: &Fixture, extra: &[&str]) -> String {
    let out_dir = f.root.join("print-config-run");
    let mut args = vec![
        "train",
        "--data",
        s(&f.dataset),
        "--out",
        s(&out_dir),
        "--print-config",
    ];
    args.extend_from_slice(extra);
    let out = mmntp(&args);
    ok(&out, "train --print-config");
    assert!(!out_dir.exists(), "--print-config trains nothing");
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn print_config_merges_the_preset_the_file_and_the_options() {
    let f = fixture();
    let printed = print_config(f, &["--preset", "paper"]);
    let toml: toml::Value = toml::from_str(&printed).unwrap();
    let (m, t) = (&toml["model"], &toml["training"]);
    // The paper's model and its whole protocol.
    assert_eq!(m["d_model"].as_integer(), Some(512));
    assert_eq!(m["layers"].as_integer(), Some(1));
    assert_eq!(t["epochs"].as_integer(), Some(300));
    assert_eq!(t["batch_size"].as_integer(), Some(32));
    assert_eq!(t["warmup_steps"].as_integer(), Some(75_000));
    assert_eq!(t["patience"].as_integer(), Some(300));
    assert_eq!(t["skip_validation_epochs"].as_integer(), Some(151));
    assert_eq!(t["lr"].as_float(), Some(0.001));
    assert_eq!(t["lr_decay"].as_str(), Some("inverse_sqrt"));
    assert_eq!(m["time_loss"].as_str(), Some("paper"));
    assert_eq!(m["traj_reduction"].as_str(), Some("sum"));
    assert_eq!(m["mtp_winner"].as_str(), Some("metres"));
    let exid: toml::Value = toml::from_str(&print_config(f, &["--preset", "paper-exid"])).unwrap();
    assert_eq!(exid["model"]["layers"].as_integer(), Some(2));
    // A file over the preset, options over the file.
    let file = f.root.join("print-config.toml");
    std::fs::write(
        &file,
        "[model]\ntime_loss = \"reference\"\ntraj_reduction = \"mean\"\n\
         [training]\nepochs = 9\nlr_schedule = \"reference\"\n",
    )
    .unwrap();
    let merged = print_config(
        f,
        &[
            "--preset",
            "paper",
            "--config",
            s(&file),
            "--epochs",
            "7",
            "--modes",
            "3",
        ],
    );
    let merged: toml::Value = toml::from_str(&merged).unwrap();
    assert_eq!(merged["model"]["time_loss"].as_str(), Some("reference"));
    assert_eq!(merged["model"]["traj_reduction"].as_str(), Some("mean"));
    assert_eq!(merged["model"]["modes"].as_integer(), Some(3));
    assert_eq!(merged["training"]["epochs"].as_integer(), Some(7));
    assert_eq!(merged["training"]["lr_decay"].as_str(), Some("reference"));
    assert_eq!(
        merged["training"]["warmup_steps"].as_integer(),
        Some(75_000)
    );
    // The printed file, given back to another preset, is the same configuration.
    let again = f.root.join("printed.toml");
    std::fs::write(&again, &printed).unwrap();
    let back = print_config(f, &["--preset", "small", "--config", s(&again)]);
    let body = |text: &str| {
        text.lines()
            .filter(|l| !l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(body(&back), body(&printed));
}

#[test]
fn a_run_stopped_before_its_first_validation_is_validated_at_its_end() {
    let f = fixture();
    let run = f.root.join("skip-validation-run");
    let file = f.root.join("skip-validation.toml");
    std::fs::write(
        &file,
        format!("{TINY_CONFIG}skip_validation_epochs = 5\nmax_steps = 2\n"),
    )
    .unwrap();
    let out = mmntp(&[
        "train",
        "--data",
        s(&f.dataset),
        "--out",
        s(&run),
        "--config",
        s(&file),
        "--epochs",
        "3",
    ]);
    ok(&out, "train with skipped validation");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not validated"), "{stderr}");
    assert!(stderr.contains("validated once at the end"), "{stderr}");
    assert!(run.join("best.safetensors").is_file());
}

#[test]
fn evaluate_prints_and_writes_every_table_with_every_model() {
    let f = fixture();
    let out_dir = f.root.join("eval");
    let out = mmntp(&[
        "evaluate",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.run.join("best.safetensors")),
        "--out",
        s(&out_dir),
        "--max-samples",
        "150",
        "--threads",
        "1",
    ]);
    ok(&out, "evaluate");
    let stdout = String::from_utf8(out.stdout).unwrap();
    let text = std::fs::read_to_string(out_dir.join("tables.txt")).unwrap();
    let md = std::fs::read_to_string(out_dir.join("tables.md")).unwrap();
    assert_eq!(stdout, text, "the printed tables are the saved ones");
    for table in [
        "Table I",
        "Table II",
        "Table III",
        "Table IV",
        "by manoeuvre class",
    ] {
        assert!(text.contains(table), "{table} missing from tables.txt");
        assert!(md.contains(table), "{table} missing from tables.md");
    }
    // Table I: CV has K = 1 only, the model K = 1..3, in both conventions.
    let table_i_rows = |convention_heading: &str| {
        let block = text.split(convention_heading).nth(1).unwrap();
        let block = block.split("\n\n").next().unwrap();
        block
            .lines()
            .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .map(|l| l.split_whitespace().take(2).collect::<Vec<_>>().join(" "))
            .collect::<Vec<_>>()
    };
    let expected = ["1 CV", "1 Tiny-N3", "2 Tiny-N3", "3 Tiny-N3"];
    assert_eq!(table_i_rows("cumulative:"), expected);
    assert_eq!(table_i_rows("at horizon:"), expected);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("results.json")).unwrap())
            .unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert!(!rows.is_empty());
    for row in rows {
        for key in ["table", "model", "horizon_s", "value"] {
            assert!(row.get(key).is_some(), "row without `{key}`: {row}");
        }
        assert!(["CV", "Tiny-N3"].contains(&row["model"].as_str().unwrap()));
        if row["table"] == "minRMSE" {
            assert!(["cumulative", "at_horizon"].contains(&row["convention"].as_str().unwrap()));
            assert!(row["K"].as_u64().is_some());
            assert_eq!(row["horizon_s"].as_array().unwrap().len(), 5);
        }
    }
    let has = |table: &str, model: &str| {
        rows.iter()
            .any(|r| r["table"] == table && r["model"] == model)
    };
    for table in [
        "minRMSE",
        "meanNLL",
        "maxACC",
        "div",
        "CollisionRate",
        "OffroadRate",
    ] {
        assert!(has(table, "Tiny-N3"), "no {table} row for the model");
    }
    assert!(has("minRMSE", "CV") && has("CollisionRate", "CV"));
    assert!(
        !has("meanNLL", "CV"),
        "CV has no covariances, so no meanNLL"
    );
    // Every row names its split; Table III's rows come from the validation split, as in
    // the paper, with as many samples as the val split has (up to --max-samples).
    let dataset = mmntp_data::Dataset::load(&f.dataset).unwrap();
    for row in rows {
        let split = row["split"]
            .as_str()
            .unwrap_or_else(|| panic!("no split: {row}"));
        assert!(["test", "val"].contains(&split), "{row}");
        if split == "val" {
            assert!(["minRMSE", "meanNLL"].contains(&row["table"].as_str().unwrap()));
            assert_eq!(row["n_samples"], dataset.val.len().min(150));
        } else if row.get("manoeuvre").is_none() && row.get("test_set").is_none() {
            assert_eq!(row["n_samples"], dataset.test.len().min(150), "{row}");
        }
    }
    let cv_rmse = |split: &str| {
        rows.iter()
            .find(|r| {
                r["split"] == split
                    && r["table"] == "minRMSE"
                    && r["model"] == "CV"
                    && r["convention"] == "cumulative"
            })
            .map(|r| r["value"].clone())
            .unwrap()
    };
    assert_ne!(cv_rmse("val"), cv_rmse("test"));
    assert!(has("meanNLL", "Tiny-N3"));
    let table_iii = text.lines().find(|l| l.starts_with("Table III:")).unwrap();
    assert!(table_iii.contains("on the val split"), "{table_iii}");
    // Table II's set is balanced by the reference's step rule by default.
    assert!(text.contains("manoeuvre-balanced by steps"), "{text}");
}

#[test]
fn predict_on_a_recording_gives_modes_in_image_coordinates() {
    let f = fixture();
    let out_file = f.root.join("pred.json");
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.run.join("best.safetensors")),
        "--format",
        "highd",
        s(&f.recordings.join("01_tracks.csv")),
        "--out",
        s(&out_file),
        "--threads",
        "1",
    ]);
    ok(&out, "predict");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
    let frame = json["frame"].as_i64().unwrap();
    assert_eq!(frame % 5, 0, "a 5 Hz step frame of a 25 Hz recording");
    let vehicles = json["vehicles"].as_array().unwrap();
    assert!(vehicles.len() >= 3, "{} vehicles", vehicles.len());
    for v in vehicles {
        let origin = v["origin"].as_array().unwrap();
        let (ox, oy) = (origin[0].as_f64().unwrap(), origin[1].as_f64().unwrap());
        assert_eq!(v["history"].as_array().unwrap().len(), 15);
        // Direction 1 drives towards -x: x = ox - long, y = oy + lat; direction 2 the mirror.
        let sign = if v["direction"] == 1 { 1.0 } else { -1.0 };
        let modes = v["modes"].as_array().unwrap();
        assert_eq!(modes.len(), 3);
        let probs: Vec<f64> = modes
            .iter()
            .map(|m| m["probability"].as_f64().unwrap())
            .collect();
        assert!(probs.windows(2).all(|p| p[0] >= p[1]), "sorted: {probs:?}");
        assert!((probs.iter().sum::<f64>() - 1.0).abs() < 1e-6);
        for m in modes {
            for key in ["manoeuvre_types", "change_times", "step_manoeuvres"] {
                assert!(m[key].is_array(), "mode without `{key}`");
            }
            let road = m["positions_road_m"].as_array().unwrap();
            let image = m["positions"].as_array().unwrap();
            let covs = m["covariances"].as_array().unwrap();
            assert_eq!((road.len(), image.len(), covs.len()), (25, 25, 25));
            for (r, i) in road.iter().zip(image) {
                let (lat, long) = (r[0].as_f64().unwrap(), r[1].as_f64().unwrap());
                let (x, y) = (i[0].as_f64().unwrap(), i[1].as_f64().unwrap());
                assert!((x - (ox - sign * long)).abs() < 1e-6);
                assert!((y - (oy + sign * lat)).abs() < 1e-6);
            }
            for c in covs {
                let (vxx, vxy, vyy) = (
                    c[0][0].as_f64().unwrap(),
                    c[0][1].as_f64().unwrap(),
                    c[1][1].as_f64().unwrap(),
                );
                assert!(
                    vxx > 0.0 && vyy > 0.0 && vxy * vxy < vxx * vyy,
                    "positive definite"
                );
                assert_eq!(c[1][0], c[0][1]);
            }
        }
    }
    // --vehicle keeps one vehicle.
    let first = vehicles[0]["vehicle"].as_u64().unwrap().to_string();
    let one = f.root.join("pred_one.json");
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.run.join("best.safetensors")),
        "--format",
        "highd",
        s(&f.recordings),
        "--out",
        s(&one),
        "--vehicle",
        &first,
        "--frame",
        &frame.to_string(),
    ]);
    ok(&out, "predict --vehicle");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&one).unwrap()).unwrap();
    assert_eq!(json["vehicles"].as_array().unwrap().len(), 1);
}

fn parse_svg(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    text
}

#[test]
fn plots_are_svg_files() {
    let f = fixture();
    let curve = f.root.join("curve.svg");
    ok(
        &mmntp(&["plot", "training", s(&f.run), "--out", s(&curve)]),
        "plot training",
    );
    // One epoch: one marker per panel (loss, validation), no line yet, and the ring of the
    // best epoch (the only one) on the validation panel.
    let text = parse_svg(&curve);
    assert_eq!(text.matches("<circle").count(), 3);
    assert!(text.contains("best: epoch 1,"), "{text}");
    let scenes = f.root.join("scenes");
    ok(
        &mmntp(&[
            "plot",
            "scene",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.run.join("best.safetensors")),
            "--count",
            "2",
            "--out",
            s(&scenes),
        ]),
        "plot scene --count",
    );
    let files: Vec<_> = std::fs::read_dir(&scenes).unwrap().collect();
    assert_eq!(files.len(), 2);
    for file in files {
        let text = parse_svg(&file.unwrap().path());
        // Three modes with 1- and 2-sigma ellipses at 1..5 s, the TV box and the probabilities.
        assert_eq!(text.matches(r#"<ellipse class="sigma1""#).count(), 15);
        assert_eq!(text.matches(r#"<ellipse class="sigma2""#).count(), 15);
        assert!(text.contains('%'));
    }
    let one = f.root.join("one.svg");
    ok(
        &mmntp(&[
            "plot",
            "scene",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.run.join("best.safetensors")),
            "--index",
            "0",
            "--out",
            s(&one),
        ]),
        "plot scene --index",
    );
    parse_svg(&one);
}

#[test]
fn info_prints_the_parameter_count() {
    let f = fixture();
    let out = mmntp(&["info", s(&f.run.join("best.safetensors"))]);
    ok(&out, "info");
    let text = String::from_utf8(out.stdout).unwrap();
    let config = mmntp_nn::ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 32,
        man_hidden: 32,
        modes: 3,
        ..mmntp_nn::ModelConfig::small()
    };
    let line = text.lines().find(|l| l.starts_with("parameters")).unwrap();
    assert_eq!(
        line.split_whitespace().nth(1).unwrap(),
        config.parameter_count().to_string()
    );
    assert!(
        text.contains("lane_width"),
        "normalisation statistics listed"
    );
}

/// A failing command: exit 1, one line on stderr starting `error:`, no panic.
fn clean_error(out: &Output, what: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{what}: {stderr}");
    assert!(!stderr.contains("panicked"), "{what}: {stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{what}: {stderr}");
    assert!(stderr.starts_with("error: "), "{what}: {stderr}");
    stderr
}

#[test]
fn bad_inputs_give_one_line_errors() {
    let f = fixture();
    let best = f.run.join("best.safetensors");
    let dataset = s(&f.dataset);
    let missing = f.root.join("nothing-here");
    let train_with = |config: &str, name: &str| {
        let path = f.root.join(name);
        std::fs::write(&path, config).unwrap();
        mmntp(&[
            "train",
            "--data",
            dataset,
            "--out",
            s(&f.root.join("bad-run")),
            "--config",
            s(&path),
        ])
    };
    let e = clean_error(
        &train_with("[model]\nheds = 2\n", "typo.toml"),
        "unknown key",
    );
    assert!(e.contains("heds"), "{e}");
    let e = clean_error(
        &train_with("[model]\nheads = 0\n", "zero.toml"),
        "zero heads",
    );
    assert!(e.contains("model.heads"), "{e}");
    let e = clean_error(
        &train_with("[model]\nd_model = 18\nheads = 4\n", "indivisible.toml"),
        "d not divisible by heads",
    );
    assert!(
        e.contains("model.d_model") && e.contains("model.heads"),
        "{e}"
    );
    let e = clean_error(
        &train_with("[training]\nepochs = \"x\"\n", "type.toml"),
        "wrong type",
    );
    assert!(e.contains("type.toml"), "{e}");

    clean_error(
        &mmntp(&[
            "train",
            "--data",
            s(&missing),
            "--out",
            s(&f.root.join("r")),
        ]),
        "missing dataset",
    );
    clean_error(
        &mmntp(&["evaluate", "--data", dataset, "--checkpoint", s(&missing)]),
        "missing checkpoint",
    );
    clean_error(&mmntp(&["info", s(&missing)]), "info on a missing file");

    // A truncated checkpoint.
    let bytes = std::fs::read(&best).unwrap();
    let truncated = f.root.join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    clean_error(&mmntp(&["info", s(&truncated)]), "truncated checkpoint");
    clean_error(
        &mmntp(&["evaluate", "--data", dataset, "--checkpoint", s(&truncated)]),
        "evaluate a truncated checkpoint",
    );
    // Not a checkpoint at all.
    let garbage = f.root.join("garbage.safetensors");
    std::fs::write(&garbage, b"definitely not safetensors").unwrap();
    clean_error(&mmntp(&["info", s(&garbage)]), "garbage checkpoint");

    // A valid checkpoint of a model with another input layout.
    let other = mmntp_nn::ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 16,
        features: 10,
        ..mmntp_nn::ModelConfig::small()
    };
    let wrong = f.root.join("wrong-shape.safetensors");
    mmntp_nn::save_checkpoint(
        &wrong,
        &other,
        &mmntp_nn::Normalisation::identity(10),
        &mmntp_nn::ParamStore::init(&other, 1),
    )
    .unwrap();
    let e = clean_error(
        &mmntp(&["evaluate", "--data", dataset, "--checkpoint", s(&wrong)]),
        "checkpoint of another shape",
    );
    assert!(e.contains("features") || e.contains("inputs"), "{e}");

    // A dataset of another format version.
    let old = f.root.join("old-dataset");
    std::fs::create_dir_all(&old).unwrap();
    for entry in std::fs::read_dir(&f.dataset).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, old.join(p.file_name().unwrap())).unwrap();
    }
    let meta = std::fs::read_to_string(old.join("meta.json")).unwrap();
    let mut value: serde_json::Value = serde_json::from_str(&meta).unwrap();
    value["format_version"] = serde_json::json!(mmntp_data::FORMAT_VERSION + 7);
    std::fs::write(old.join("meta.json"), value.to_string()).unwrap();
    let e = clean_error(
        &mmntp(&["evaluate", "--data", s(&old), "--checkpoint", s(&best)]),
        "dataset of another version",
    );
    assert!(e.contains("version"), "{e}");

    // A recording in the wrong format, and a missing one.
    clean_error(
        &mmntp(&[
            "predict",
            "--checkpoint",
            s(&best),
            "--format",
            "ngsim",
            s(&f.recordings.join("01_tracks.csv")),
            "--out",
            s(&f.root.join("p.json")),
        ]),
        "highD file read as NGSIM",
    );
    clean_error(
        &mmntp(&[
            "predict",
            "--checkpoint",
            s(&best),
            "--format",
            "highd",
            s(&missing),
            "--out",
            s(&f.root.join("p.json")),
        ]),
        "missing recording",
    );
    // Usage errors stay clap's (exit 2).
    assert_eq!(mmntp(&["train", "--bogus"]).status.code(), Some(2));
    for cmd in ["train", "evaluate", "predict", "plot", "info"] {
        ok(&mmntp(&[cmd, "--help"]), &format!("{cmd} --help"));
    }
}

/// `evaluate --baseline` scores the linear baseline `mmntp train` wrote as the model
/// `Linear`, with its residual Gaussian: meanNLL and Coverage rows, but no maxACC.
#[test]
fn evaluate_scores_the_linear_baseline_beside_cv() {
    let f = fixture();
    let out_dir = f.root.join("eval-linear");
    let linear = f.run.join("linear.json");
    let out = mmntp(&[
        "evaluate",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.run.join("best.safetensors")),
        "--baseline",
        s(&linear),
        "--out",
        s(&out_dir),
        "--max-samples",
        "150",
        "--threads",
        "1",
    ]);
    ok(&out, "evaluate --baseline");
    let text = std::fs::read_to_string(out_dir.join("tables.txt")).unwrap();
    let block = text.split("cumulative:").nth(1).unwrap();
    let block = block.split("\n\n").next().unwrap();
    let rows: Vec<String> = block
        .lines()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .map(|l| l.split_whitespace().take(2).collect::<Vec<_>>().join(" "))
        .collect();
    assert_eq!(
        rows,
        ["1 CV", "1 Linear", "1 Tiny-N3", "2 Tiny-N3", "3 Tiny-N3"]
    );
    assert!(text.contains("CV = constant velocity from the recorded velocity"));
    assert!(text.contains("Linear = ridge regression"));
    assert!(text.contains("Coverage (calibration)"));
    let results = mmntp_metrics::Results::from_json(
        &std::fs::read_to_string(out_dir.join("results.json")).unwrap(),
    )
    .unwrap();
    let has = |table: &str, model: &str| {
        results
            .rows
            .iter()
            .any(|r| r.table == table && r.model == model)
    };
    assert!(has("minRMSE", "Linear") && has("meanNLL", "Linear"));
    assert!(!has("maxACC", "Linear"), "Linear predicts no manoeuvres");
    for model in ["Linear", "Tiny-N3"] {
        for sigma in [1, 2] {
            let row = results.find_coverage(model, sigma).unwrap();
            assert_eq!(row.horizon_s, vec![1.0, 3.0, 5.0]);
            assert!(row.value.iter().all(|v| (0.0..=100.0).contains(v)));
        }
    }
    // The file's predictions are the ones scored: minRMSE-1 at 5 s recomputed here.
    let baseline = mmntp_metrics::LinearBaseline::load(&linear).unwrap();
    let dataset = Dataset::load(&f.dataset).unwrap();
    let indices = glue::subset(dataset.test.len(), Some(150));
    let mut sse = 0.0;
    for &w in &indices {
        let p = glue::linear_prediction(&baseline, &dataset.test, w).unwrap();
        let t = glue::ground_truth(&dataset.test, w).unwrap();
        assert_eq!(p.modes[0].positions.len(), t.positions.len());
        sse += p.modes[0]
            .positions
            .iter()
            .zip(&t.positions)
            .map(|(a, b)| a.distance_sq(*b))
            .sum::<f64>();
    }
    let rmse = (sse / (indices.len() * 25) as f64).sqrt();
    let row = results
        .find(
            "minRMSE",
            "Linear",
            Some(1),
            Some(mmntp_metrics::Convention::Cumulative),
        )
        .unwrap();
    assert!(
        (row.value[4] - rmse).abs() < 1e-9,
        "{} vs {rmse}",
        row.value[4]
    );

    // A missing or foreign baseline file is a one-line error naming it.
    for bad in [f.root.join("absent.json"), f.run.join("run.json")] {
        let out = mmntp(&["evaluate", "--data", s(&f.dataset), "--baseline", s(&bad)]);
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains(s(&bad)), "{e}");
    }
}

/// The glue's frame conventions, checked against the recording itself: the ground truth
/// (cumulative target displacements) mapped back with `to_image` lands on the TV's recorded
/// box centre at every future step, and CV continues the last observed displacement.
#[test]
fn ground_truth_positions_are_the_recorded_future_positions() {
    let config = SimulationConfig {
        seed: 9,
        minutes: 1.5,
        ..SimulationConfig::default()
    };
    let synthetic = mmntp_data::simulate(&config, "01").unwrap();
    let recording = synthetic.recording;
    let dataset: Dataset =
        prepare(std::slice::from_ref(&recording), &PrepareConfig::default()).unwrap();
    let windows = &dataset.test;
    let mut checked = 0;
    for w in glue::subset(windows.len(), Some(20)) {
        let truth = glue::ground_truth(windows, w).unwrap();
        let track = recording
            .tracks
            .iter()
            .find(|t| t.id == windows.track_id[w])
            .unwrap();
        for (t, p) in truth.positions.iter().enumerate() {
            // 25 Hz recording, 5 Hz steps: step t is (t + 1) * 5 frames after the last
            // observed one.
            let frame = windows.last_observed_frame[w] + 5 * (t as i64 + 1);
            let (x, y) = track.centre(track.row_of(frame).unwrap());
            let (px, py) = windows.to_image(w, p.lat, p.long);
            assert!(
                (px - x).abs() < 1e-3 && (py - y).abs() < 1e-3,
                "window {w} step {t}"
            );
        }
        // Travel is +long in the common frame: a highway vehicle moves forward 5 s ahead.
        assert!(truth.positions[24].long > 20.0);
        // CV holds the velocity the recording gives at the last observed frame (the
        // simulator records it), mapped to the common frame: long = -s vx, lat = s vy.
        let cv = glue::constant_velocity(windows, w);
        let row = track.row_of(windows.last_observed_frame[w]).unwrap();
        let s = match track.direction {
            DrivingDirection::Upper => 1.0,
            DrivingDirection::Lower => -1.0,
        };
        let (v_lat, v_long) = (s * track.y_velocity[row], -s * track.x_velocity[row]);
        for (t, p) in cv.modes[0].positions.iter().enumerate() {
            let time = 0.2 * (t + 1) as f64;
            assert!(
                (p.lat - v_lat * time).abs() < 1e-4 && (p.long - v_long * time).abs() < 1e-4,
                "window {w} step {t}: {p:?} vs velocity ({v_lat}, {v_long})"
            );
        }
        checked += 1;
    }
    assert!(checked > 0);
    assert!(glue::constant_velocity_note(windows, &[0, 1]).contains("recorded velocity"));
    // A format without a recorded velocity (NGSIM): CV continues the last displacement.
    let mut ngsim_like = recording.clone();
    ngsim_like.source = SourceFormat::Ngsim;
    let without = prepare(std::slice::from_ref(&ngsim_like), &PrepareConfig::default()).unwrap();
    let windows = &without.test;
    for w in glue::subset(windows.len(), Some(20)) {
        assert!(windows.recorded_velocity(w).is_none());
        let cv = glue::constant_velocity(windows, w);
        let d = glue::last_displacement(windows, w);
        let first = cv.modes[0].positions[0];
        assert!((first.lat - d[0] as f64).abs() < 1e-6 && (first.long - d[1] as f64).abs() < 1e-6);
    }
    let note = glue::constant_velocity_note(windows, &[0, 1]);
    assert!(note.contains("last observed displacement"), "{note}");
    // The trainer's sample holds the same targets, normalised with the dataset's statistics.
    let stats = &dataset.statistics;
    let sample = glue::training_sample(
        &dataset.train,
        stats,
        &mmntp_nn::ModelConfig::small(),
        None,
        0,
    )
    .unwrap();
    let norm = glue::normalisation(stats);
    assert_eq!(sample.targets.len(), dataset.train.target(0).len());
    for (k, (&n, &m)) in sample
        .targets
        .iter()
        .zip(dataset.train.target(0))
        .enumerate()
    {
        assert!((norm.denormalise_target(k % 2, n) - m).abs() < 1e-4);
    }
    assert_eq!(sample.labels, dataset.train.future_labels(0));
    assert_eq!(sample.inputs, dataset.train.input_normalised(0));
}
