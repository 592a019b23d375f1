//! How much a command says on stderr, set once from the global `-q`/`-v` flags.
//!
//! - `-q`: errors and warnings only (no progress bars, no "wrote ..." lines);
//! - default: also what was done (files written, timings, the training log) and progress bars;
//! - `-v`: also details (the format told from the inputs, every recording read with its size
//!   and time, each checkpoint's configuration as it is scored).
//!
//! Results a command is asked for go to stdout whatever the level.

use std::sync::atomic::{AtomicU8, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A level of [`set`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Quiet = 0,
    Normal = 1,
    Verbose = 2,
}

static LEVEL: AtomicU8 = AtomicU8::new(Level::Normal as u8);

/// Sets the level for the rest of the process.
pub fn set(level: Level) {
    LEVEL.store(level as u8, Ordering::Relaxed);
}

/// Whether messages of `level` are shown.
pub fn shows(level: Level) -> bool {
    LEVEL.load(Ordering::Relaxed) >= level as u8
}

/// `eprintln!` unless `-q`: what a command did.
macro_rules! note {
    ($($arg:tt)*) => {
        if $crate::log::shows($crate::log::Level::Normal) {
            eprintln!($($arg)*);
        }
    };
}
pub(crate) use note;

/// `eprintln!` with `-v` only: details.
macro_rules! detail {
    ($($arg:tt)*) => {
        if $crate::log::shows($crate::log::Level::Verbose) {
            eprintln!($($arg)*);
        }
    };
}
pub(crate) use detail;

/// A progress bar of `len` units on stderr in `template` (indicatif's syntax), hidden with
/// `-q` and wherever stderr is not a terminal.
pub fn bar(len: u64, template: &str) -> Result<ProgressBar, String> {
    let bar = if shows(Level::Normal) {
        ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(template).map_err(|e| e.to_string())?);
    Ok(bar)
}
