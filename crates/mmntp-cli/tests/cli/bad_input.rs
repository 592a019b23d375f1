//! The bad-input catalogue of issue #7, through the real `mmntp` binary: every case must end
//! with exit code 1 and one `error:` line naming the file and the row, column or tensor, and
//! never with a panic. The library-level twins live in the data and nn crates' `tests/`.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use mmntp_data::{write_synthetic, SimulationConfig};

use crate::common;
use common::{mmntp, s, tiny_run, TinyRun};

fn fixture() -> &'static TinyRun {
    static FIXTURE: OnceLock<TinyRun> = OnceLock::new();
    FIXTURE.get_or_init(|| tiny_run(11))
}

/// Exit 1, one line `error: ...` holding every one of `names`, no panic.
fn fails_naming(out: &Output, case: &str, names: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{case}: {err}");
    assert!(!err.contains("panicked"), "{case}: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{case}: {err}");
    assert!(err.starts_with("error: "), "{case}: {err}");
    for name in names {
        assert!(err.contains(name), "{case}: `{name}` not in: {err}");
    }
}

/// A copy of the clean highD recording in `case_dir` with `file` (`tracks`, `tracksMeta`
/// or `recordingMeta`) rewritten by `edit`.
fn highd_case(case: &str, file: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let f = fixture();
    let dir = f.root.join("cases").join(case);
    std::fs::create_dir_all(&dir).unwrap();
    for name in ["tracks", "tracksMeta", "recordingMeta"] {
        let text = std::fs::read_to_string(f.highd.join(format!("01_{name}.csv"))).unwrap();
        let text = if name == file { edit(&text) } else { text };
        std::fs::write(dir.join(format!("01_{name}.csv")), text).unwrap();
    }
    dir
}

/// `text` with the cell in `column` of line `line` (1-based, the header is line 1) set.
fn set_cell(text: &str, line: usize, column: &str, value: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let col = lines[0].split(',').position(|c| c == column).unwrap();
    let mut cells: Vec<&str> = lines[line - 1].split(',').collect();
    cells[col] = value;
    lines[line - 1] = cells.join(",");
    lines.join("\n") + "\n"
}

fn lines(text: &str) -> Vec<&str> {
    text.lines().collect()
}

fn inspect_and_prepare(dir: &Path, case: &str, names: &[&str]) {
    let tracks = dir.join("01_tracks.csv");
    let out = mmntp(&["inspect", "--format", "highd", s(&tracks)]);
    fails_naming(&out, &format!("inspect {case}"), names);
    let out = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(dir),
        "--out",
        s(&dir.join("dataset")),
    ]);
    fails_naming(&out, &format!("prepare {case}"), names);
    assert!(
        !dir.join("dataset").exists(),
        "{case}: a dataset was written"
    );
}

