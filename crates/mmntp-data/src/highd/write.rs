//! The highD writer: the three files for a [`Recording`], every column filled.
//!
//! Columns the model does not hold are derived the way highD defines them
//! (DATA-FORMATS.md 2.3): `dhw` is the net gap to the preceding vehicle's rear (front bumper
//! to rear bumper), `thw = dhw / speed`, `ttc = dhw / closing speed` when closing, all three
//! and `precedingXVelocity` 0 without a preceding vehicle; sight distances run from the box
//! centre to the ends of the recorded section, which is taken as the x extent of all boxes.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use rayon::prelude::*;

use super::{HighdPaths, HighdRecordingMeta, HighdWriteOptions};
use crate::cells::number::{push_fixed, push_i64, push_u64};
use crate::error::{DataError, Result};
use crate::recording::{DrivingDirection, Recording, Track, VehicleClass};

const TRACKS_HEADER: &str = "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId";
const TRACKS_META_HEADER: [&str; 16] = [
    "id",
    "width",
    "height",
    "initialFrame",
    "finalFrame",
    "numFrames",
    "class",
    "drivingDirection",
    "traveledDistance",
    "minXVelocity",
    "maxXVelocity",
    "meanXVelocity",
    "minDHW",
    "minTHW",
    "minTTC",
    "numLaneChanges",
];
const RECORDING_META_HEADER: [&str; 15] = [
    "id",
    "frameRate",
    "locationId",
    "speedLimit",
    "month",
    "weekDay",
    "startTime",
    "duration",
    "totalDrivenDistance",
    "totalDrivenTime",
    "numVehicles",
    "numCars",
    "numTrucks",
    "upperLaneMarkings",
    "lowerLaneMarkings",
];

/// Writes `recording` as `<name>_tracks.csv`, `<name>_tracksMeta.csv` and
/// `<name>_recordingMeta.csv` in `dir` (created if missing), with highD's 2 decimals.
pub fn write_highd(
    dir: impl AsRef<Path>,
    recording: &Recording,
    meta: &HighdRecordingMeta,
) -> Result<HighdPaths> {
    write_highd_with(dir, recording, meta, HighdWriteOptions::default())
}

/// [`write_highd`] with explicit options. Each file is written to a temporary file in `dir`
/// and renamed into place, so a reader never sees a half-written file.
pub fn write_highd_with(
    dir: impl AsRef<Path>,
    recording: &Recording,
    meta: &HighdRecordingMeta,
    options: HighdWriteOptions,
) -> Result<HighdPaths> {
    let dir = dir.as_ref();
    let paths = HighdPaths::new(dir, &recording.name);
    validate(recording, &paths.tracks)?;
    mmntp_io::create_dir(dir).map_err(|source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    })?;

    let mut summaries = Vec::with_capacity(recording.tracks.len());
    write_atomically(&paths.tracks, |out| {
        write_tracks(out, recording, options.decimals, &mut summaries)
    })?;
    write_atomically(&paths.tracks_meta, |out| {
        write_tracks_meta(out, recording, &summaries, options.decimals)
    })?;
    write_atomically(&paths.recording_meta, |out| {
        write_recording_meta(out, recording, meta, options.decimals)
    })?;
    Ok(paths)
}

fn validate(recording: &Recording, path: &Path) -> Result<()> {
    let unwritable = |track: u32, column: &str, message: String| DataError::Unwritable {
        path: path.to_path_buf(),
        track,
        column: column.to_string(),
        message,
    };
    if !(recording.frame_rate.is_finite() && recording.frame_rate > 0.0) {
        return Err(unwritable(
            0,
            "frameRate",
            format!("frame rate {} is not positive", recording.frame_rate),
        ));
    }
    let mut seen = HashMap::new();
    for t in &recording.tracks {
        if t.id == 0 {
            return Err(unwritable(
                0,
                "id",
                "track id 0 means \"no vehicle\" in highD".into(),
            ));
        }
        if seen.insert(t.id, ()).is_some() {
            return Err(unwritable(
                t.id,
                "id",
                "the id is used by two tracks".into(),
            ));
        }
        let n = t.len();
        if n == 0 {
            return Err(unwritable(t.id, "frame", "the track has no rows".into()));
        }
        let columns: [(&str, &[f64]); 6] = [
            ("x", &t.x),
            ("y", &t.y),
            ("xVelocity", &t.x_velocity),
            ("yVelocity", &t.y_velocity),
            ("xAcceleration", &t.x_acceleration),
            ("yAcceleration", &t.y_acceleration),
        ];
        for (name, column) in columns {
            if column.len() != n {
                return Err(unwritable(
                    t.id,
                    name,
                    format!("{} values for {n} frames", column.len()),
                ));
            }
            if let Some(i) = column.iter().position(|v| !v.is_finite()) {
                return Err(unwritable(
                    t.id,
                    name,
                    format!("non-finite value at frame {}", t.frame[i]),
                ));
            }
        }
        if t.lane_id.len() != n {
            return Err(unwritable(
                t.id,
                "laneId",
                format!("{} values for {n} frames", t.lane_id.len()),
            ));
        }
        if t.neighbours.len() != n {
            return Err(unwritable(
                t.id,
                "precedingId",
                format!("{} values for {n} frames", t.neighbours.len()),
            ));
        }
        if let Some(w) = t
            .frame
            .windows(2)
            .find(|w| w[0].checked_add(1) != Some(w[1]))
        {
            return Err(unwritable(
                t.id,
                "frame",
                format!("frame {} follows frame {}", w[1], w[0]),
            ));
        }
        for (name, v) in [("width", t.length), ("height", t.width)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(unwritable(
                    t.id,
                    name,
                    format!("box size {v} is not positive"),
                ));
            }
        }
    }
    Ok(())
}

