//! The integration tests of `mmntp-plan`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-plan --test plan <file>::` runs one file's tests.

mod common;
mod osqp_peer;
mod planner;
mod tree_qp;
