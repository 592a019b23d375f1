//! One way in for recordings: a [`Format`] turns input paths into [`Unit`]s
//! ([`Format::inputs`]) and reads each unit into [`SourceRecording`]s ([`Format::read`]), the
//! one result type of every reader (the recording, how its frame maps back to the file, the
//! vehicle ids as the file writes them, what a repair changed).
//!
//! A new reader is a module beside the others (`highd/`, `ngsim.rs`, `commonroad.rs`,
//! `exid/`) converting into [`Recording`], one [`Format`] arm here (its name, how a path
//! becomes units, how a unit is read), how its files are told apart from the others' in
//! `source/detect.rs` and, if its file coordinates differ from the image frame, one
//! [`FileFrame`] arm in `source/frame.rs`.

mod detect;
mod frame;

use std::path::{Path, PathBuf};

pub use frame::FileFrame;

use crate::commonroad::read_commonroad;
use crate::exid::{read_exid, ExidOptions};
use crate::highd::HighdReadOptions;
use crate::highd::{find_highd_recordings, read_highd_with, FrameRepair, FrameRepairs};
use crate::ngsim::{read_ngsim, NgsimOptions};
use crate::{DataError, Recording};

/// The recording formats the data crate reads. The simulator writes highD files, so its
/// recordings are read as [`Format::Highd`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// highD: a directory of `XX_tracks.csv` + `XX_tracksMeta.csv` + `XX_recordingMeta.csv`,
    /// or one `XX_tracks.csv` path.
    Highd,
    /// NGSIM: one original whitespace text file or a US DOT portal CSV.
    Ngsim,
    /// CommonRoad: scenario XML files, or directories of them.
    CommonRoad,
    /// exiD: a directory of `XX_tracks.csv` recordings, or one `XX_tracks.csv` path.
    Exid,
}

/// One recording as read, with the ids its dataset gives the vehicles.
#[derive(Debug)]
pub struct SourceRecording {
    pub recording: Recording,
    /// How its image frame maps back to the file's coordinates.
    pub frame: FileFrame,
    /// CommonRoad: each track's orientation per row, as in the file (radians).
    pub orientations: Option<Vec<Vec<f64>>>,
    /// Where it came from (the tracks file or XML), for messages.
    pub path: PathBuf,
    /// Per track, the vehicle id as the source file writes it (NGSIM `Vehicle_ID`, exiD
    /// `trackId`); the model's track ids differ where a reader had to renumber.
    pub source_ids: Vec<i64>,
    /// What `--repair` changed in the highD tracks file's rows (`None` when repair was not
    /// asked for or the format is not highD).
    pub repairs: Option<FrameRepairs>,
    /// What `--repair` changed in impossible motion, any format (`None` without `--repair`;
    /// see [`crate::motion`]).
    pub motion: Option<crate::motion::MotionRepairs>,
}

impl SourceRecording {
    /// Distinct vehicles as the source counts them (a reused NGSIM id split into several
    /// tracks is still one vehicle).
    pub fn vehicles(&self) -> usize {
        let mut ids = self.source_ids.clone();
        ids.sort_unstable();
        ids.dedup();
        ids.len()
    }
}

/// One thing to read: a highD/exiD recording id in a directory, or a file.
#[derive(Debug, Clone)]
pub enum Unit {
    Recording { dir: PathBuf, id: String },
    File(PathBuf),
}

impl Unit {
    /// The file that names the unit in messages (a recording's tracks file).
    pub fn label(&self) -> String {
        match self {
            Unit::Recording { dir, id } => {
                dir.join(format!("{id}_tracks.csv")).display().to_string()
            }
            Unit::File(path) => path.display().to_string(),
        }
    }
}

/// What the readers need beyond the paths.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// NGSIM location (portal CSV with several locations).
    pub location: Option<String>,
    /// Mend isolated motion glitches (every format, [`crate::motion`]); highD also: drop
    /// rows with missing values, sort unsorted rows, drop repeated frames and interpolate
    /// short gaps instead of rejecting the file.
    pub repair: bool,
}