fn write_atomically(
    path: &Path,
    contents: impl FnOnce(&mut BufWriter<&mut File>) -> io::Result<()>,
) -> Result<()> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut output = mmntp_io::OutputFile::create(path).map_err(io)?;
    {
        let mut out = BufWriter::with_capacity(1 << 20, output.file());
        contents(&mut out).map_err(io)?;
        out.flush().map_err(io)?;
    }
    output.commit().map_err(io)?;
    Ok(())
}

/// Per-track quantities `tracksMeta` needs, gathered while writing the rows.
struct TrackSummary {
    min_dhw: Option<f64>,
    min_thw: Option<f64>,
    min_ttc: Option<f64>,
}

fn keep_min(slot: &mut Option<f64>, value: f64) {
    if value > 0.0 && slot.is_none_or(|m| value < m) {
        *slot = Some(value);
    }
}

fn write_tracks(
    out: &mut impl Write,
    recording: &Recording,
    decimals: u32,
    summaries: &mut Vec<TrackSummary>,
) -> io::Result<()> {
    out.write_all(TRACKS_HEADER.as_bytes())?;
    out.write_all(b"\n")?;
    let index: HashMap<u32, &Track> = recording.tracks.iter().map(|t| (t.id, t)).collect();
    let (mut section_start, mut section_end) = (f64::INFINITY, f64::NEG_INFINITY);
    for t in &recording.tracks {
        for &x in &t.x {
            section_start = section_start.min(x);
            section_end = section_end.max(x + t.length);
        }
    }
    // Formatting dominates the CPU time, and tracks format independently.
    let formatted: Vec<(Vec<u8>, TrackSummary)> = recording
        .tracks
        .par_iter()
        .map(|t| format_track(t, &index, (section_start, section_end), decimals))
        .collect();
    for (rows, summary) in formatted {
        out.write_all(&rows)?;
        summaries.push(summary);
    }
    Ok(())
}

/// One track's `tracks.csv` rows, and what `tracksMeta` needs from them.
fn format_track(
    t: &Track,
    index: &HashMap<u32, &Track>,
    (section_start, section_end): (f64, f64),
    decimals: u32,
) -> (Vec<u8>, TrackSummary) {
    let mut rows = Vec::with_capacity(t.len() * 128);
    let mut summary = TrackSummary {
        min_dhw: None,
        min_thw: None,
        min_ttc: None,
    };
    for i in 0..t.len() {
        let centre = t.x[i] + t.length / 2.0;
        let (front_sight, back_sight) = match t.direction {
            DrivingDirection::Lower => (section_end - centre, centre - section_start),
            DrivingDirection::Upper => (centre - section_start, section_end - centre),
        };
        let (mut dhw, mut thw, mut ttc, mut preceding_velocity) = (0.0, 0.0, 0.0, 0.0);
        let preceding = t.neighbours[i][0];
        if let Some((p, r)) = index
            .get(&preceding)
            .and_then(|p| p.row_of(t.frame[i]).map(|r| (p, r)))
        {
            dhw = match t.direction {
                DrivingDirection::Lower => p.x[r] - (t.x[i] + t.length),
                DrivingDirection::Upper => t.x[i] - (p.x[r] + p.length),
            };
            let speed = t.x_velocity[i].abs();
            let closing = speed - p.x_velocity[r].abs();
            if dhw > 0.0 && speed > 0.0 {
                thw = dhw / speed;
            }
            if dhw > 0.0 && closing > 0.0 {
                ttc = dhw / closing;
            }
            preceding_velocity = p.x_velocity[r];
            keep_min(&mut summary.min_dhw, dhw);
            keep_min(&mut summary.min_thw, thw);
            keep_min(&mut summary.min_ttc, ttc);
        }

        push_i64(&mut rows, t.frame[i]);
        rows.push(b',');
        push_u64(&mut rows, u64::from(t.id));
        for v in [
            t.x[i],
            t.y[i],
            t.length,
            t.width,
            t.x_velocity[i],
            t.y_velocity[i],
            t.x_acceleration[i],
            t.y_acceleration[i],
            front_sight,
            back_sight,
            dhw,
            thw,
            ttc,
            preceding_velocity,
        ] {
            rows.push(b',');
            push_fixed(&mut rows, v, decimals);
        }
        for &n in &t.neighbours[i] {
            rows.push(b',');
            push_u64(&mut rows, u64::from(n));
        }
        rows.push(b',');
        push_i64(&mut rows, i64::from(t.lane_id[i]));
        rows.push(b'\n');
    }
    (rows, summary)
}

