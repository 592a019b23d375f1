//! highD recordings: `XX_tracks.csv`, `XX_tracksMeta.csv`, `XX_recordingMeta.csv`.
//!
//! The reader maps the three files onto [`Recording`] (which is the highD model, so no
//! coordinates change) and checks them on the way: columns are found by header name, and
//! every malformed cell, ragged row, unknown track or broken frame sequence is a
//! [`DataError`] naming the file, the 1-based line and the column. The writer produces the
//! same three files with every highD column filled, so the synthetic highway and converted
//! datasets can be read by any highD tool.
//!
//! Formats: `shared/docs/DATA-FORMATS.md` section 2.
//!
//! ```
//! # fn main() -> Result<(), mmntp_data::DataError> {
//! let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/highd");
//! assert_eq!(mmntp_data::find_highd_recordings(dir)?, ["01"]);
//! let recording = mmntp_data::read_highd(dir, "01")?;
//! assert_eq!(recording.tracks.len(), 4);
//! let out = tempfile::tempdir().unwrap();
//! mmntp_data::write_highd(out.path(), &recording, &Default::default())?;
//! assert_eq!(mmntp_data::read_highd(out.path(), "01")?, recording);
//! # Ok(())
//! # }
//! ```
//!
//! [`Recording`]: crate::Recording
//! [`DataError`]: crate::DataError

mod read;
mod tracks_file;
mod write;

pub use read::{find_highd_recordings, read_highd, read_highd_with};
pub use write::{write_highd, write_highd_with};

use std::path::{Path, PathBuf};

/// The descriptive part of `XX_recordingMeta.csv` that [`Recording`] does not hold. The
/// totals (`duration`, `numVehicles`, ...) are not stored: the writer derives them.
///
/// [`Recording`]: crate::Recording
#[derive(Debug, Clone, PartialEq)]
pub struct HighdRecordingMeta {
    /// highD `locationId` (1-6 for the real sites).
    pub location_id: i64,
    /// m/s; `None` where highD writes `-1` (no limit).
    pub speed_limit: Option<f64>,
    /// `MM.YYYY`, as highD writes it.
    pub month: String,
    /// `Mon`..`Sun`.
    pub week_day: String,
    /// `hh:mm`.
    pub start_time: String,
}

impl Default for HighdRecordingMeta {
    /// What the synthetic highway writes: location 0 (not a real site), no speed limit.
    fn default() -> Self {
        HighdRecordingMeta {
            location_id: 0,
            speed_limit: None,
            month: "01.2020".into(),
            week_day: "Mon".into(),
            start_time: "12:00".into(),
        }
    }
}

/// What to do with a track whose rows are not one row per frame in increasing order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameRepair {
    /// Any frame that goes backwards, repeats or skips is an error (the default: real
    /// highD files never need repair, so needing it means the file is not what it claims).
    #[default]
    Reject,
    /// Drop rows of `XX_tracks.csv` with a missing value (NaN, an infinity or an empty
    /// cell) in a column the reader uses, sort each track's rows by frame, drop repeated
    /// frames (the first row in the file wins), and fill skipped frames of up to 5 s by
    /// linear interpolation of positions, velocities and accelerations (lane and neighbours
    /// carried from the earlier row); rows dropped at a track's start or end shorten it.
    /// What was done is counted in [`FrameRepairs`]. Missing values in the metadata files
    /// and text that is no number at all stay errors.
    SortAndFill,
}

/// Reader options.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HighdReadOptions {
    pub frame_repair: FrameRepair,
}

/// What [`FrameRepair::SortAndFill`] changed (all zero for a clean file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRepairs {
    /// Tracks that needed any repair.
    pub tracks_repaired: usize,
    /// Rows whose frame was not greater than the previous row's of the same track.
    pub rows_out_of_order: usize,
    /// Rows dropped because their track already had a row for that frame.
    pub duplicate_rows_dropped: usize,
    /// Rows added by interpolation to close gaps.
    pub frames_interpolated: usize,
    /// Rows dropped because a column the reader uses held NaN, an infinity or nothing; the
    /// gap inside the track is then interpolated like any other (ends are cut off).
    pub rows_with_missing_values: usize,
}

/// Everything [`read_highd_with`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct HighdRead {
    pub recording: crate::Recording,
    pub meta: HighdRecordingMeta,
    pub repairs: FrameRepairs,
}

/// The three file paths of recording `id` in `dir`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HighdPaths {
    pub tracks: PathBuf,
    pub tracks_meta: PathBuf,
    pub recording_meta: PathBuf,
}

impl HighdPaths {
    pub fn new(dir: impl AsRef<Path>, id: &str) -> Self {
        let dir = dir.as_ref();
        HighdPaths {
            tracks: dir.join(format!("{id}_tracks.csv")),
            tracks_meta: dir.join(format!("{id}_tracksMeta.csv")),
            recording_meta: dir.join(format!("{id}_recordingMeta.csv")),
        }
    }
}

/// Writer options.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HighdWriteOptions {
    /// Digits after the decimal point for real-valued columns (highD uses 2).
    pub decimals: u32,
}

impl Default for HighdWriteOptions {
    fn default() -> Self {
        HighdWriteOptions { decimals: 2 }
    }
}
