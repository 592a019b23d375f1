//! The data commands run as a user runs them: the built `mmntp` binary, real files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mmntp_data::Dataset;
use serde_json::Value;

use crate::common;
use common::{mmntp, s};

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn assert_ok(output: &Output) {
    assert!(
        output.status.success(),
        "mmntp failed: {}\nstdout:\n{}",
        stderr(output),
        stdout(output)
    );
}

/// A failure as the task defines it: exit code 1, one line on stderr naming `names`, no panic.
fn assert_clean_failure(output: &Output, names: &str) {
    let err = stderr(output);
    assert_eq!(output.status.code(), Some(1), "stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one line expected: {err}"
    );
    assert!(err.contains(names), "`{names}` not named in: {err}");
}

fn real_data() -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real"
    ));
    if dir.is_dir() {
        Some(dir)
    } else {
        mmntp_io::report_skip(&format!(
            "{} is absent (a user's clone has no shared data)",
            dir.display()
        ));
        None
    }
}

/// One motorway recording of 1.5 minutes, 2 lanes each way at 1500 veh/h: about 150
/// vehicles, seconds to run.
fn simulate_tiny(dir: &Path) -> Output {
    mmntp(&[
        "simulate",
        "--out",
        s(dir),
        "--profile",
        "motorway",
        "--recordings",
        "1",
        "--minutes",
        "1.5",
        "--lanes",
        "2",
        "--flow",
        "1500",
        "--seed",
        "7",
    ])
}

