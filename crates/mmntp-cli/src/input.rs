//! Reading any supported dataset format into recordings, shared by `inspect` and `prepare`.

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use mmntp_data::highd::{read_highd_with, FrameRepair, FrameRepairs, HighdReadOptions};
use mmntp_data::{
    check_motion, find_highd_recordings, read_commonroad, read_exid, read_ngsim, repair_motion,
    ExidOptions, MotionRepairs, NgsimOptions, Recording,
};

/// The dataset formats the CLI reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InputFormat {
    /// highD: a directory of `XX_tracks.csv` + `XX_tracksMeta.csv` + `XX_recordingMeta.csv`,
    /// or one `XX_tracks.csv` path.
    Highd,
    /// NGSIM: one original whitespace text file or a US DOT portal CSV.
    Ngsim,
    /// CommonRoad: scenario XML files, or directories of them.
    Commonroad,
    /// exiD: a directory of `XX_tracks.csv` recordings, or one `XX_tracks.csv` path.
    Exid,
}

impl InputFormat {
    fn name(self) -> &'static str {
        match self {
            InputFormat::Highd => "highD",
            InputFormat::Ngsim => "NGSIM",
            InputFormat::Commonroad => "CommonRoad",
            InputFormat::Exid => "exiD",
        }
    }
}

/// How a box centre in a reader's image frame (the model's recording frame, highD axes, metres)
/// maps back to the input file's own coordinates, which `mmntp predict` writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FileFrame {
    /// highD and the simulator: the image frame is the file's (box centre `x, y`, metres;
    /// the file writes the upper-left corner, centre = corner + (width, height) / 2).
    Highd,
    /// exiD: the reader's Frenet image frame (`x = s` along its reference line, `y = y0 - d`,
    /// metres), not the file's `xCenter, yCenter`.
    Exid,
    /// NGSIM: `Local_X, Local_Y` in feet, the vehicle's front centre as in the file
    /// (the reader has `x = Local_Y - length`, `y = Local_X - width / 2` in metres).
    Ngsim,
    /// CommonRoad: the scenario's own `x, y` (vehicle centre, metres) and orientation.
    CommonRoad {
        travel_heading: f64,
        road_origin: (f64, f64),
    },
}

/// Metres per foot (NGSIM).
const FOOT: f64 = 0.3048;

impl FileFrame {
    /// One sentence for `--help` and the output file: what the written coordinates are.
    pub fn description(&self) -> &'static str {
        match self {
            FileFrame::Highd => {
                "highD image coordinates: box centre x, y in metres (the file's x, y plus half \
                 the box), x along the road, y down"
            }
            FileFrame::Exid => {
                "the exiD reader's Frenet frame: x = s along the reference line, y = y0 - d \
                 (metres, box centre), not the file's xCenter, yCenter"
            }
            FileFrame::Ngsim => {
                "NGSIM Local_X, Local_Y in feet: the vehicle's front centre, as in the file"
            }
            FileFrame::CommonRoad { .. } => {
                "the CommonRoad scenario's x, y in metres (vehicle centre) and orientation in \
                 radians, as in the XML states"
            }
        }
    }

    /// The unit of the written coordinates.
    pub fn unit(&self) -> &'static str {
        match self {
            FileFrame::Ngsim => "ft",
            _ => "m",
        }
    }

    /// A box centre `(x, y)` of the image frame of a vehicle `length` metres long, in the file's
    /// coordinates.
    pub fn point(&self, x: f64, y: f64, length: f64) -> [f64; 2] {
        match *self {
            FileFrame::Highd | FileFrame::Exid => [x, y],
            // The front centre is half a length ahead of the box centre, along +x.
            FileFrame::Ngsim => [y / FOOT, (x + length / 2.0) / FOOT],
            FileFrame::CommonRoad {
                travel_heading,
                road_origin,
            } => {
                let (along, left) = (x + road_origin.0, -y + road_origin.1);
                let (s, c) = travel_heading.sin_cos();
                [along * c - left * s, along * s + left * c]
            }
        }
    }

    /// The derivative of [`FileFrame::point`] by `(x, y)`: maps image covariances to the file's.
    pub fn jacobian(&self) -> [[f64; 2]; 2] {
        match *self {
            FileFrame::Highd | FileFrame::Exid => [[1.0, 0.0], [0.0, 1.0]],
            FileFrame::Ngsim => [[0.0, 1.0 / FOOT], [1.0 / FOOT, 0.0]],
            FileFrame::CommonRoad { travel_heading, .. } => {
                let (s, c) = travel_heading.sin_cos();
                [[c, s], [s, -c]]
            }
        }
    }

    /// The direction of an image-frame vector (a velocity or a displacement) as the file writes
    /// orientations, in `(-pi, pi]`; `None` for formats without one.
    pub fn orientation(&self, dx: f64, dy: f64) -> Option<f64> {
        match self {
            FileFrame::CommonRoad { .. } => {
                let [[a, b], [c, d]] = self.jacobian();
                Some((c * dx + d * dy).atan2(a * dx + b * dy))
            }
            _ => None,
        }
    }

    /// `J C J^T` for an image covariance `C`.
    pub fn covariance(&self, c: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
        let j = self.jacobian();
        let mut jc = [[0.0; 2]; 2];
        let mut out = [[0.0; 2]; 2];
        for r in 0..2 {
            for k in 0..2 {
                jc[r][k] = j[r][0] * c[0][k] + j[r][1] * c[1][k];
            }
        }
        for r in 0..2 {
            for k in 0..2 {
                out[r][k] = jc[r][0] * j[k][0] + jc[r][1] * j[k][1];
            }
        }
        out
    }
}

