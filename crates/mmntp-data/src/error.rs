//! The crate's one error type: every variant names the file, and the row (1-based line in
//! the file) and column wherever the input has them, so a user can open the file and look.

use std::path::PathBuf;

/// Anything that can go wrong while reading, writing or generating a recording.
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

    /// Two header cells name the same column: which one is meant is unknowable.
    #[error("{}: column `{column}` appears twice in the header", path.display())]
    DuplicateColumn { path: PathBuf, column: String },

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

    /// A cell that is not a number of the expected kind (integer or real).
    #[error("{}, row {row}, column `{column}`: `{value}` is not a valid {expected}", path.display())]
    InvalidNumber {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
        expected: &'static str,
    },

    /// A cell that parses as a number but is NaN or infinite.
    #[error("{}, row {row}, column `{column}`: `{value}` is not finite", path.display())]
    NonFinite {
        path: PathBuf,
        row: usize,
        column: String,
        value: String,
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

    /// A trajectory row whose vehicle id has no metadata row.
    #[error("{}, row {row}, column `{column}`: track {id} is not in {}", path.display(), meta.display())]
    UnknownTrack {
        path: PathBuf,
        row: usize,
        column: String,
        id: u32,
        meta: PathBuf,
    },

    /// A track's frames go backwards or repeat (rows must be in frame order within a track).
    #[error("{}, row {row}, column `{column}`: track {id} has frame {frame} after frame {previous} (set the reader's frame repair to sort)", path.display())]
    FrameOrder {
        path: PathBuf,
        row: usize,
        column: String,
        id: u32,
        frame: i64,
        previous: i64,
    },

    /// A track skips frames.
    #[error("{}, row {row}, column `{column}`: track {id} jumps from frame {previous} to {frame} (set the reader's frame repair to interpolate)", path.display())]
    FrameGap {
        path: PathBuf,
        row: usize,
        column: String,
        id: u32,
        frame: i64,
        previous: i64,
    },

    /// An input path that is not what its format reads (missing, a directory where one file
    /// is expected, a directory with no recordings, a file of the wrong name).
    #[error("{}: {reason}", path.display())]
    InvalidInput { path: PathBuf, reason: String },

    /// The files are individually valid but do not fit together (a track with no metadata,
    /// metadata that disagrees with the rows...).
    #[error("{}: {message}", path.display())]
    Inconsistent { path: PathBuf, message: String },

    /// A recording that cannot be written as asked (ragged columns, non-finite values...).
    #[error("{}: cannot write track {track}, column `{column}`: {message}", path.display())]
    Unwritable {
        path: PathBuf,
        track: u32,
        column: String,
        message: String,
    },

    /// A generator configuration that makes no sense.
    #[error("invalid simulation config `{field}`: {message}")]
    Config {
        field: &'static str,
        message: String,
    },

    /// A live simulation asked to drive a vehicle that is not on its road.
    #[error(
        "frame {frame}: track {track} is not on the simulated road (it has not entered the \
         recorded section yet, or it has left the road)"
    )]
    VehicleNotOnRoad { track: u32, frame: i64 },

    /// A live simulation's external vehicle given a state it cannot take, or driven before a
    /// vehicle was taken over.
    #[error("frame {frame}: external vehicle: {reason}")]
    ExternalVehicle { frame: i64, reason: String },

    // Readers of NGSIM, CommonRoad and exiD.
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

    // Prepared datasets and the sample pipeline.
    #[error(
        "{}: dataset format version {found}, this build reads version {expected}; {}",
        path.display(),
        version_advice(*found, *expected)
    )]
    FormatVersion {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("{}: not an mmntp dataset file (wrong magic bytes)", path.display())]
    NotADataset { path: PathBuf },
    #[error(
        "{} is not a dataset directory: it has no meta.json (`mmntp prepare --out DIR` makes one)",
        path.display()
    )]
    NotADatasetDirectory { path: PathBuf },
    #[error("{}: corrupt or truncated dataset file: {reason}", path.display())]
    CorruptDataset { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("recording {recording}: frame rate {frame_rate} Hz is not a whole multiple of the {step_rate} Hz step rate")]
    FrameRate {
        recording: String,
        frame_rate: f64,
        step_rate: f64,
    },
    #[error("recording {recording}: the {direction} carriageway has {markings} lane markings, at least 2 are needed")]
    LaneMarkings {
        recording: String,
        direction: &'static str,
        markings: usize,
    },
    #[error("recording {recording}, track {track}: {reason}")]
    InvalidTrack {
        recording: String,
        track: u32,
        reason: String,
    },
    /// Motion no vehicle can make (see [`crate::motion`]).
    #[error("recording {recording}, track {track}, frame {frame}: {reason}")]
    ImpossibleMotion {
        recording: String,
        track: u32,
        frame: i64,
        reason: String,
    },
    #[error(
        "the training split has no windows: too few or too short tracks, or (with balancing) \
         no lane changes to balance with"
    )]
    NoTrainingWindows,
    #[error("invalid configuration: {reason}")]
    InvalidConfig { reason: String },
    #[error(
        "recording {recording} differs from the one surveyed before (was its file changed \
         during preparation?): {reason}"
    )]
    RecordingChanged { recording: String, reason: String },
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;

/// What to do about a dataset of another format version.
fn version_advice(found: u32, expected: u32) -> &'static str {
    if found < expected {
        "prepared by an older mmntp: run mmntp prepare again"
    } else {
        "prepared by a newer mmntp: use that build or run mmntp prepare again"
    }
}
