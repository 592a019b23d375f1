//! `fuzz [--seconds S] [--seed N] [TARGET...]`: the random-mutation fuzzer (see the
//! library's docs); `cargo xtask fuzz` runs it in release mode. Exit code 1 when any input
//! made a reader panic.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use mmntp_integration_tests::{fuzz, TARGETS};

fn main() -> ExitCode {
    let mut seconds = 10.0f64;
    let mut seed = 0u64;
    let mut targets = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        let parsed = match arg.as_str() {
            "--seconds" => value("--seconds").and_then(|v| {
                v.parse::<f64>()
                    .ok()
                    .filter(|s| s.is_finite() && *s > 0.0)
                    .map(|s| seconds = s)
                    .ok_or_else(|| format!("--seconds {v}: expected a positive number"))
            }),
            "--seed" => value("--seed").and_then(|v| {
                v.parse::<u64>()
                    .map(|s| seed = s)
                    .map_err(|_| format!("--seed {v}: expected an integer"))
            }),
            t if TARGETS.contains(&t) => {
                targets.push(t.to_string());
                Ok(())
            }
            other => Err(format!(
                "unknown argument `{other}` (targets: {})",
                TARGETS.join(", ")
            )),
        };
        if let Err(e) = parsed {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    }
    if targets.is_empty() {
        targets = TARGETS.iter().map(|t| t.to_string()).collect();
    }
    let findings = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fuzz-findings");
    let mut failed = false;
    println!(
        "{:<11} {:>8} {:>8} {:>9} {:>9} {:>7}",
        "target", "seconds", "inputs", "accepted", "rejected", "panics"
    );
    for target in &targets {
        match fuzz(
            target,
            Duration::from_secs_f64(seconds),
            u64::MAX,
            seed,
            &findings,
        ) {
            Ok(report) => {
                println!(
                    "{:<11} {:>8.1} {:>8} {:>9} {:>9} {:>7}",
                    report.target,
                    report.seconds,
                    report.iterations,
                    report.accepted,
                    report.rejected,
                    report.panics.len()
                );
                for (message, dir) in &report.panics {
                    println!("  panic: {message}\n    input: {}", dir.display());
                }
                failed |= !report.panics.is_empty();
            }
            Err(e) => println!("{target:<11} skipped: {e}"),
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
