//! Corrupted NGSIM and exiD input gives an error or a recording, never a panic.

use std::path::Path;

use mmntp_data::{read_exid, read_ngsim, ExidOptions, NgsimOptions};
use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use std::sync::atomic::{AtomicUsize, Ordering};

const TOKENS: [&str; 12] = [
    "NaN",
    "-",
    "1e400",
    "",
    " ",
    "\n",
    "99999999999999999999",
    "-1",
    ",",
    ";",
    "0",
    "-9223372036854775808",
];

/// Replaces the cell-sized span at `at` with a token.
fn corrupt(text: &str, at: usize, len: usize, token: &str) -> String {
    let bytes = text.as_bytes();
    let start = at % bytes.len();
    let end = (start + len).min(bytes.len());
    let mut out = bytes[..start].to_vec();
    out.extend_from_slice(token.as_bytes());
    out.extend_from_slice(&bytes[end..]);
    String::from_utf8_lossy(&out).into_owned()
}

fn fixture(rel: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(rel),
    )
    .unwrap()
}

/// Runs `check` on 64 draws of `strategy` (proptest's runner: the seed and the regression
/// file as for `proptest!`) and returns how many it rejected (`check` gave `Err`).
fn rejections<S: Strategy>(strategy: S, check: impl Fn(S::Value) -> bool) -> usize {
    let rejected = AtomicUsize::new(0);
    let mut runner = TestRunner::new(ProptestConfig {
        cases: CASES,
        source_file: Some(file!()),
        ..ProptestConfig::default()
    });
    runner
        .run(&strategy, |value| {
            if !check(value) {
                rejected.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    rejected.into_inner()
}

const CASES: u32 = 64;

fn edits() -> impl Strategy<Value = Vec<(usize, usize, usize)>> {
    prop::collection::vec((0usize..100_000, 0usize..12, 0usize..12), 1..4)
}

#[test]
fn corrupted_ngsim_text_never_panics() {
    let rejected = rejections(edits(), |edits| {
        let dir = tempfile::tempdir().unwrap();
        let mut text = fixture("ngsim/us101_small.txt");
        for (at, len, token) in edits {
            text = corrupt(&text, at, len, TOKENS[token]);
        }
        let p = dir.path().join("t.txt");
        std::fs::write(&p, &text).unwrap();
        read_ngsim(&p, &NgsimOptions::default()).is_ok()
    });
    // A reader that accepted garbage would reject nothing.
    assert!(
        rejected >= CASES as usize / 2,
        "rejected {rejected} of {CASES}"
    );
}

#[test]
fn corrupted_exid_never_panics() {
    let rejected = rejections((0usize..4, edits()), |(file, edits)| {
        let dir = tempfile::tempdir().unwrap();
        let names = [
            "01_tracks.csv",
            "01_tracksMeta.csv",
            "01_recordingMeta.csv",
            "tiny_map.osm",
        ];
        for (k, name) in names.iter().enumerate() {
            let mut text = fixture(&format!("exid/{name}"));
            if k == file {
                for &(at, len, token) in &edits {
                    text = corrupt(&text, at, len, TOKENS[token]);
                }
            }
            std::fs::write(dir.path().join(name), text).unwrap();
        }
        let options = ExidOptions {
            map: Some(dir.path().join("tiny_map.osm")),
            ..Default::default()
        };
        let with_map = read_exid(dir.path(), "01", &options).is_ok();
        let without = read_exid(dir.path(), "01", &ExidOptions::default()).is_ok();
        with_map && without
    });
    assert!(
        rejected >= CASES as usize / 2,
        "rejected {rejected} of {CASES}"
    );
}