/// One recording as read, with the ids its dataset gives the vehicles.
#[derive(Debug)]
pub struct InputRecording {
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
    /// What `--repair` changed in impossible motion, any format (`None` without `--repair`).
    pub motion: Option<MotionRepairs>,
}

impl InputRecording {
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
    /// Registers the unit's files as inputs no output of this command may overwrite
    /// ([`mmntp_io::protect`]): a file, or every `ID_*` file of a recording's directory.
    pub fn protect(&self) {
        match self {
            Unit::File(path) => mmntp_io::protect(path),
            Unit::Recording { dir, id } => {
                let prefix = format!("{id}_");
                for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                    if entry.file_name().to_string_lossy().starts_with(&prefix) {
                        mmntp_io::protect(&entry.path());
                    }
                }
            }
        }
    }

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
    /// Mend isolated motion glitches (every format, [`mmntp_data::motion`]); highD also:
    /// drop rows with missing values, sort unsorted rows, drop repeated frames and
    /// interpolate short gaps instead of rejecting the file.
    pub repair: bool,
}

/// One line per repaired recording for stderr, so a user sees what `--repair` changed.
pub fn repair_report(recordings: &[InputRecording]) -> String {
    let mut text = String::new();
    for input in recordings {
        if let Some(r) = input.repairs {
            if r.rows_with_missing_values > 0 {
                text.push_str(&format!(
                    "repaired: {} NaN frames in {} (rows with NaN, inf or empty cells dropped, gaps of up to 5 s interpolated)\n",
                    r.rows_with_missing_values,
                    input.path.display(),
                ));
            }
            text.push_str(&format!(
                "{}: repaired {} tracks ({} rows with missing values dropped, {} rows out of order, {} duplicate rows dropped, {} frames interpolated)\n",
                input.path.display(),
                r.tracks_repaired,
                r.rows_with_missing_values,
                r.rows_out_of_order,
                r.duplicate_rows_dropped,
                r.frames_interpolated
            ));
        }
        if let Some(m) = input.motion.filter(|m| !m.is_empty()) {
            text.push_str(&format!(
                "{}: repaired impossible motion in {} tracks ({} glitch frames interpolated, {} \
                 dropped at a track's start or end)\n",
                input.path.display(),
                m.tracks_repaired,
                m.frames_interpolated,
                m.frames_dropped
            ));
        }
    }
    text
}

/// What `--repair` says it does with impossible motion, for errors and `--help`.
pub const MOTION_REPAIR_HINT: &str = "with --repair, glitches of up to 5 consecutive frames \
     between plausible ones are interpolated (dropped at a track's start or end)";

/// The one motion check (or, with `--repair`, repair) every format's recordings go through.
fn check_or_repair_motion(input: &mut InputRecording, repair: bool) -> Result<(), String> {
    let path = input.path.display();
    if repair {
        let repairs = repair_motion(&mut input.recording).map_err(|e| format!("{path}: {e}"))?;
        input.motion = Some(repairs);
        Ok(())
    } else {
        check_motion(&input.recording).map_err(|e| format!("{path}: {e} ({MOTION_REPAIR_HINT})"))
    }
}

