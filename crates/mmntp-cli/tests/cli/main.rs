//! The integration tests of `mmntp-cli`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-cli --test cli <file>::` runs one file's tests.

mod bad_input;
mod baselines;
mod cli_data;
mod cli_experiment;
mod common;
mod coordinates;
mod cross_dataset;
mod everyday;
mod fine_tune;
mod hostile;
mod plan;
mod plan_eval;
mod plot_scene;
mod predict;
mod predictions_file;
mod report;
mod resume;