#[test]
fn bad_highd_recordings_name_the_file_row_and_column() {
    // Each case: (name, file, edit, what the message must name).
    type Edit = Box<dyn Fn(&str) -> String>;
    let cases: Vec<(&str, &str, Edit, Vec<&str>)> = vec![
        (
            "empty",
            "tracks",
            Box::new(|_| String::new()),
            vec!["01_tracks.csv", "no data rows"],
        ),
        (
            "header_only",
            "tracks",
            Box::new(|t| format!("{}\n", lines(t)[0])),
            vec!["01_tracks.csv", "no data rows"],
        ),
        (
            "renamed_column",
            "tracks",
            Box::new(|t| t.replacen("xVelocity", "xVel", 1)),
            vec!["01_tracks.csv", "missing column `xVelocity`"],
        ),
        (
            "truncated_last_row",
            "tracks",
            Box::new(|t| t.trim_end()[..t.trim_end().len() - 7].to_string()),
            vec!["01_tracks.csv", "row"],
        ),
        (
            "non_numeric",
            "tracks",
            Box::new(|t| set_cell(t, 6, "x", "abc")),
            vec!["01_tracks.csv", "row 6", "column `x`", "`abc`"],
        ),
        (
            "nan",
            "tracks",
            Box::new(|t| set_cell(t, 6, "x", "NaN")),
            vec![
                "01_tracks.csv",
                "row 6",
                "column `x`",
                "not finite",
                "--repair",
            ],
        ),
        (
            "infinite",
            "tracks",
            Box::new(|t| set_cell(t, 7, "yVelocity", "-inf")),
            vec![
                "01_tracks.csv",
                "row 7",
                "column `yVelocity`",
                "not finite",
                "--repair",
            ],
        ),
        (
            "empty_cell",
            "tracks",
            Box::new(|t| set_cell(t, 8, "laneId", "")),
            vec!["01_tracks.csv", "row 8", "column `laneId`", "--repair"],
        ),
        (
            "duplicated_row",
            "tracks",
            Box::new(|t| {
                let l = lines(t);
                [&l[..6], &l[5..]].concat().join("\n") + "\n"
            }),
            vec!["01_tracks.csv", "row 7", "column `frame`"],
        ),
        (
            "frames_out_of_order",
            "tracks",
            Box::new(|t| {
                let mut l = lines(t);
                l.swap(5, 6);
                l.join("\n") + "\n"
            }),
            vec!["01_tracks.csv", "row 6", "column `frame`"],
        ),
        (
            "gap_inside_a_track",
            "tracks",
            Box::new(|t| {
                let l = lines(t);
                [&l[..5], &l[8..]].concat().join("\n") + "\n"
            }),
            vec!["01_tracks.csv", "row 6", "column `frame`", "jumps"],
        ),
        (
            "vehicle_in_two_places",
            "tracks",
            Box::new(|t| {
                let l = lines(t);
                let twin = set_cell(&format!("{}\n{}\n", l[0], l[5]), 2, "x", "999");
                let twin = twin.lines().nth(1).unwrap().to_string();
                let mut out: Vec<String> = l.iter().map(|s| s.to_string()).collect();
                out.insert(6, twin);
                out.join("\n") + "\n"
            }),
            vec!["01_tracks.csv", "row 7", "column `frame`"],
        ),
        (
            "lane_outside_the_markings",
            "tracks",
            Box::new(|t| set_cell(t, 6, "laneId", "99")),
            vec!["01_tracks.csv", "row 6", "column `laneId`", "lane 99"],
        ),
        (
            "meta_non_numeric",
            "tracksMeta",
            Box::new(|t| set_cell(t, 2, "initialFrame", "first")),
            vec!["01_tracksMeta.csv", "row 2", "column `initialFrame`"],
        ),
        (
            "recording_meta_empty",
            "recordingMeta",
            Box::new(|_| String::new()),
            vec!["01_recordingMeta.csv"],
        ),
        (
            "markings_not_numbers",
            "recordingMeta",
            Box::new(|t| set_cell(t, 2, "upperLaneMarkings", "8.5;x;12.5")),
            vec!["01_recordingMeta.csv", "column `upperLaneMarkings`"],
        ),
    ];
    for (case, file, edit, names) in cases {
        let dir = highd_case(case, file, edit);
        inspect_and_prepare(&dir, case, &names);
    }
}

#[test]
fn a_recording_shorter_than_one_window_is_an_error_that_says_so() {
    let f = fixture();
    let dir = f.root.join("cases").join("short");
    let config = SimulationConfig {
        seed: 2,
        // 6 s of recording: every track is shorter than one 9 s window.
        minutes: 0.1,
        lanes_per_direction: 2,
        ..SimulationConfig::default()
    };
    write_synthetic(&dir, "01", &config).unwrap();
    let out = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&dir),
        "--out",
        s(&dir.join("ds")),
    ]);
    fails_naming(&out, "short recording", &["a window needs 45"]);
}

#[test]
fn repair_is_opt_in_and_counted() {
    // Two rows of one track swapped: rejected by default, sorted with --repair, and the
    // repair is reported (1 track, 1 row out of order: the second of the swapped pair).
    let dir = highd_case("swapped", "tracks", |t| {
        let mut l = lines(t);
        l.swap(5, 6);
        l.join("\n") + "\n"
    });
    let tracks = dir.join("01_tracks.csv");
    fails_naming(
        &mmntp(&["inspect", "--format", "highd", s(&tracks)]),
        "no repair",
        &["row 6"],
    );
    let out = mmntp(&["inspect", "--format", "highd", "--repair", s(&tracks)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("repaired 1 tracks (0 rows with missing values dropped, 1 rows out of order, 0 duplicate rows dropped, 0 frames interpolated)"),
        "{err}"
    );
    // Other readers repair only impossible motion: a short row stays an error.
    let ngsim = fixture().root.join("x.txt");
    std::fs::write(&ngsim, "1 2 3\n").unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "ngsim", "--repair", s(&ngsim)]),
        "repair NGSIM",
        &["x.txt", "row 1", "expected"],
    );
}

