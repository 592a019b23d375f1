//! `cargo xtask python` (the last step of `cargo xtask ci`): builds the Python package's wheel
//! and runs its pytest suite in a virtual environment made from the package registry, so a
//! clean machine with a Python 3.9+ passes.
//!
//! - The interpreter is `$MMNTP_PYTHON`, else `python3`. The venv is `target/py-venv`; pip
//!   installs maturin, pytest, numpy and jsonschema into it (once; later runs reuse it).
//!   Where that interpreter can import `torch` (a venv of its own, say), its site-packages
//!   are added to the venv by a `.pth` file, so the PyTorch tests run; otherwise they skip.
//! - The wheel is a dev build (`maturin build --profile dev`, every dependency optimised, line
//!   tables only, see `python/Cargo.toml`) in the workspace's `target/`; the python workspace
//!   builds its own copies of the crates (the wheel took 449 s here after a main-workspace
//!   change, 17 Dec 2026, the 2-core Xeon under load). A release build takes several minutes more.
//! - The tests drive the `mmntp` binary of `cargo test` (`target/debug/mmntp`).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{cargo, project_root, run};

fn python_of(venv: &Path) -> PathBuf {
    venv.join("bin").join("python")
}

/// The interpreter's output for `code`, or `None` when it fails.
fn ask(python: &Path, code: &str) -> Option<String> {
    let out = Command::new(python).args(["-c", code]).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

pub fn run_python() -> Result<(), String> {
    let root = project_root();
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target"));
    let base = PathBuf::from(std::env::var("MMNTP_PYTHON").unwrap_or_else(|_| "python3".into()));
    if ask(&base, "import sys; assert sys.version_info >= (3, 9)").is_none() {
        return Err(format!(
            "{} is not a Python 3.9 or newer: set MMNTP_PYTHON to one",
            base.display()
        ));
    }
    let venv = target.join("py-venv");
    let python = python_of(&venv);
    if !python.exists() {
        let mut make = Command::new(&base);
        make.args(["-m", "venv"]).arg(&venv);
        run(make)?;
        let mut pip = Command::new(&python);
        pip.args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "maturin>=1.5,<2",
            "pytest",
            "numpy",
            "jsonschema",
        ]);
        run(pip)?;
    }
    // The base interpreter's torch, if it has one, for the PyTorch tests.
    if ask(&base, "import torch").is_some() && ask(&python, "import torch").is_none() {
        let dirs = ask(
            &base,
            "import site; print('\\n'.join(site.getsitepackages()))",
        )
        .unwrap_or_default();
        let own = ask(&python, "import site; print(site.getsitepackages()[0])")
            .ok_or("cannot find the venv's site-packages")?;
        std::fs::write(Path::new(&own).join("mmntp-base-site.pth"), dirs + "\n")
            .map_err(|e| format!("{own}: {e}"))?;
    }
    // The binary the tests drive: the one `cargo test` builds (test profile, target/debug).
    let mut bin = cargo();
    bin.args([
        "build",
        "--profile",
        "test",
        "-p",
        "mmntp-cli",
        "--bin",
        "mmntp",
    ]);
    run(bin)?;
    let wheels = target.join("wheels");
    let mut build = Command::new(&python);
    build
        .args(["-m", "maturin", "build", "--profile", "dev", "--quiet"])
        .arg("--manifest-path")
        .arg(root.join("python").join("Cargo.toml"))
        .arg("--out")
        .arg(&wheels)
        .arg("--interpreter")
        .arg(&python)
        .env("CARGO_TARGET_DIR", &target);
    let started = std::time::Instant::now();
    run(build)?;
    eprintln!(
        "xtask: wheel built in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    let wheel = std::fs::read_dir(&wheels)
        .map_err(|e| format!("{}: {e}", wheels.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "whl"))
        .max_by_key(|p| p.metadata().and_then(|m| m.modified()).ok())
        .ok_or("maturin wrote no wheel")?;
    let mut install = Command::new(&python);
    install
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--force-reinstall",
            "--no-deps",
        ])
        .arg(&wheel);
    run(install)?;
    let mut pytest = Command::new(&python);
    pytest
        .args(["-m", "pytest", "-q", "-rs"])
        .arg(root.join("python").join("tests"))
        .env("MMNTP_BIN", target.join("debug").join("mmntp"))
        .current_dir(&root);
    run(pytest)
}