fn fixed(value: f64, decimals: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity(16);
    push_fixed(&mut out, value, decimals);
    out
}

/// highD's `-1` for "never had a preceding vehicle / a valid value".
fn fixed_or_minus_one(value: Option<f64>, decimals: u32) -> Vec<u8> {
    fixed(value.unwrap_or(-1.0), decimals)
}

fn traveled_distance(t: &Track) -> f64 {
    (t.x[t.len() - 1] - t.x[0]).abs()
}

fn write_tracks_meta(
    out: &mut impl Write,
    recording: &Recording,
    summaries: &[TrackSummary],
    decimals: u32,
) -> io::Result<()> {
    let mut csv = csv::Writer::from_writer(out);
    csv.write_record(TRACKS_META_HEADER)?;
    for (t, s) in recording.tracks.iter().zip(summaries) {
        // Speeds, not signed velocities: highD's min/max/mean are magnitudes for both
        // directions.
        let speeds = t.x_velocity.iter().map(|v| v.abs());
        let min_speed = speeds.clone().fold(f64::INFINITY, f64::min);
        let max_speed = speeds.clone().fold(f64::NEG_INFINITY, f64::max);
        let mean_speed = speeds.sum::<f64>() / t.len() as f64;
        let lane_changes = t.lane_id.windows(2).filter(|w| w[0] != w[1]).count();
        csv.write_record([
            t.id.to_string().into_bytes(),
            fixed(t.length, decimals),
            fixed(t.width, decimals),
            t.frame[0].to_string().into_bytes(),
            t.frame[t.len() - 1].to_string().into_bytes(),
            t.len().to_string().into_bytes(),
            t.class.highd_name().as_bytes().to_vec(),
            t.direction.code().to_string().into_bytes(),
            fixed(traveled_distance(t), decimals),
            fixed(min_speed, decimals),
            fixed(max_speed, decimals),
            fixed(mean_speed, decimals),
            fixed_or_minus_one(s.min_dhw, decimals),
            fixed_or_minus_one(s.min_thw, decimals),
            fixed_or_minus_one(s.min_ttc, decimals),
            lane_changes.to_string().into_bytes(),
        ])?;
    }
    csv.flush()
}

fn markings(values: &[f64], decimals: u32) -> Vec<u8> {
    let mut out = Vec::new();
    for (i, &v) in values.iter().enumerate() {
        if i > 0 {
            out.push(b';');
        }
        push_fixed(&mut out, v, decimals);
    }
    out
}

fn write_recording_meta(
    out: &mut impl Write,
    recording: &Recording,
    meta: &HighdRecordingMeta,
    decimals: u32,
) -> io::Result<()> {
    let first = recording
        .tracks
        .iter()
        .map(|t| t.frame[0])
        .min()
        .unwrap_or(0);
    let last = recording
        .tracks
        .iter()
        .map(|t| t.frame[t.len() - 1])
        .max()
        .unwrap_or(-1);
    let duration =
        last.saturating_sub(first).saturating_add(1).max(0) as f64 / recording.frame_rate;
    let driven_distance: f64 = recording.tracks.iter().map(traveled_distance).sum();
    let driven_time = recording.rows() as f64 / recording.frame_rate;
    let count = |class| recording.tracks.iter().filter(|t| t.class == class).count();
    // highD numbers recordings `1`, `2`, ... and names the files `01_`, `02_`, ...
    let id = match recording.name.parse::<u64>() {
        Ok(n) => n.to_string(),
        Err(_) => recording.name.clone(),
    };
    let mut csv = csv::Writer::from_writer(out);
    csv.write_record(RECORDING_META_HEADER)?;
    csv.write_record([
        id.into_bytes(),
        // highD writes `25`; keep a fractional rate (NGSIM-like 29.97) intact.
        fixed(
            recording.frame_rate,
            if recording.frame_rate.fract() == 0.0 {
                0
            } else {
                6
            },
        ),
        meta.location_id.to_string().into_bytes(),
        fixed(meta.speed_limit.unwrap_or(-1.0), decimals),
        meta.month.as_bytes().to_vec(),
        meta.week_day.as_bytes().to_vec(),
        meta.start_time.as_bytes().to_vec(),
        fixed(duration, decimals),
        fixed(driven_distance, decimals),
        fixed(driven_time, decimals),
        recording.tracks.len().to_string().into_bytes(),
        count(VehicleClass::Car).to_string().into_bytes(),
        count(VehicleClass::Truck).to_string().into_bytes(),
        markings(&recording.upper_lane_markings, decimals),
        markings(&recording.lower_lane_markings, decimals),
    ])?;
    csv.flush()
}
