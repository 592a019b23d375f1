//! A short, fixed-seed run of every fuzz target in the normal suite (the long runs are
//! `cargo xtask fuzz`): a fixed number of mutants, never a panic.

use std::time::Duration;

use mmntp_integration_tests::{fuzz, TARGETS};

#[test]
fn every_target_survives_a_short_fixed_seed_run() {
    let findings = tempfile::tempdir().unwrap();
    for target in TARGETS {
        match fuzz(target, Duration::from_secs(60), 150, 7, findings.path()) {
            Ok(report) => {
                assert_eq!(report.iterations, 150, "{target}");
                assert!(report.panics.is_empty(), "{target}: {:?}", report.panics);
                // The mutants are mostly broken: a reader accepting all of them is not
                // reading them.
                assert!(report.rejected > 0, "{target} rejected nothing");
            }
            // Only the CommonRoad seed comes from ../shared/data.
            Err(e) => {
                assert_eq!(target, "commonroad", "{e}");
                println!("skipped {target}: {e}");
            }
        }
    }
}
