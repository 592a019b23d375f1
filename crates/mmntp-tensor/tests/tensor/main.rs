//! The integration tests of `mmntp-tensor`, one binary (one link) with a module per file;
//! `cargo test -p mmntp-tensor --test tensor <file>::` runs one file's tests.

mod autograd;
mod common;
mod embedded;
mod forward;
mod gradcheck;
mod numerical_guards;
mod xor;