#[test]
fn nan_frames_are_repaired_only_with_repair_and_counted() {
    // A NaN inside a track (a row with rows of the same track before and after it):
    // rejected by default, dropped and interpolated with --repair.
    let clean = std::fs::read_to_string(fixture().highd.join("01_tracks.csv")).unwrap();
    let id_col = lines(&clean)[0].split(',').position(|c| c == "id").unwrap();
    let id_of = |line: usize| lines(&clean)[line - 1].split(',').nth(id_col).unwrap();
    let target = id_of(40).to_string();
    let rows: Vec<usize> = (40..=lines(&clean).len())
        .filter(|&l| id_of(l) == target)
        .take(3)
        .collect();
    assert_eq!(rows.len(), 3, "track {target} is too short for the test");
    let broken = rows[1];
    let dir = highd_case("nan_frames", "tracks", |t| set_cell(t, broken, "y", "NaN"));
    let prepare = |repair: bool| {
        let mut args = vec!["prepare", "--format", "highd", s(&dir)];
        if repair {
            args.push("--repair");
        }
        let out = dir.join(if repair { "repaired" } else { "rejected" });
        let out_arg = out.display().to_string();
        let mut args: Vec<String> = args.into_iter().map(str::to_owned).collect();
        args.extend(["--out".to_owned(), out_arg]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        (mmntp(&args), out)
    };
    let (out, dataset) = prepare(false);
    fails_naming(
        &out,
        "NaN without --repair",
        &[
            "01_tracks.csv",
            &format!("row {broken}"),
            "column `y`",
            "--repair",
        ],
    );
    assert!(!dataset.exists());
    let (out, dataset) = prepare(true);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("repaired: 1 NaN frames in ") && err.contains("01_tracks.csv"),
        "{err}"
    );
    // One row dropped and the one-frame gap it leaves interpolated, in one track.
    assert!(
        err.contains("repaired 1 tracks (1 rows with missing values dropped, 0 rows out of order, 0 duplicate rows dropped, 1 frames interpolated)"),
        "{err}"
    );
    assert!(mmntp_data::Dataset::load(&dataset).is_ok());
}

#[test]
fn bad_ngsim_exid_and_commonroad_files_are_one_line_errors() {
    let f = fixture();
    let dir = f.root.join("cases").join("other-formats");
    std::fs::create_dir_all(&dir).unwrap();
    let ngsim = dir.join("us101.txt");
    // Vehicle 1, frame 100, 5 frames in total... with `abc` as Local_Y (column 6).
    std::fs::write(
        &ngsim,
        "1 100 5 1118846979700 18.0 abc 6451137.6 1873344.9 15.0 6.0 2 30.0 0.0 2 0 0 0.0 0.0\n",
    )
    .unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "ngsim", s(&ngsim)]),
        "NGSIM non-numeric",
        &["us101.txt", "row 1", "Local_Y", "`abc`"],
    );
    let empty = dir.join("empty.txt");
    std::fs::write(&empty, "").unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "ngsim", s(&empty)]),
        "NGSIM empty",
        &["empty.txt"],
    );

    let exid = dir.join("exid");
    std::fs::create_dir_all(&exid).unwrap();
    let fixtures = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../mmntp-data/tests/fixtures/exid"
    ));
    for name in ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"] {
        std::fs::copy(fixtures.join(name), exid.join(name)).unwrap();
    }
    let tracks = exid.join("01_tracks.csv");
    let text = std::fs::read_to_string(&tracks).unwrap();
    std::fs::write(&tracks, set_cell(&text, 3, "xCenter", "nan")).unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "exid", s(&exid)]),
        "exiD NaN",
        &["01_tracks.csv", "row 3", "xCenter"],
    );

    let xml = dir.join("scenario.xml");
    std::fs::write(&xml, "<commonRoad><lanelet id='1'>").unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "commonroad", s(&xml)]),
        "CommonRoad not well-formed",
        &["scenario.xml", "malformed XML"],
    );
    let no_lanelets = dir.join("no_lanelets.xml");
    std::fs::write(
        &no_lanelets,
        "<commonRoad commonRoadVersion='2020a' benchmarkID='X' timeStepSize='0.1'></commonRoad>",
    )
    .unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "commonroad", s(&no_lanelets)]),
        "CommonRoad without lanelets",
        &["no_lanelets.xml", "the scenario has no lanelets"],
    );
}

