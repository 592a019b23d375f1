//! Helpers shared by the CLI's integration tests: run the built binary, paths as arguments.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs the built `mmntp` binary with `args` and collects its output.
pub fn mmntp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args(args)
        .output()
        .expect("the mmntp binary runs")
}

/// A temporary path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}