/// The recordings (or files of recordings) the inputs stand for, in reading order.
pub fn units(format: InputFormat, inputs: &[PathBuf]) -> Result<Vec<Unit>, String> {
    let mut units = Vec::new();
    for input in inputs {
        units.extend(expand(format, input)?);
    }
    for unit in &units {
        unit.protect();
    }
    Ok(units)
}

/// A progress bar on stderr counting recordings (drawn only when stderr is a terminal).
pub fn recording_bar(units: usize, what: &str) -> Result<ProgressBar, String> {
    let progress = if units > 1 {
        ProgressBar::with_draw_target(Some(units as u64), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    progress.set_style(
        ProgressStyle::with_template(&format!("{{bar:30}} {{pos}}/{{len}} {what}  {{wide_msg}}"))
            .map_err(|e| e.to_string())?,
    );
    Ok(progress)
}

/// The error for inputs that hold no recording.
pub fn no_recordings(format: InputFormat) -> String {
    format!("no {} recordings found in the inputs", format.name())
}

/// Reads every input; a progress bar on stderr counts the recordings when stderr is a
/// terminal and there are several of them.
pub fn read_inputs(
    format: InputFormat,
    inputs: &[PathBuf],
    options: &ReadOptions,
) -> Result<Vec<InputRecording>, String> {
    let units = units(format, inputs)?;
    let progress = recording_bar(units.len(), "recordings")?;
    let mut recordings = Vec::new();
    for unit in &units {
        progress.set_message(unit.label());
        recordings.extend(read_unit(format, unit, options)?);
        progress.inc(1);
    }
    progress.finish_and_clear();
    if recordings.is_empty() {
        return Err(no_recordings(format));
    }
    let names: Vec<String> = recordings
        .iter()
        .map(|r| r.recording.name.clone())
        .collect();
    let paths: Vec<&Path> = recordings.iter().map(|r| r.path.as_path()).collect();
    let unique = unique_names(&names, &paths);
    for (input, name) in recordings.iter_mut().zip(unique) {
        input.recording.name = name;
    }
    Ok(recordings)
}

/// The recordings an input path stands for.
fn expand(format: InputFormat, input: &Path) -> Result<Vec<Unit>, String> {
    if !input.exists() {
        return Err(format!("{}: no such file or directory", input.display()));
    }
    match format {
        InputFormat::Highd | InputFormat::Exid => {
            if input.is_dir() {
                let ids = find_highd_recordings(input).map_err(|e| e.to_string())?;
                if ids.is_empty() {
                    return Err(format!(
                        "{}: no {} recordings in this directory (expected XX_tracks.csv with \
                         XX_tracksMeta.csv and XX_recordingMeta.csv)",
                        input.display(),
                        format.name()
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
                        format!(
                            "{}: not a {} input (expected a directory or an XX_tracks.csv file)",
                            input.display(),
                            format.name()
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
        InputFormat::Ngsim => {
            if input.is_dir() {
                return Err(format!(
                    "{}: is a directory; NGSIM input is one text or CSV file",
                    input.display()
                ));
            }
            Ok(vec![Unit::File(input.to_path_buf())])
        }
        InputFormat::Commonroad => {
            if input.is_dir() {
                let entries =
                    std::fs::read_dir(input).map_err(|e| format!("{}: {e}", input.display()))?;
                let mut files = Vec::new();
                for entry in entries {
                    let path = entry
                        .map_err(|e| format!("{}: {e}", input.display()))?
                        .path();
                    if path.is_file()
                        && path
                            .extension()
                            .is_some_and(|e| e.eq_ignore_ascii_case("xml"))
                    {
                        files.push(path);
                    }
                }
                if files.is_empty() {
                    return Err(format!(
                        "{}: no CommonRoad .xml files in this directory",
                        input.display()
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

/// A highD read error, pointing at `--repair` where it would have helped: a missing value
/// (NaN, inf, empty) in the tracks file.
fn with_repair_hint(error: mmntp_data::DataError, repairing: bool) -> String {
    use mmntp_data::DataError as E;
    let repairable = match &error {
        E::NonFinite { path, .. } => is_tracks_file(path),
        E::InvalidNumber { path, value, .. } => value.trim().is_empty() && is_tracks_file(path),
        _ => false,
    };
    if repairable && !repairing {
        format!(
            "{error} (with --repair, rows with NaN, inf or empty cells are dropped and the \
             gaps of up to 5 s interpolated)"
        )
    } else {
        error.to_string()
    }
}

fn is_tracks_file(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.ends_with("_tracks.csv"))
}

/// Reads one unit: one recording, or several for an NGSIM file of several periods.
pub fn read_unit(
    format: InputFormat,
    unit: &Unit,
    options: &ReadOptions,
) -> Result<Vec<InputRecording>, String> {
    let mut read = read_unit_as_is(format, unit, options)?;
    for input in &mut read {
        check_or_repair_motion(input, options.repair)?;
    }
    Ok(read)
}

fn read_unit_as_is(
    format: InputFormat,
    unit: &Unit,
    options: &ReadOptions,
) -> Result<Vec<InputRecording>, String> {
    let message = |e: mmntp_data::DataError| e.to_string();
    let path = PathBuf::from(unit.label());
    match (format, unit) {
        (InputFormat::Highd, Unit::Recording { dir, id }) => {
            let frame_repair = if options.repair {
                FrameRepair::SortAndFill
            } else {
                FrameRepair::Reject
            };
            let read = read_highd_with(dir, id, HighdReadOptions { frame_repair })
                .map_err(|e| with_repair_hint(e, options.repair))?;
            let recording = read.recording;
            let source_ids = recording.tracks.iter().map(|t| i64::from(t.id)).collect();
            Ok(vec![InputRecording {
                recording,
                frame: FileFrame::Highd,
                orientations: None,
                path,
                source_ids,
                repairs: options.repair.then_some(read.repairs),
                motion: None,
            }])
        }
        (InputFormat::Exid, Unit::Recording { dir, id }) => {
            let reading = read_exid(dir, id, &ExidOptions::default()).map_err(message)?;
            Ok(vec![InputRecording {
                recording: reading.recording,
                frame: FileFrame::Exid,
                orientations: None,
                path,
                source_ids: reading.track_ids,
                repairs: None,
                motion: None,
            }])
        }
        (InputFormat::Ngsim, Unit::File(file)) => {
            let ngsim_options = NgsimOptions {
                location: options.location.clone(),
                ..NgsimOptions::default()
            };
            let reading = read_ngsim(file, &ngsim_options).map_err(message)?;
            Ok(reading
                .periods
                .into_iter()
                .map(|period| InputRecording {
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
        (InputFormat::Commonroad, Unit::File(file)) => {
            let reading = read_commonroad(file).map_err(message)?;
            let source_ids = reading
                .recording
                .tracks
                .iter()
                .map(|t| i64::from(t.id))
                .collect();
            Ok(vec![InputRecording {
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
        // `expand` gives recording ids for highD/exiD and files for the others.
        _ => Err(format!("{}: not a {} input", path.display(), format.name())),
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

/// Reads the one recording `mmntp predict` works on: in a highD/exiD directory the one
/// named `recording` (default: the first), in an NGSIM file the 1-based period `recording`
/// (default: the first); any other input is one recording already.
pub fn read_one(
    format: InputFormat,
    input: &Path,
    recording: Option<&str>,
    repair: bool,
) -> Result<InputRecording, String> {
    let options = ReadOptions {
        repair,
        ..ReadOptions::default()
    };
    let input = match format {
        InputFormat::Highd | InputFormat::Exid if input.is_dir() => {
            let id = match recording {
                Some(id) => id.to_string(),
                None => find_highd_recordings(input)
                    .map_err(|e| e.to_string())?
                    .into_iter()
                    .next()
                    .ok_or_else(|| {
                        format!("{}: no `XX_tracks.csv` recording found", input.display())
                    })?,
            };
            input.join(format!("{id}_tracks.csv"))
        }
        _ => input.to_path_buf(),
    };
    let mut recordings = read_inputs(format, std::slice::from_ref(&input), &options)?;
    let k = match (format, recording) {
        (InputFormat::Ngsim, Some(p)) => {
            let n = recordings.len();
            p.parse::<usize>()
                .ok()
                .filter(|&k| (1..=n).contains(&k))
                .ok_or_else(|| format!("--recording {p}: the file has periods 1 to {n}"))?
        }
        _ => 1,
    };
    Ok(recordings.swap_remove(k - 1))
}
