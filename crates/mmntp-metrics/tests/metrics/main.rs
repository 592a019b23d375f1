//! The integration tests of `mmntp-metrics`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-metrics --test metrics <file>::` runs one file's tests.

mod bad_input;
mod coverage;
mod hand_worked;
mod linear;
mod properties;
mod real_ngsim;
mod reference_case;
mod reports;
