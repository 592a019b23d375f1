//! Project automation: `cargo xtask <task>`.
//!
//! cargo is invoked through `$CARGO` so the same toolchain is used throughout.

mod bench;
mod docs;
mod experiment;
mod flat_json;
mod fuzz;
mod provenance;
mod python;

use std::env;
use std::path::PathBuf;
use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    let args: Vec<String> = env::args().skip(1).collect();
    let Some((task, rest)) = args.split_first() else {
        eprintln!("{HELP}");
        return ExitCode::FAILURE;
    };
    let result = match task.as_str() {
        "ci" => ci(),
        "test" => test(rest),
        "python" => python::run_python(),
        "bench" => bench::run(rest),
        "train-and-evaluate" => experiment::run_experiment(rest),
        "fuzz" => fuzz::run_fuzz(rest),
        "docs" => docs::run(rest),
        "-h" | "--help" | "help" => {
            println!("{HELP}");
            Ok(())
        }
        other => Err(format!("unknown task `{other}`\n\n{HELP}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}

const HELP: &str = "\
usage: cargo xtask <task> [args]

tasks:
  ci                      rustfmt check, clippy with -D warnings, the whole test suite, then
                          the Python package's tests
  test [CARGO TEST ARGS]  the whole test suite only (what `ci` runs after clippy), or
                          `cargo test ARGS` (e.g. `-p mmntp-data`), with a
                          fixed proptest seed (PROPTEST_RNG_SEED overrides it); ends with the
                          count and list of checks the tests skipped (data, numpy, torch absent)
  python                  build the Python wheel (python/) and run its pytest suite in
                          target/py-venv (what `ci` runs last; MMNTP_PYTHON picks the
                          interpreter, python3 by default)
  train-and-evaluate      the paper's experiment on the synthetic highway (see --help)
  fuzz [--seconds S] [TARGET]
                          random-mutation fuzzing of every reader and loader (see --help)
  bench [WHAT] [ARGS]     benchmarks, JSON on stdout; WHAT is one of
                            tensor          matmul GFLOP/s against direct faer, per-op overhead
                            data            simulation, reading and preparation throughput
                            plan [--json]   contingency-planner solve time (median, p95, max)
                                            for N = 1, 3, 6 target modes (MMNTP_BENCH_PLANS)
                            model [--preset paper|small] [--d D --heads H --ff F] [--rounds R] [--json]
                                            training and inference speed, side by side with
                                            the PyTorch peer (../shared/bench/torch_mmntp.py)
                                            when python3 with torch is available; --rounds R
                                            alternates the two R times and reports medians
                          with no WHAT, all of them
  docs [--record-run DIR] [--record-bench] [--check]
                          docs/RESULTS.md and docs/BENCHMARKS.md from the recorded results in
                          docs/sources/ (see --help)";

pub(crate) fn cargo() -> Command {
    Command::new(env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

/// The workspace root (xtask lives one level below it).
pub(crate) fn project_root() -> PathBuf {
    let manifest = env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| "xtask".into());
    PathBuf::from(manifest)
        .parent()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Writes `text` to `path` through `mmntp_io::write_file`, as every mmntp output: a temporary
/// file beside it renamed over it, a device or FIFO written through, a symbolic link or a
/// directory never replaced.
pub(crate) fn write_atomic(path: &std::path::Path, text: &str) -> Result<(), String> {
    mmntp_io::write_file(path, text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Copies `from` to `to` with [`write_atomic`]'s rules.
pub(crate) fn copy_atomic(from: &std::path::Path, to: &std::path::Path) -> Result<(), String> {
    let bytes = std::fs::read(from).map_err(|e| format!("cannot read {}: {e}", from.display()))?;
    mmntp_io::write_file(to, &bytes).map_err(|e| format!("cannot write {}: {e}", to.display()))
}

pub(crate) fn run(mut cmd: Command) -> Result<(), String> {
    eprintln!("xtask: running {cmd:?}");
    let status = cmd
        .status()
        .map_err(|e| format!("cannot start {cmd:?}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{cmd:?} failed with {status}"))
    }
}

fn ci() -> Result<(), String> {
    let mut fmt = cargo();
    fmt.args(["fmt", "--all", "--", "--check"]);
    run(fmt)?;
    let mut clippy = cargo();
    clippy.args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]);
    run(clippy)?;
    test(&[])?;
    python::run_python()
}

/// The proptest seed of `cargo xtask test` and `ci`, so a CI failure replays; `cargo test`
/// itself keeps proptest's random seeds (the hunt), and `PROPTEST_RNG_SEED` set by the caller
/// wins. A failure is kept by proptest in the `.proptest-regressions` file beside the test,
/// which is committed and replayed first on every run.
const PROPTEST_SEED: &str = "20261217";

/// `cargo test --workspace`, or `cargo test ARGS` when given arguments (one crate or test).
fn test(args: &[String]) -> Result<(), String> {
    let skips = skip_dir()?;
    let mut t = cargo();
    t.arg("test");
    if args.is_empty() {
        t.arg("--workspace");
    } else {
        t.args(args);
    }
    t.env(mmntp_io::SKIP_LOG_ENV, &skips);
    if env::var_os("PROPTEST_RNG_SEED").is_none() {
        t.env("PROPTEST_RNG_SEED", PROPTEST_SEED);
    }
    let result = run(t);
    eprint!("{}", skip_summary(&skips)?);
    result
}

/// A fresh, empty `target/test-skips`, where the tests' `mmntp_io::report_skip` leave one
/// file per skipped check.
fn skip_dir() -> Result<PathBuf, String> {
    let target = env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| project_root().join("target"));
    let dir = target.join("test-skips");
    if dir.exists() {
        std::fs::remove_dir_all(&dir)
            .map_err(|e| format!("cannot clear {}: {e}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    Ok(dir)
}

/// The skip count and one line per skipped check, sorted.
fn skip_summary(dir: &std::path::Path) -> Result<String, String> {
    let mut lines = Vec::new();
    for entry in
        std::fs::read_dir(dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))?
    {
        let path = entry.map_err(|e| e.to_string())?.path();
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        lines.extend(text.lines().map(str::to_owned));
    }
    lines.sort();
    let mut out = format!("xtask: {} skipped checks\n", lines.len());
    for line in &lines {
        out.push_str(&format!("  {line}\n"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{copy_atomic, skip_summary, write_atomic};

    #[test]
    fn the_skip_summary_counts_and_lists_every_skip_file() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            skip_summary(dir.path()).unwrap(),
            "xtask: 0 skipped checks\n"
        );
        std::fs::write(dir.path().join("skip-b"), "SKIP: t::b: numpy is absent\n").unwrap();
        std::fs::write(dir.path().join("skip-a"), "SKIP: t::a: data is absent\n").unwrap();
        assert_eq!(
            skip_summary(dir.path()).unwrap(),
            "xtask: 2 skipped checks\n  SKIP: t::a: data is absent\n  SKIP: t::b: numpy is absent\n"
        );
    }

    #[cfg(unix)]
    #[test]
    fn xtask_writers_replace_files_atomically_and_never_links_or_devices() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("bench.json");
        std::fs::write(&file, "old").unwrap();
        write_atomic(&file, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "new");
        copy_atomic(&file, &dir.path().join("copy.json")).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("copy.json")).unwrap(),
            "new"
        );
        // A symbolic link is neither replaced nor followed: its target keeps its bytes.
        let precious = dir.path().join("precious.json");
        std::fs::write(&precious, "keep").unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink(&precious, &link).unwrap();
        let e = write_atomic(&link, "x").unwrap_err();
        assert!(e.contains("link.json"), "{e}");
        assert!(copy_atomic(&file, &link).is_err());
        assert_eq!(std::fs::read_to_string(&precious).unwrap(), "keep");
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        // A directory is not replaced; a device is written through and stays one.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        assert!(write_atomic(&sub, "x").is_err());
        assert!(sub.is_dir());
        write_atomic(std::path::Path::new("/dev/null"), "through").unwrap();
        assert!(std::fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device());
        // No temporary file is left behind.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.contains("tmp")), "{names:?}");
    }
}
