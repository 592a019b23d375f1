//! A short, fixed-seed run of every fuzz target in the normal suite (the long runs are
//! `cargo xtask fuzz`): a fixed number of mutants, never a panic.

use std::time::Duration;

use mmntp_integration_tests::{fuzz, TARGETS};

const ITERATIONS: u64 = 150;

#[test]
fn every_target_survives_a_short_fixed_seed_run() {
    let findings = tempfile::tempdir().unwrap();
    for target in TARGETS {
        // A budget of iterations only: no wall-clock limit that a loaded machine could hit.
        match fuzz(target, Duration::MAX, ITERATIONS, 7, findings.path()) {
            Ok(report) => {
                assert_eq!(report.iterations, ITERATIONS, "{target}");
                assert!(report.panics.is_empty(), "{target}: {:?}", report.panics);
                // The mutants are mostly broken (116 to 147 of the 150 rejected at seed 7): a
                // reader accepting many of them is not reading them.
                assert!(
                    report.rejected >= ITERATIONS / 2,
                    "{target} rejected only {} of {ITERATIONS}",
                    report.rejected
                );
            }
            // Only the CommonRoad seed comes from ../shared/data.
            Err(e) => {
                assert_eq!(target, "commonroad", "{e}");
                mmntp_io::report_skip(&format!("fuzz target {target}: {e}"));
            }
        }
    }
}