#[test]
fn simulate_inspect_prepare_a_tiny_highway() {
    let tmp = tempfile::tempdir().unwrap();
    let highd = tmp.path().join("highd");
    let output = simulate_tiny(&highd);
    assert_ok(&output);
    for file in ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"] {
        assert!(highd.join(file).is_file(), "{file} missing");
    }
    assert!(!highd.join("02_tracks.csv").exists());
    let summary = stdout(&output);
    assert_eq!(
        summary.lines().count(),
        1,
        "one line per recording: {summary}"
    );
    // 1.5 min at 25 Hz = 2250 frames.
    assert!(summary.contains("2250 frames"), "{summary}");

    // Same seed, same recording.
    let again = tmp.path().join("again");
    assert_ok(&simulate_tiny(&again));
    assert_eq!(
        std::fs::read(highd.join("01_tracks.csv")).unwrap(),
        std::fs::read(again.join("01_tracks.csv")).unwrap()
    );

    let output = mmntp(&["inspect", "--format", "highd", s(&highd), "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).expect("inspect --json is JSON");
    for key in [
        "vehicles",
        "frames",
        "frame_rate",
        "lane_changes",
        "recordings",
    ] {
        assert!(json.get(key).is_some(), "key {key} missing");
    }
    assert_eq!(json["frames"], 2250);
    assert_eq!(json["frame_rate"], 25.0);
    let vehicles = json["vehicles"].as_u64().unwrap();
    assert!(
        vehicles > 50,
        "{vehicles} vehicles in 1.5 min at 1500 veh/h per direction"
    );
    let changes = json["lane_changes"].as_array().unwrap();
    assert!(!changes.is_empty(), "the synthetic highway changes lanes");
    for change in changes {
        let kind = change["kind"].as_str().unwrap();
        assert!(kind == "RLC" || kind == "LLC", "{kind}");
        assert!(change["vehicle"].as_i64().unwrap() > 0);
        let time = change["time_s"].as_f64().unwrap();
        assert!((0.0..=90.1).contains(&time), "{time}");
        // highD numbering with 2+2 lanes: upper lanes 2, 3; lower lanes 5, 6. On the upper
        // carriageway (towards -x) the driver's left is the higher id, on the lower the lower.
        let (from, to) = (
            change["from_lane"].as_i64().unwrap(),
            change["to_lane"].as_i64().unwrap(),
        );
        let expected = match (change["direction"].as_u64().unwrap(), to > from) {
            (1, true) | (2, false) => "LLC",
            _ => "RLC",
        };
        assert_eq!(kind, expected, "{change}");
    }
    let kinds: Vec<&str> = changes
        .iter()
        .map(|c| c["kind"].as_str().unwrap())
        .collect();
    assert!(
        kinds.contains(&"RLC") && kinds.contains(&"LLC"),
        "{kinds:?}"
    );
    // The per-direction counts add up to the list.
    let directions = json["recordings"][0]["directions"].as_array().unwrap();
    let counted: u64 = directions
        .iter()
        .map(|d| d["lane_changes_rlc"].as_u64().unwrap() + d["lane_changes_llc"].as_u64().unwrap())
        .sum();
    assert_eq!(counted, changes.len() as u64);
    assert_eq!(directions.len(), 2);
    assert!(directions.iter().all(|d| d["lanes"] == 2));
    // Synthetic vehicles never leave the marked lanes, so every laneId change is a lane
    // change: the data crate's own count per direction must agree.
    let recording = mmntp_data::read_highd(&highd, "01").unwrap();
    let [upper, lower] = mmntp_data::synthetic::lane_changes_per_direction(&recording);
    let listed_in = |code: u64| changes.iter().filter(|c| c["direction"] == code).count();
    assert_eq!((listed_in(1), listed_in(2)), (upper, lower));
    assert_eq!(json["vehicles"], recording.tracks.len());

    // The text form names the same lane changes.
    let output = mmntp(&[
        "inspect",
        "--format",
        "highd",
        s(&highd.join("01_tracks.csv")),
    ]);
    assert_ok(&output);
    let text = stdout(&output);
    let listed: Vec<&str> = text
        .lines()
        .filter(|l| l.trim_start().starts_with("vehicle "))
        .collect();
    assert_eq!(listed.len(), changes.len(), "{text}");
    for (line, change) in listed.iter().zip(changes) {
        let kind = change["kind"].as_str().unwrap();
        let side = if kind == "LLC" { "left" } else { "right" };
        assert!(
            line.ends_with(&format!("{kind} ({side})")),
            "{line} vs {change}"
        );
        assert!(
            line.contains(&format!(
                "vehicle {:>6}",
                change["vehicle"].as_i64().unwrap()
            )),
            "{line}"
        );
    }

    let dataset_dir = tmp.path().join("dataset");
    let npz = tmp.path().join("windows.npz");
    let output = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&highd),
        "--out",
        s(&dataset_dir),
        "--seed",
        "3",
        "--export-npz",
        s(&npz),
    ]);
    assert_ok(&output);
    let dataset = Dataset::load(&dataset_dir).expect("the dataset directory loads");
    assert_eq!(dataset.config.split.seed, 3);
    // highD's default split is the paper's (CS-LSTM, by vehicle id); --split tracks is the
    // reference's shuffle, which puts some high id in train.
    assert_eq!(dataset.config.split.method, mmntp_data::SplitMethod::CsLstm);
    let max_train_id = |d: &Dataset| d.train.track_id.iter().copied().max().unwrap();
    assert!(max_train_id(&dataset) < dataset.test.track_id.iter().copied().min().unwrap());
    let tracks_dir = tmp.path().join("tracks");
    assert_ok(&mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&highd),
        "--out",
        s(&tracks_dir),
        "--split",
        "tracks",
    ]));
    let tracks = Dataset::load(&tracks_dir).unwrap();
    assert_eq!(tracks.config.split.method, mmntp_data::SplitMethod::Tracks);
    assert!(tracks
        .test
        .track_id
        .iter()
        .any(|&id| id < max_train_id(&dataset)));
    assert_eq!(dataset.recordings, vec!["01".to_string()]);
    assert!(!dataset.train.is_empty() && !dataset.test.is_empty());
    let printed = stdout(&output);
    for (name, split) in [
        ("train", &dataset.train),
        ("val", &dataset.val),
        ("test", &dataset.test),
    ] {
        let line = printed
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} line in {printed}"));
        let windows: usize = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert_eq!(windows, split.len(), "{line}");
    }
    let npz_bytes = std::fs::read(&npz).expect("the NPZ is written");
    assert_eq!(&npz_bytes[..4], b"PK\x03\x04", "an NPZ is a zip archive");

    // --no-balance keeps every train and val window, pure lane-keep ones included; the test
    // split is never balanced, so it is the same either way.
    let unbalanced_dir = tmp.path().join("unbalanced");
    assert_ok(&mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&highd),
        "--out",
        s(&unbalanced_dir),
        "--seed",
        "3",
        "--no-balance",
    ]));
    let unbalanced = Dataset::load(&unbalanced_dir).expect("the dataset directory loads");
    assert!(dataset.config.split.balance && !unbalanced.config.split.balance);
    assert!(
        unbalanced.train.len() > dataset.train.len(),
        "{} unbalanced vs {} balanced training windows",
        unbalanced.train.len(),
        dataset.train.len()
    );
    let lane_keep = |split: &mmntp_data::WindowSet| {
        (0..split.len())
            .filter(|&w| split.future_labels(w).iter().all(|&l| l == mmntp_data::LK))
            .count()
    };
    assert!(lane_keep(&unbalanced.train) > lane_keep(&dataset.train));
    assert_eq!(unbalanced.test.len(), dataset.test.len());
}

