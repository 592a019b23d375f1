//! The everyday CLI: `--format` told from the files, options of another format refused,
//! `-q` and `-v`.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use crate::common::{mmntp, s, tiny_run, TinyRun};

fn fixture() -> &'static TinyRun {
    static FIXTURE: OnceLock<TinyRun> = OnceLock::new();
    FIXTURE.get_or_init(|| tiny_run(11))
}

fn data_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../mmntp-data/tests/fixtures")
        .join(name)
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn ok(output: &Output) -> String {
    assert!(output.status.success(), "mmntp failed: {}", stderr(output));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// Exit 1 and one `error:` line holding every one of `names`.
fn fails_naming(output: &Output, names: &[&str]) {
    let err = stderr(output);
    assert_eq!(output.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with("error: ") && err.lines().count() == 1,
        "{err}"
    );
    for name in names {
        assert!(err.contains(name), "{name:?} not in: {err}");
    }
}

#[test]
fn without_format_inspect_reads_each_format_as_with_it() {
    let ngsim = data_fixture("ngsim/us101_small.txt");
    let mut cases = vec![
        (fixture().highd.clone(), "highd"),
        (data_fixture("highd"), "highd"),
        (data_fixture("highd/01_tracks.csv"), "highd"),
        (data_fixture("exid"), "exid"),
        (ngsim, "ngsim"),
    ];
    let us101 = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real/commonroad_ngsim_us101/USA_US101-1_1_T-1.xml");
    if us101.is_file() {
        cases.push((us101, "commonroad"));
    } else {
        mmntp_io::report_skip(&format!(
            "{} is absent (a user's clone has no shared data): CommonRoad left out",
            us101.display()
        ));
    }
    for (input, format) in cases {
        let told = ok(&mmntp(&["inspect", "--json", s(&input)]));
        let given = ok(&mmntp(&[
            "inspect",
            "--json",
            "--format",
            format,
            s(&input),
        ]));
        assert_eq!(told, given, "{}", input.display());
        let json: serde_json::Value = serde_json::from_str(&told).unwrap();
        assert_eq!(json["format"], format, "{}", input.display());
    }
}

#[test]
fn inputs_of_two_formats_or_of_none_ask_for_the_format() {
    let tmp = tempfile::tempdir().unwrap();
    let ngsim = data_fixture("ngsim/us101_small.txt");
    let highd = data_fixture("highd");
    fails_naming(
        &mmntp(&["inspect", s(&highd), s(&ngsim)]),
        &[
            "us101_small.txt: holds NGSIM recordings but",
            "holds highD",
            "give --format",
        ],
    );
    let notes = tmp.path().join("notes.csv");
    std::fs::write(&notes, "a,b\n1,2\n").unwrap();
    fails_naming(
        &mmntp(&["prepare", s(&notes), "--out", s(&tmp.path().join("ds"))]),
        &[
            "notes.csv: cannot tell its format",
            "--format highd, ngsim, commonroad or exid",
        ],
    );
    assert!(!tmp.path().join("ds").exists());
    // Given, the format is not second-guessed: the NGSIM file read as highD fails as before.
    fails_naming(
        &mmntp(&["inspect", "--format", "highd", s(&ngsim)]),
        &["us101_small.txt"],
    );
}

#[test]
fn an_option_of_another_format_is_an_error_not_ignored() {
    let f = fixture();
    fails_naming(
        &mmntp(&["inspect", "--location", "us-101", s(&f.highd)]),
        &["--location us-101 applies to NGSIM portal CSVs only, not to highD inputs"],
    );
    let out = f.root.join("everyday-pred.json");
    let tracks = f.highd.join("01_tracks.csv");
    fails_naming(
        &mmntp(&[
            "predict",
            "--checkpoint",
            s(&f.checkpoint),
            s(&tracks),
            "--recording",
            "02",
            "--out",
            s(&out),
        ]),
        &["--recording 02", "01_tracks.csv is one recording already"],
    );
    assert!(!out.exists());
    // The same recording picked from its directory is what the file gives.
    let from_dir = f.root.join("everyday-dir.json");
    let from_file = f.root.join("everyday-file.json");
    ok(&mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.checkpoint),
        s(&f.highd),
        "--recording",
        "01",
        "--out",
        s(&from_dir),
    ]));
    ok(&mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.checkpoint),
        s(&tracks),
        "--out",
        s(&from_file),
    ]));
    let read = |p: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (a, b) = (read(&from_dir), read(&from_file));
    assert!(!a["vehicles"].as_array().unwrap().is_empty());
    assert_eq!(a["vehicles"], b["vehicles"]);
}

#[test]
fn quiet_says_nothing_and_verbose_says_what_was_read() {
    let f = fixture();
    let svg = f.root.join("everyday-training.svg");
    let normal = mmntp(&["plot", "training", s(&f.run), "--out", s(&svg)]);
    ok(&normal);
    assert!(stderr(&normal).contains("wrote "), "{}", stderr(&normal));
    std::fs::remove_file(&svg).unwrap();
    let quiet = mmntp(&["-q", "plot", "training", s(&f.run), "--out", s(&svg)]);
    ok(&quiet);
    assert_eq!(stderr(&quiet), "");
    assert!(svg.is_file(), "-q still does the work");

    let plain = mmntp(&["inspect", s(&f.highd)]);
    let verbose = mmntp(&["inspect", s(&f.highd), "--verbose"]);
    assert_eq!(ok(&plain), ok(&verbose), "-v changes stderr only");
    let err = stderr(&verbose);
    assert!(
        err.contains("format: highD (told from the inputs)"),
        "{err}"
    );
    assert!(
        err.contains("01_tracks.csv (01): ") && err.contains(" vehicles, "),
        "{err}"
    );
    assert!(!stderr(&plain).contains("told from the inputs"));

    let both = mmntp(&["-q", "-v", "inspect", s(&f.highd)]);
    assert_eq!(both.status.code(), Some(2), "{}", stderr(&both));
}
