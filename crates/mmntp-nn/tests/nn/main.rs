//! The integration tests of `mmntp-nn`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-nn --test nn <file>::` runs one file's tests.

mod bad_checkpoint;
mod common;
mod fold;
mod inference;
mod model;
mod torch_parity;