#[test]
fn inspect_real_commonroad_us101() {
    let Some(real) = real_data() else { return };
    let xml = real.join("commonroad_ngsim_us101/USA_US101-3_4_T-1.xml");
    let output = mmntp(&["inspect", "--format", "commonroad", s(&xml), "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
    // Data README: 34 vehicles, time steps 0-80 at 0.1 s, lane changes 394 left, 397 right.
    assert_eq!(json["vehicles"], 34);
    assert_eq!(json["frames"], 81);
    assert_eq!(json["frame_rate"], 10.0);
    let changes: Vec<(i64, &str)> = json["lane_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["vehicle"].as_i64().unwrap(), c["kind"].as_str().unwrap()))
        .collect();
    assert_eq!(changes, vec![(394, "LLC"), (397, "RLC")]);

    // A directory of scenarios: every XML file of it, each summarised, and the vehicles of
    // the directory those of its files inspected one by one.
    let dir = real.join("commonroad_ngsim_us101");
    let files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "xml"))
        .collect();
    let output = mmntp(&["inspect", "--format", "commonroad", s(&dir), "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
    assert_eq!(json["recordings"].as_array().unwrap().len(), files.len());
    let one_by_one: i64 = files
        .iter()
        .map(|f| {
            let output = mmntp(&["inspect", "--format", "commonroad", s(f), "--json"]);
            assert_ok(&output);
            let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
            json["vehicles"].as_i64().unwrap()
        })
        .sum();
    assert_eq!(json["vehicles"].as_i64().unwrap(), one_by_one);
}

#[test]
fn inspect_real_ngsim_peachtree() {
    let Some(real) = real_data() else { return };
    let csv = real.join("ngsim_portal_export_sample/ngsim_peachtree_portal_export_first5000.csv");
    let output = mmntp(&["inspect", "--format", "ngsim", s(&csv), "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
    assert_eq!(json["rows"], 5000);
    // Data README: 162 distinct Vehicle_IDs in the file. The reader finds two recording
    // periods (Global_Time - 100 Frame_ID differs), and each period restarts the ids, so an
    // id seen in both (vehicle 70, for one) is two vehicles: the periods' sum is larger.
    assert_eq!(json["distinct_vehicle_ids"], 162);
    let recordings = json["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), 2);
    let per_period: u64 = recordings
        .iter()
        .map(|r| r["vehicles"].as_u64().unwrap())
        .sum();
    assert_eq!(json["vehicles"], per_period);
    assert!(per_period > 162, "{per_period}");
    for recording in recordings {
        assert_eq!(recording["frame_rate"], 10.0);
    }
    let output = mmntp(&["inspect", "--format", "ngsim", s(&csv)]);
    assert_ok(&output);
    assert!(stdout(&output).contains("vehicles"));
}

#[test]
fn bad_inputs_fail_with_one_line_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nothing_here");
    let output = mmntp(&["inspect", "--format", "highd", s(&missing)]);
    assert_clean_failure(&output, "nothing_here");

    let missing_xml = tmp.path().join("absent.xml");
    let output = mmntp(&["inspect", "--format", "commonroad", s(&missing_xml)]);
    assert_clean_failure(&output, "absent.xml");

    // A truncated tracks.csv: the last row cut in the middle.
    let highd = tmp.path().join("highd");
    assert_ok(&simulate_tiny(&highd));
    let tracks = highd.join("01_tracks.csv");
    let text = std::fs::read_to_string(&tracks).unwrap();
    let cut = text.trim_end().rfind(',').unwrap();
    std::fs::write(&tracks, &text[..cut]).unwrap();
    let output = mmntp(&["inspect", "--format", "highd", s(&highd)]);
    assert_clean_failure(&output, "01_tracks.csv");
    let dataset = tmp.path().join("dataset");
    let output = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&tracks),
        "--out",
        s(&dataset),
    ]);
    assert_clean_failure(&output, "01_tracks.csv");
    assert!(!dataset.exists(), "no dataset from a broken input");

    // Unknown format name: a clap usage error (exit 2), no panic.
    let output = mmntp(&["inspect", "--format", "waymo", s(&highd)]);
    assert_eq!(output.status.code(), Some(2));
    assert!(stderr(&output).contains("waymo"));
    assert!(!stderr(&output).contains("panicked"));

    if let Some(real) = real_data() {
        let xml = real.join("commonroad_ngsim_us101/USA_US101-3_4_T-1.xml");
        let output = mmntp(&["inspect", "--format", "highd", s(&xml)]);
        assert_clean_failure(&output, "USA_US101-3_4_T-1.xml");
        let csv =
            real.join("ngsim_portal_export_sample/ngsim_peachtree_portal_export_first5000.csv");
        let output = mmntp(&["inspect", "--format", "commonroad", s(&csv)]);
        assert_clean_failure(&output, "ngsim_peachtree_portal_export_first5000.csv");
        let output = mmntp(&["inspect", "--format", "ngsim", s(&xml)]);
        assert_clean_failure(&output, "USA_US101-3_4_T-1.xml");
    }
}

#[test]
fn every_command_has_help() {
    for command in ["simulate", "inspect", "prepare"] {
        let output = mmntp(&[command, "--help"]);
        assert_ok(&output);
        let help = stdout(&output);
        assert!(help.contains("--format") || command == "simulate", "{help}");
        assert!(help.contains("--help"));
    }
    let help = stdout(&mmntp(&["simulate", "--help"]));
    for option in [
        "--out",
        "--recordings",
        "--minutes",
        "--lanes",
        "--seed",
        "--flow",
        "--noise",
        "--profile",
        "--frame-rate",
    ] {
        assert!(help.contains(option), "{option} missing from {help}");
    }
    let help = stdout(&mmntp(&["prepare", "--help"]));
    for option in ["--out", "--seed", "--export-npz", "--location"] {
        assert!(help.contains(option), "{option} missing from {help}");
    }
    // A usage error exits 2.
    assert_eq!(mmntp(&["simulate"]).status.code(), Some(2));
}

#[test]
fn simulate_rejects_bad_options_in_one_sentence() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let output = mmntp(&["simulate", "--out", s(&out), "--lanes", "9"]);
    assert_clean_failure(&output, "lanes");
    let output = mmntp(&["simulate", "--out", s(&out), "--recordings", "0"]);
    assert_clean_failure(&output, "--recordings");
}

#[test]
fn inspect_exid_fixtures_by_directory_and_by_file() {
    let fixtures = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../mmntp-data/tests/fixtures/exid"
    );
    let output = mmntp(&["inspect", "--format", "exid", fixtures, "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
    let recordings = json["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), 2);
    // Fixture 01 (make_fixture.py): 4 tracks on both carriageways, frames 0-4 at 25 Hz.
    assert_eq!(recordings[0]["vehicles"], 4);
    assert_eq!(recordings[0]["frames"], 5);
    assert_eq!(recordings[0]["frame_rate"], 25.0);
    assert_eq!(recordings[0]["directions"].as_array().unwrap().len(), 2);

    // One recording by its tracks file.
    let one = format!("{fixtures}/02_tracks.csv");
    let output = mmntp(&["inspect", "--format", "exid", &one, "--json"]);
    assert_ok(&output);
    let json: Value = serde_json::from_str(&stdout(&output)).unwrap();
    assert_eq!(json["recordings"].as_array().unwrap().len(), 1);
    assert_eq!(json["vehicles"], 2);
}

#[test]
fn a_closed_stdout_is_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("highd");
    let mut child = Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args([
            "simulate",
            "--out",
            s(&out),
            "--recordings",
            "2",
            "--minutes",
            "0.5",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Like `mmntp simulate ... | head -0`: the reader is gone before the first line.
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(!stderr(&output).contains("panicked"));
    // The work is done all the same.
    assert!(out.join("02_tracks.csv").is_file());
}

/// `mmntp --version` names the commit it was built from; `completions` and `man` write a
/// script and a manual page that know every subcommand.
#[test]
fn version_names_the_commit_and_completions_and_man_page_list_the_subcommands() {
    let out = mmntp(&["--version"]);
    assert!(out.status.success());
    let version = String::from_utf8_lossy(&out.stdout).into_owned();
    let head = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    match head {
        // The binary of this test run was built from this checkout (cargo reruns the build
        // script when HEAD moves).
        Some(commit) => assert!(version.contains(&format!("(commit {commit})")), "{version}"),
        None => assert!(version.contains("(commit unknown)"), "{version}"),
    }
    let subcommands = [
        "simulate", "prepare", "train", "evaluate", "predict", "plot", "info",
    ];
    let out = mmntp(&["completions", "bash"]);
    assert!(out.status.success());
    let script = String::from_utf8_lossy(&out.stdout);
    assert!(script.contains("complete -F"), "{script}");
    for sub in subcommands {
        assert!(script.contains(sub), "completions lack {sub}");
    }
    let out = mmntp(&["man"]);
    assert!(out.status.success());
    let page = String::from_utf8_lossy(&out.stdout);
    assert!(
        page.starts_with(".ie") || page.contains(".TH mmntp"),
        "{}",
        &page[..200.min(page.len())]
    );
    for sub in subcommands {
        assert!(page.contains(sub), "the man page lacks {sub}");
    }
    assert!(!mmntp(&["completions", "no-such-shell"]).status.success());
}

#[test]
fn an_empty_split_is_a_warning_and_plain_words_name_what_a_path_is_not() {
    let tmp = tempfile::tempdir().unwrap();
    // Half a minute of light traffic: the CS-LSTM split leaves no vehicle id in val.
    let highd = tmp.path().join("highd");
    assert_ok(&mmntp(&[
        "simulate",
        "--out",
        s(&highd),
        "--recordings",
        "1",
        "--minutes",
        "0.5",
        "--profile",
        "motorway",
        "--lanes",
        "2",
        "--flow",
        "250",
        "--seed",
        "3",
    ]));
    let data = tmp.path().join("data");
    let output = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&highd),
        "--out",
        s(&data),
        "--no-balance",
    ]);
    assert_ok(&output);
    let dataset = Dataset::load(&data).unwrap();
    assert_eq!(
        dataset.val.len(),
        0,
        "the fixture is meant to leave val empty"
    );
    assert!(!dataset.train.is_empty() && !dataset.test.is_empty());
    let err = stderr(&output);
    assert!(
        err.contains("warning: the val split has no windows"),
        "{err}"
    );
    assert!(!err.contains("the train split has no") && !err.contains("the test split has no"));

    // A directory without meta.json is "not a dataset directory", not an os error.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let output = mmntp(&[
        "train",
        "--data",
        s(&empty),
        "--out",
        s(&tmp.path().join("run")),
    ]);
    assert_eq!(output.status.code(), Some(1));
    let err = stderr(&output);
    assert!(
        err.contains("is not a dataset directory") && err.contains("mmntp prepare"),
        "{err}"
    );
    assert!(!err.contains("os error"), "{err}");

    // A file that is not a checkpoint says so.
    let not_checkpoint = tmp.path().join("notes.safetensors");
    std::fs::write(&not_checkpoint, "hello").unwrap();
    let output = mmntp(&["info", s(&not_checkpoint)]);
    assert_eq!(output.status.code(), Some(1));
    let err = stderr(&output);
    assert!(
        err.contains("notes.safetensors: not an mmntp checkpoint"),
        "{err}"
    );
}
