//! The CLI's side of reading recordings, shared by `inspect`, `prepare`, `evaluate` and
//! `predict`: the `--format` values, the progress bar, `--repair`'s hint and which inputs no
//! output may overwrite. What a format is and how it is read is the data crate's
//! ([`mmntp_data::source`]).

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use indicatif::ProgressBar;
use mmntp_data::find_highd_recordings;
pub use mmntp_data::source::unique_names;
pub use mmntp_data::source::{Format, ReadOptions, SourceRecording, Unit};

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
    /// The data crate's format.
    pub fn format(self) -> Format {
        match self {
            InputFormat::Highd => Format::Highd,
            InputFormat::Ngsim => Format::Ngsim,
            InputFormat::Commonroad => Format::CommonRoad,
            InputFormat::Exid => Format::Exid,
        }
    }

    /// The CLI's value of the data crate's format.
    pub fn from_format(format: Format) -> Self {
        match format {
            Format::Highd => InputFormat::Highd,
            Format::Ngsim => InputFormat::Ngsim,
            Format::CommonRoad => InputFormat::Commonroad,
            Format::Exid => InputFormat::Exid,
        }
    }

    fn name(self) -> &'static str {
        self.format().name()
    }
}

/// The `--format` given, or else the one format the inputs' files show
/// ([`Format::detect`]); an input nothing recognises, or inputs of two formats, ask for it.
pub fn resolve_format(
    format: Option<InputFormat>,
    inputs: &[PathBuf],
) -> Result<InputFormat, String> {
    match format {
        Some(format) => Ok(format),
        None => {
            let format = Format::detect(inputs).map_err(|e| e.to_string())?;
            crate::log::detail!("format: {} (told from the inputs)", format.name());
            Ok(InputFormat::from_format(format))
        }
    }
}

/// `--location` picks one location of an NGSIM portal CSV: with any other format it is an
/// error, not ignored.
pub fn check_location(format: InputFormat, location: Option<&str>) -> Result<(), String> {
    match (format, location) {
        (InputFormat::Ngsim, _) | (_, None) => Ok(()),
        (other, Some(l)) => Err(format!(
            "--location {l} applies to NGSIM portal CSVs only, not to {} inputs",
            other.name()
        )),
    }
}

/// Registers the unit's files as inputs no output of this command may overwrite
/// ([`mmntp_io::protect`]): a file, or every `ID_*` file of a recording's directory.
fn protect(unit: &Unit) {
    match unit {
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

/// One line per repaired recording for stderr, so a user sees what `--repair` changed.
pub fn repair_report(recordings: &[SourceRecording]) -> String {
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

/// The recordings (or files of recordings) the inputs stand for, in reading order.
pub fn units(format: InputFormat, inputs: &[PathBuf]) -> Result<Vec<Unit>, String> {
    let units = format.format().inputs(inputs).map_err(|e| e.to_string())?;
    for unit in &units {
        protect(unit);
    }
    Ok(units)
}

/// A progress bar on stderr counting recordings (drawn only when stderr is a terminal).
pub fn recording_bar(units: usize, what: &str) -> Result<ProgressBar, String> {
    let template = format!("{{bar:30}} {{pos}}/{{len}} {what}  {{wide_msg}}");
    if units > 1 {
        crate::log::bar(units as u64, &template)
    } else {
        Ok(ProgressBar::hidden())
    }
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
) -> Result<Vec<SourceRecording>, String> {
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

/// Reads one unit: one recording, or several for an NGSIM file of several periods; every
/// recording's motion checked (or, with `--repair`, repaired) the one way.
pub fn read_unit(
    format: InputFormat,
    unit: &Unit,
    options: &ReadOptions,
) -> Result<Vec<SourceRecording>, String> {
    // The data crate checks (or with --repair mends) every recording's motion; its error
    // names the recording, this adds the file and the hint.
    let read =
        format
            .format()
            .read(unit, options)
            .map_err(|e| match (&e, format, options.repair) {
                (mmntp_data::DataError::ImpossibleMotion { .. }, _, false) => {
                    format!("{}: {e} ({MOTION_REPAIR_HINT})", unit.label())
                }
                (mmntp_data::DataError::ImpossibleMotion { .. }, _, true) => {
                    format!("{}: {e}", unit.label())
                }
                (_, InputFormat::Highd, _) => with_repair_hint(e, options.repair),
                _ => e.to_string(),
            })?;
    for input in &read {
        let r = &input.recording;
        crate::log::detail!(
            "read {} ({}): {} vehicles, {} tracks, {} rows at {} Hz",
            input.path.display(),
            r.name,
            input.vehicles(),
            r.tracks.len(),
            r.rows(),
            r.frame_rate
        );
    }
    Ok(read)
}

/// Reads the one recording `mmntp predict` works on: in a highD/exiD directory the one
/// named `recording` (default: the first), in an NGSIM file the 1-based period `recording`
/// (default: the first); any other input is one recording already.
pub fn read_one(
    format: InputFormat,
    input: &Path,
    recording: Option<&str>,
    repair: bool,
) -> Result<SourceRecording, String> {
    let options = ReadOptions {
        repair,
        ..ReadOptions::default()
    };
    // `--recording` picks a recording of a directory or a period of an NGSIM file: given
    // where there is nothing to pick from, it is an error, not ignored.
    match (format, recording) {
        (InputFormat::Commonroad, Some(id)) => {
            return Err(format!(
                "--recording {id}: a CommonRoad scenario file is one recording; --recording \
                 picks one in a highD or exiD directory or a period of an NGSIM file"
            ))
        }
        (InputFormat::Highd | InputFormat::Exid, Some(id)) if !input.is_dir() => {
            return Err(format!(
                "--recording {id}: {} is one recording already; --recording picks one in a \
                 directory of recordings",
                input.display()
            ))
        }
        _ => {}
    }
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
