//! The crate's one error type.
//!
//! File errors name the file (`path`), and where it applies the 1-based `row` and the
//! `column`. Errors about an in-memory [`crate::Recording`] name the recording and, where it
//! applies, the track, since such a recording need not have come from a file.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: dataset format version {found}, this build reads version {expected}; \
         prepare the dataset again"
    )]
    FormatVersion {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("{path}: not an mmntp dataset file (wrong magic bytes)")]
    NotADataset { path: PathBuf },
    #[error("{path}: corrupt or truncated dataset file: {reason}")]
    CorruptDataset { path: PathBuf, reason: String },
    #[error("{path}: {source}")]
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
    #[error(
        "the training split has no windows: too few or too short tracks, or (with balancing) \
         no lane changes to balance with"
    )]
    NoTrainingWindows,
    #[error("invalid configuration: {reason}")]
    Config { reason: String },
}
