//! The crate's one error type: every variant names the file, and the row (1-based line in
//! the file) and column wherever the input has them, so a user can open the file and look.

use std::path::PathBuf;

/// Anything that can go wrong while reading or converting a recording.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A CSV-level failure (bad quoting, invalid UTF-8 in a header...).
    #[error("{}, row {row}: {message}", path.display())]
    Csv {
        path: PathBuf,
        row: usize,
        message: String,
    },

    /// The file has no data rows (empty, or a header only).
    #[error("{}: no data rows (empty file or header only)", path.display())]
    Empty { path: PathBuf },

    #[error("{}: missing column `{column}`", path.display())]
    MissingColumn { path: PathBuf, column: String },

    /// A row with fewer (or, for positional formats, more) cells than the layout needs.
    #[error("{}, row {row}: expected {expected} columns, found {found}{}", path.display(),
        if *.positional { " (the headerless NGSIM text layout is positional: Vehicle_ID, Frame_ID, ..., Time_Headway)" } else { "" })]
    TruncatedRow {
        path: PathBuf,
        row: usize,
        expected: usize,
        found: usize,
        positional: bool,
    },

    /// A cell that is not a finite number of the expected kind (integer or real).
    #[error("{}, row {row}, column `{column}`: `{value}` is not a valid {expected}", path.display())]
    InvalidNumber {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
        expected: &'static str,
    },

    /// A cell whose value is well-formed but not allowed (a negative length, an unknown
    /// driving direction...).
    #[error("{}, row {row}, column `{column}`: {message}", path.display())]
    InvalidValue {
        path: PathBuf,
        row: usize,
        column: String,
        message: String,
    },

    /// The same vehicle appears twice in one frame.
    #[error("{}, row {row}, column `{column}`: vehicle {vehicle} appears twice in frame {frame} (first at row {first_row})", path.display())]
    DuplicateFrame {
        path: PathBuf,
        row: usize,
        column: String,
        vehicle: i64,
        frame: i64,
        first_row: usize,
    },

    /// A multi-location NGSIM export was read without choosing a location, or with one that
    /// is not in the file.
    #[error("{}: {}; locations present: {}", path.display(),
        match requested { Some(l) => format!("location `{l}` not found"), None => "several locations and none chosen (set `location`)".to_string() },
        present.join(", "))]
    Location {
        path: PathBuf,
        requested: Option<String>,
        present: Vec<String>,
    },

    /// Not well-formed XML.
    #[error("{}, line {line}, column {column}: malformed XML: {message}", path.display())]
    Xml {
        path: PathBuf,
        line: u32,
        column: u32,
        message: String,
    },

    /// A required XML element or attribute is absent or malformed.
    #[error("{}, line {line}: <{element}>: {message}", path.display())]
    XmlContent {
        path: PathBuf,
        line: u32,
        element: String,
        message: String,
    },

    /// The files are individually valid but do not fit together (a track with no metadata,
    /// a map with no lanelets, a road too degenerate to define a direction...).
    #[error("{}: {message}", path.display())]
    Inconsistent { path: PathBuf, message: String },
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;