/// A copy of the prepared dataset with `file` rewritten by `edit`.
fn dataset_case(case: &str, file: &str, edit: impl Fn(Vec<u8>) -> Vec<u8>) -> PathBuf {
    let f = fixture();
    let dir = f.root.join("cases").join(case);
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(&f.dataset).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let bytes = if name == file { edit(bytes) } else { bytes };
        std::fs::write(dir.join(name), bytes).unwrap();
    }
    dir
}

fn train_on(data: &Path, config: &Path) -> Output {
    mmntp(&[
        "train",
        "--data",
        s(data),
        "--out",
        s(&data.join("run")),
        "--config",
        s(config),
    ])
}

#[test]
fn bad_dataset_directories_name_the_file() {
    let f = fixture();
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(f.dataset.join("meta.json")).unwrap()).unwrap();
    let version_key = ["format_version", "version"]
        .into_iter()
        .find(|k| meta.get(*k).is_some())
        .expect("meta.json records its format version");
    let other_version = dataset_case("ds-version", "meta.json", |bytes| {
        let mut meta: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        meta[version_key] = serde_json::json!(999);
        serde_json::to_vec(&meta).unwrap()
    });
    fails_naming(
        &train_on(&other_version, &f.config),
        "other format version",
        &["meta.json", "version 999"],
    );
    let truncated = dataset_case("ds-truncated", "train.bin", |b| b[..b.len() / 2].to_vec());
    fails_naming(
        &train_on(&truncated, &f.config),
        "truncated split",
        &["train.bin", "truncated"],
    );
    let garbage = dataset_case("ds-garbage", "val.bin", |_| b"not a dataset".to_vec());
    fails_naming(
        &train_on(&garbage, &f.config),
        "garbage split",
        &["val.bin"],
    );
    let broken_json = dataset_case("ds-json", "meta.json", |_| b"{\"format".to_vec());
    fails_naming(
        &train_on(&broken_json, &f.config),
        "broken meta",
        &["meta.json"],
    );
}

#[test]
fn bad_configs_name_the_file_and_key() {
    let f = fixture();
    for (case, text, names) in [
        ("unknown_key", "[model]\nd_modle = 8\n", vec!["d_modle"]),
        (
            "unknown_section",
            "[trainig]\nepochs = 1\n",
            vec!["trainig"],
        ),
        ("zero_heads", "[model]\nheads = 0\n", vec!["model.heads"]),
        (
            "indivisible",
            "[model]\nd_model = 10\nheads = 4\n",
            vec!["model.d_model", "model.heads"],
        ),
        ("dropout", "[model]\ndropout = 1.5\n", vec!["model.dropout"]),
        ("lr", "[training]\nlr = -1.0\n", vec!["training.lr"]),
        (
            "batch",
            "[training]\nbatch_size = 0\n",
            vec!["training.batch_size"],
        ),
        ("not_toml", "[model\n", vec![]),
    ] {
        let path = f.root.join(format!("{case}.toml"));
        std::fs::write(&path, text).unwrap();
        let mut names = names;
        let file = format!("{case}.toml");
        names.push(&file);
        fails_naming(&train_on(&f.dataset, &path), case, &names);
    }
}

/// The checkpoint's safetensors header (JSON) and the tensor bytes after it.
fn split_checkpoint(bytes: &[u8]) -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header, bytes[8 + n..].to_vec())
}

fn join_checkpoint(header: &serde_json::Map<String, serde_json::Value>, body: &[u8]) -> Vec<u8> {
    let json = serde_json::to_vec(header).unwrap();
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend(json);
    out.extend_from_slice(body);
    out
}

/// A well-formed checkpoint without `tensor`: the others' bytes moved up, offsets rewritten.
fn without_tensor(
    header: &serde_json::Map<String, serde_json::Value>,
    body: &[u8],
    tensor: &str,
) -> Vec<u8> {
    let mut entries: Vec<(String, serde_json::Value)> = header
        .iter()
        .filter(|(k, _)| *k != "__metadata__" && *k != tensor)
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let offsets = |v: &serde_json::Value| {
        let o = v["data_offsets"].as_array().unwrap();
        (
            o[0].as_u64().unwrap() as usize,
            o[1].as_u64().unwrap() as usize,
        )
    };
    entries.sort_by_key(|(_, v)| offsets(v).0);
    let mut out_header = serde_json::Map::new();
    out_header.insert("__metadata__".into(), header["__metadata__"].clone());
    let mut out_body = Vec::new();
    for (name, mut info) in entries {
        let (a, b) = offsets(&info);
        let start = out_body.len();
        out_body.extend_from_slice(&body[a..b]);
        info["data_offsets"] = serde_json::json!([start, out_body.len()]);
        out_header.insert(name, info);
    }
    join_checkpoint(&out_header, &out_body)
}

