//! Standard output that survives a closed pipe (`mmntp inspect ... | head`).

use std::io::{ErrorKind, Write};

/// Writes `text` to stdout. A reader that has gone away (broken pipe) is not an error: the
/// command still finishes its work (files are written after or between prints), only the
/// rest of its report is dropped. `println!` would panic there instead.
pub fn emit(text: &str) -> Result<(), String> {
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        Err(e) if e.kind() != ErrorKind::BrokenPipe => Err(format!("writing to stdout: {e}")),
        _ => Ok(()),
    }
}

/// `println!` through [`emit`]: `outln!(out, ...)` appends a line to the `String` `out`.
macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        // Writing into a String cannot fail.
        let _ = writeln!($out, $($arg)*);
    }};
}
pub(crate) use outln;

/// Writes a file through the project's one writer ([`mmntp_io::write_file`]: atomically,
/// never over a link or an input); the error names the file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), String> {
    mmntp_io::write_file(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}