fn invalid(path: &Path, reason: String) -> DataError {
    DataError::InvalidInput {
        path: path.to_path_buf(),
        reason,
    }
}

impl Format {
    /// Every format, in the order the CLI lists them.
    pub const ALL: [Format; 4] = [
        Format::Highd,
        Format::Ngsim,
        Format::CommonRoad,
        Format::Exid,
    ];

    /// The dataset's own spelling, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Format::Highd => "highD",
            Format::Ngsim => "NGSIM",
            Format::CommonRoad => "CommonRoad",
            Format::Exid => "exiD",
        }
    }

    /// The one format of every input, told from what the files hold (see `source/detect.rs`):
    /// for a user who leaves the format out.
    pub fn detect(inputs: &[PathBuf]) -> Result<Format, DataError> {
        detect::detect(inputs)
    }

    /// The units the input paths stand for, in reading order.
    pub fn inputs(self, inputs: &[PathBuf]) -> Result<Vec<Unit>, DataError> {
        let mut units = Vec::new();
        for input in inputs {
            units.extend(self.expand(input)?);
        }
        Ok(units)
    }

    /// The units one input path stands for.
    fn expand(self, input: &Path) -> Result<Vec<Unit>, DataError> {
        if !input.exists() {
            return Err(invalid(input, "no such file or directory".into()));
        }
        match self {
            Format::Highd | Format::Exid => {
                if input.is_dir() {
                    let ids = find_highd_recordings(input)?;
                    if ids.is_empty() {
                        return Err(invalid(
                            input,
                            format!(
                                "no {} recordings in this directory (expected XX_tracks.csv \
                                 with XX_tracksMeta.csv and XX_recordingMeta.csv)",
                                self.name()
                            ),
                        ));
                    }
                    Ok(ids
                        .into_iter()
                        .map(|id| Unit::Recording {
                            dir: input.to_path_buf(),
                            id,
                        })
                        .collect())
                } else {
                    let id = input
                        .file_name()
                        .and_then(|n| n.to_str())
                        .and_then(|n| n.strip_suffix("_tracks.csv"))
                        .filter(|id| !id.is_empty())
                        .ok_or_else(|| {
                            invalid(
                                input,
                                format!(
                                    "not a {} input (expected a directory or an XX_tracks.csv \
                                     file)",
                                    self.name()
                                ),
                            )
                        })?;
                    let dir = match input.parent() {
                        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                        _ => PathBuf::from("."),
                    };
                    Ok(vec![Unit::Recording {
                        dir,
                        id: id.to_string(),
                    }])
                }
            }
            Format::Ngsim => {
                if input.is_dir() {
                    return Err(invalid(
                        input,
                        "is a directory; NGSIM input is one text or CSV file".into(),
                    ));
                }
                Ok(vec![Unit::File(input.to_path_buf())])
            }
            Format::CommonRoad => {
                if input.is_dir() {
                    let io = |source| DataError::Io {
                        path: input.to_path_buf(),
                        source,
                    };
                    let mut files = Vec::new();
                    for entry in std::fs::read_dir(input).map_err(io)? {
                        let path = entry.map_err(io)?.path();
                        if path.is_file()
                            && path
                                .extension()
                                .is_some_and(|e| e.eq_ignore_ascii_case("xml"))
                        {
                            files.push(path);
                        }
                    }
                    if files.is_empty() {
                        return Err(invalid(
                            input,
                            "no CommonRoad .xml files in this directory".into(),
                        ));
                    }
                    files.sort();
                    Ok(files.into_iter().map(Unit::File).collect())
                } else {
                    Ok(vec![Unit::File(input.to_path_buf())])
                }
            }
        }
    }

    /// Reads one unit: one recording, or several for an NGSIM file of several periods. Every
    /// recording's motion is checked ([`crate::check_motion`]) or, with `options.repair`,
    /// mended ([`crate::repair_motion`], what changed in [`SourceRecording::motion`]): a
    /// motion error is [`DataError::ImpossibleMotion`], which names the recording but not the
    /// file, so a caller adds [`Unit::label`] and its own hint.
    pub fn read(
        self,
        unit: &Unit,
        options: &ReadOptions,
    ) -> Result<Vec<SourceRecording>, DataError> {
        let mut read = self.read_file(unit, options)?;
        for input in &mut read {
            if options.repair {
                input.motion = Some(crate::repair_motion(&mut input.recording)?);
            } else {
                crate::check_motion(&input.recording)?;
            }
        }
        Ok(read)
    }

    /// [`Format::read`] without the motion check.
    fn read_file(
        self,
        unit: &Unit,
        options: &ReadOptions,
    ) -> Result<Vec<SourceRecording>, DataError> {
        let path = PathBuf::from(unit.label());
        match (self, unit) {
            (Format::Highd, Unit::Recording { dir, id }) => {
                let frame_repair = if options.repair {
                    FrameRepair::SortAndFill
                } else {
                    FrameRepair::Reject
                };
                let read = read_highd_with(dir, id, HighdReadOptions { frame_repair })?;
                let recording = read.recording;
                let source_ids = recording.tracks.iter().map(|t| i64::from(t.id)).collect();
                Ok(vec![SourceRecording {
                    recording,
                    frame: FileFrame::Highd,
                    orientations: None,
                    path,
                    source_ids,
                    repairs: options.repair.then_some(read.repairs),
                    motion: None,
                }])
            }
            (Format::Exid, Unit::Recording { dir, id }) => {
                let reading = read_exid(dir, id, &ExidOptions::default())?;
                Ok(vec![SourceRecording {
                    recording: reading.recording,
                    frame: FileFrame::Exid,
                    orientations: None,
                    path,
                    source_ids: reading.track_ids,
                    repairs: None,
                    motion: None,
                }])
            }
            (Format::Ngsim, Unit::File(file)) => {
                let ngsim_options = NgsimOptions {
                    location: options.location.clone(),
                    ..NgsimOptions::default()
                };
                let reading = read_ngsim(file, &ngsim_options)?;
                Ok(reading
                    .periods
                    .into_iter()
                    .map(|period| SourceRecording {
                        recording: period.recording,
                        frame: FileFrame::Ngsim,
                        orientations: None,
                        path: path.clone(),
                        source_ids: period.vehicle_ids.iter().map(|&id| i64::from(id)).collect(),
                        repairs: None,
                        motion: None,
                    })
                    .collect())
            }
            (Format::CommonRoad, Unit::File(file)) => {
                let reading = read_commonroad(file)?;
                let source_ids = reading
                    .recording
                    .tracks
                    .iter()
                    .map(|t| i64::from(t.id))
                    .collect();
                Ok(vec![SourceRecording {
                    recording: reading.recording,
                    frame: FileFrame::CommonRoad {
                        travel_heading: reading.travel_heading,
                        road_origin: reading.road_origin,
                    },
                    orientations: Some(reading.orientations),
                    path,
                    source_ids,
                    repairs: None,
                    motion: None,
                }])
            }
            // `inputs` gives recording ids for highD/exiD and files for the others.
            _ => Err(invalid(&path, format!("not a {} input", self.name()))),
        }
    }
}

/// Two inputs may hold recordings of the same name (`01` in two highD folders); the
/// dataset keys windows by recording name, so clashing names get their file's directory
/// as a prefix. `paths[k]` is the file recording `names[k]` came from.
pub fn unique_names(names: &[String], paths: &[&Path]) -> Vec<String> {
    names
        .iter()
        .zip(paths)
        .map(|(name, path)| {
            if names.iter().filter(|n| *n == name).count() > 1 {
                let parent = path
                    .parent()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                format!("{parent}/{name}")
            } else {
                name.clone()
            }
        })
        .collect()
}