#[test]
fn bad_checkpoints_name_the_file_and_tensor_in_every_command() {
    let f = fixture();
    let bytes = std::fs::read(&f.checkpoint).unwrap();
    let (header, body) = split_checkpoint(&bytes);
    let tensor = header
        .keys()
        .find(|k| *k != "__metadata__")
        .unwrap()
        .clone();
    let dir = f.root.join("cases").join("checkpoints");
    std::fs::create_dir_all(&dir).unwrap();

    let missing = without_tensor(&header, &body, &tensor);
    // A matrix flattened to a vector: same bytes, wrong shape.
    let matrix = header
        .iter()
        .find(|(k, v)| *k != "__metadata__" && v["shape"].as_array().unwrap().len() == 2)
        .map(|(k, _)| k.clone())
        .unwrap();
    let mut reshaped = header.clone();
    let shape = reshaped[&matrix]["shape"].as_array().unwrap().clone();
    let elements: u64 = shape.iter().map(|d| d.as_u64().unwrap()).product();
    reshaped[&matrix]["shape"] = serde_json::json!([elements]);
    let config_key = header["__metadata__"]
        .as_object()
        .unwrap()
        .keys()
        .find(|k| k.contains("config"))
        .unwrap()
        .clone();
    let with_config = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut h = header.clone();
        let text = h["__metadata__"][&config_key].as_str().unwrap().to_string();
        let mut config: serde_json::Value = serde_json::from_str(&text).unwrap();
        edit(&mut config);
        h["__metadata__"][&config_key] = serde_json::json!(config.to_string());
        join_checkpoint(&h, &body)
    };
    let cases: Vec<(&str, Vec<u8>, Vec<String>)> = vec![
        (
            "truncated",
            bytes[..bytes.len() - 100].to_vec(),
            vec!["truncated".into()],
        ),
        ("empty", Vec::new(), vec!["truncated".into()]),
        ("missing_tensor", missing, vec![tensor.clone()]),
        (
            "wrong_shape",
            join_checkpoint(&reshaped, &body),
            vec![matrix.clone(), format!("has shape [{elements}]")],
        ),
        (
            "config_mismatch",
            with_config(&|c| c["d_model"] = serde_json::json!(16)),
            vec!["expected [16".into()],
        ),
        (
            "config_zero_heads",
            with_config(&|c| c["heads"] = serde_json::json!(0)),
            vec![config_key.clone(), "heads 0".into()],
        ),
    ];
    for (case, bytes, names) in cases {
        let path = dir.join(format!("{case}.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let mut names: Vec<&str> = names.iter().map(String::as_str).collect();
        let file = format!("{case}.safetensors");
        names.push(&file);
        fails_naming(&mmntp(&["info", s(&path)]), &format!("info {case}"), &names);
        fails_naming(
            &mmntp(&[
                "evaluate",
                "--data",
                s(&f.dataset),
                "--checkpoint",
                s(&path),
            ]),
            &format!("evaluate {case}"),
            &names,
        );
        fails_naming(
            &mmntp(&[
                "predict",
                "--checkpoint",
                s(&path),
                "--format",
                "highd",
                s(&f.highd),
                "--out",
                s(&dir.join("p.json")),
            ]),
            &format!("predict {case}"),
            &names,
        );
    }
}

#[test]
fn predict_on_no_windows_writes_no_predictions() {
    // Regression: zero windows used to index the first row of an empty batch (a panic in
    // the encoder); no targets now simply means no predictions.
    let f = fixture();
    let windows = f.root.join("none.json");
    std::fs::write(&windows, r#"{"windows": [], "last_displacements": []}"#).unwrap();
    let out_file = f.root.join("none.out.json");
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.checkpoint),
        "--windows",
        s(&windows),
        "--out",
        s(&out_file),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&out_file).unwrap()).unwrap();
    assert_eq!(json["predictions"], serde_json::json!([]));
}
