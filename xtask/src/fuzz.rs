//! `cargo xtask fuzz [--seconds S] [--seed N] [TARGET...]`: the random-mutation fuzzer of
//! the `tests/` crate, in release mode, `S` seconds per target (default 10). There is no
//! nightly toolchain for cargo-fuzz here, so the harness is plain stable Rust; see
//! docs/RELIABILITY.md for the targets and what past runs found.

use crate::{cargo, project_root, run};

pub fn run_fuzz(args: &[String]) -> Result<(), String> {
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{HELP}");
        return Ok(());
    }
    let mut cmd = cargo();
    cmd.current_dir(project_root()).args([
        "run",
        "--release",
        "--quiet",
        "-p",
        "mmntp-integration-tests",
        "--bin",
        "fuzz",
        "--",
    ]);
    cmd.args(args);
    run(cmd)
}

const HELP: &str = "\
usage: cargo xtask fuzz [--seconds S] [--seed N] [TARGET...]

Mutates valid inputs (byte flips, truncation, deleted or repeated lines, hostile cells such
as NaN, 1e400 or i64::MIN) and runs each reader on them for S seconds per target (default
10). Prints, per target, how long it ran, how many inputs it tried and how many the reader
accepted, rejected with an error, or panicked on; inputs that panic are kept in
target/fuzz-findings/. Exit code 1 when anything panicked.

targets: highd ngsim exid commonroad checkpoint dataset dataset-checksummed (default: all)";
