//! Corrupted CommonRoad XML gives an error or a recording, never a panic (mutations of the
//! real 2018b scenario; skipped when `../shared/data` is absent).

use std::path::Path;

use mmntp_data::read_commonroad;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use std::sync::atomic::{AtomicUsize, Ordering};

const TOKENS: [&str; 10] = [
    "NaN",
    "-",
    "1e400",
    "",
    "<",
    "</x>",
    "<point>",
    "99999999999999999999",
    "0.0",
    "\"1\"",
];

/// The real scenario's text; `None` (reported as a skip) only when `../shared/data` itself
/// is absent: a missing file in a present folder fails the test.
fn scenario() -> Option<String> {
    let base = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data"));
    if !base.is_dir() {
        mmntp_io::report_skip(&format!("{} is absent", base.display()));
        return None;
    }
    let p = base.join("real/commonroad_ngsim_us101/USA_US101-32_1_T-1.xml");
    Some(
        std::fs::read_to_string(&p)
            .unwrap_or_else(|e| panic!("{}: {e} (the data folder exists)", p.display())),
    )
}

const CASES: u32 = 64;

#[test]
fn corrupted_scenarios_never_panic() {
    let Some(original) = scenario() else {
        return;
    };
    let strategy = prop::collection::vec((0usize..1_000_000, 0usize..16, 0usize..10), 1..4);
    let rejected = AtomicUsize::new(0);
    let mut runner = TestRunner::new(ProptestConfig {
        cases: CASES,
        source_file: Some(file!()),
        ..ProptestConfig::default()
    });
    runner
        .run(&strategy, |edits| {
            let mut text = original.clone();
            for (at, len, token) in edits {
                let start = at % text.len();
                let end = (start + len).min(text.len());
                if text.is_char_boundary(start) && text.is_char_boundary(end) {
                    text.replace_range(start..end, TOKENS[token]);
                }
            }
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("s.xml");
            std::fs::write(&p, &text).unwrap();
            if read_commonroad(&p).is_err() {
                rejected.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    let rejected = rejected.into_inner();
    // A reader that accepted garbage would reject nothing.
    assert!(
        rejected >= CASES as usize / 2,
        "rejected {rejected} of {CASES}"
    );
}
