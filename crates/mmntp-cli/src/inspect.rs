//! `mmntp inspect`: what is in recordings, and the lane changes a driver would name.

use std::path::PathBuf;

use clap::Args;
use mmntp_data::features::to_common;
use mmntp_data::{Carriageway, DrivingDirection, Recording};
use mmntp_vocab::Manoeuvre;
use serde::Serialize;

use crate::input::{
    check_location, read_inputs, resolve_format, InputFormat, ReadOptions, SourceRecording,
};
use crate::output::{emit, outln};

/// Prints vehicles, frames, frame rate and lanes per driving direction, and every lane
/// change (vehicle, time, from lane, to lane, RLC/LLC as the driver sees it).
#[derive(Args, Debug)]
pub struct InspectArgs {
    /// Format of the inputs (default: told from the files: a tracks file's header, an NGSIM
    /// header or row, an XML root, a directory's files).
    #[arg(long, value_enum)]
    pub format: Option<InputFormat>,
    /// highD/exiD: directories or XX_tracks.csv files; NGSIM: a file; CommonRoad: XML files
    /// or directories of them.
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// NGSIM location to read from a portal CSV holding several (e.g. us-101, i-80).
    #[arg(long, value_name = "L")]
    pub location: Option<String>,
    /// Every format: mend isolated motion glitches (up to 5 consecutive frames faster than
    /// 100 m/s, interpolated); highD also: drop rows with missing values, sort rows that are
    /// out of frame order, drop repeated frames and interpolate gaps of up to 5 s, instead of
    /// rejecting the file. What was repaired goes to stderr.
    #[arg(long)]
    pub repair: bool,
}

/// A lane change: the model's lane id changed between two consecutive rows of a track.
#[derive(Debug, Clone, Serialize)]
pub struct LaneChange {
    /// Vehicle id as the source file writes it.
    pub vehicle: i64,
    /// Frame of the first row in the new lane, and that frame in seconds (frame / rate).
    pub frame: i64,
    pub time_s: f64,
    /// highD lane ids (`laneId`) before and after.
    pub from_lane: i32,
    pub to_lane: i32,
    /// `LLC` towards the driver's left, `RLC` towards the right.
    pub kind: Manoeuvre,
    pub direction: u8,
}

#[derive(Debug, Clone, Serialize)]
pub struct DirectionSummary {
    /// 1 (upper carriageway, towards -x) or 2 (lower, towards +x).
    pub direction: u8,
    pub vehicles: usize,
    /// Lanes between the carriageway's markings.
    pub lanes: usize,
    pub lane_changes_rlc: usize,
    pub lane_changes_llc: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct RecordingSummary {
    pub name: String,
    pub path: String,
    pub vehicles: usize,
    /// Tracks in the model (more than `vehicles` where a reader split a reused id).
    pub tracks: usize,
    pub rows: usize,
    /// Frames spanned, first to last.
    pub frames: i64,
    pub first_frame: i64,
    pub last_frame: i64,
    pub frame_rate: f64,
    pub duration_s: f64,
    pub directions: Vec<DirectionSummary>,
    pub lane_changes: Vec<LaneChange>,
}

#[derive(Debug, Clone, Serialize)]
pub struct InspectSummary {
    pub format: String,
    /// Vehicles summed over recordings.
    pub vehicles: usize,
    /// Distinct source vehicle ids per input file, summed over files: less than `vehicles`
    /// when an NGSIM file's periods reuse ids (each period restarts `Vehicle_ID`).
    pub distinct_vehicle_ids: usize,
    pub tracks: usize,
    pub rows: usize,
    /// Sum of the recordings' frame spans.
    pub frames: i64,
    /// The recordings' frame rate; `null` if they differ.
    pub frame_rate: Option<f64>,
    pub lane_changes: Vec<LaneChange>,
    pub recordings: Vec<RecordingSummary>,
}

/// Lane changes of one recording, in track then frame order. Left and right are taken the
/// data crate's way: lanes counted from the right in the common frame, a higher lane is LLC.
pub fn lane_changes(recording: &Recording, source_ids: &[i64]) -> Vec<LaneChange> {
    // A carriageway without usable markings (a reader's odd case) falls back to the lane
    // ids: on the upper carriageway the driver's left lane is `lane_id + 1`, on the lower
    // one `lane_id - 1` (highD numbering).
    let carriageways = [DrivingDirection::Upper, DrivingDirection::Lower]
        .map(|direction| Carriageway::new(recording, direction).ok());
    let mut changes = Vec::new();
    for (t, track) in recording.tracks.iter().enumerate() {
        let carriageway = &carriageways[usize::from(track.direction == DrivingDirection::Lower)];
        let lane = |i: usize| -> i64 {
            match carriageway {
                Some(carriageway) => {
                    let (cx, cy) = track.centre(i);
                    let (lat, _) = to_common(track.direction, cx, cy);
                    carriageway.lane_of(recording, track.direction, track.lane_id[i], lat) as i64
                }
                None => match track.direction {
                    DrivingDirection::Upper => i64::from(track.lane_id[i]),
                    DrivingDirection::Lower => -i64::from(track.lane_id[i]),
                },
            }
        };
        for i in 1..track.len() {
            if track.lane_id[i] == track.lane_id[i - 1] {
                continue;
            }
            let (before, after) = (lane(i - 1), lane(i));
            // Moves among lanes outside the markings (ramps, shoulders) map to the same lane.
            if before == after {
                continue;
            }
            changes.push(LaneChange {
                vehicle: source_ids.get(t).copied().unwrap_or(i64::from(track.id)),
                frame: track.frame[i],
                time_s: track.frame[i] as f64 / recording.frame_rate,
                from_lane: track.lane_id[i - 1],
                to_lane: track.lane_id[i],
                kind: if after > before {
                    Manoeuvre::LeftLaneChange
                } else {
                    Manoeuvre::RightLaneChange
                },
                direction: track.direction.code(),
            });
        }
    }
    changes
}

pub fn summarise(input: &SourceRecording) -> Result<RecordingSummary, String> {
    let recording = &input.recording;
    let first_frame = recording
        .tracks
        .iter()
        .filter_map(|t| t.frame.first())
        .min();
    let last_frame = recording.tracks.iter().filter_map(|t| t.frame.last()).max();
    let (first_frame, last_frame, frames) = match (first_frame, last_frame) {
        (Some(&a), Some(&b)) => (a, b, b - a + 1),
        _ => (0, 0, 0),
    };
    let lane_changes = lane_changes(recording, &input.source_ids);
    let mut directions = Vec::new();
    for direction in [DrivingDirection::Upper, DrivingDirection::Lower] {
        let mut ids: Vec<i64> = recording
            .tracks
            .iter()
            .zip(&input.source_ids)
            .filter(|(t, _)| t.direction == direction)
            .map(|(_, &id)| id)
            .collect();
        if ids.is_empty() {
            continue;
        }
        ids.sort_unstable();
        ids.dedup();
        let code = direction.code();
        let count = |kind: Manoeuvre| {
            lane_changes
                .iter()
                .filter(|c| c.direction == code && c.kind == kind)
                .count()
        };
        directions.push(DirectionSummary {
            direction: code,
            vehicles: ids.len(),
            lanes: recording.markings(direction).len().saturating_sub(1),
            lane_changes_rlc: count(Manoeuvre::RightLaneChange),
            lane_changes_llc: count(Manoeuvre::LeftLaneChange),
        });
    }
    Ok(RecordingSummary {
        name: recording.name.clone(),
        path: input.path.display().to_string(),
        vehicles: input.vehicles(),
        tracks: recording.tracks.len(),
        rows: recording.rows(),
        frames,
        first_frame,
        last_frame,
        frame_rate: recording.frame_rate,
        duration_s: frames as f64 / recording.frame_rate,
        directions,
        lane_changes,
    })
}

fn direction_name(code: u8) -> &'static str {
    if code == 1 {
        "direction 1 (upper, towards -x)"
    } else {
        "direction 2 (lower, towards +x)"
    }
}

fn text_report(summary: &InspectSummary) -> String {
    let mut out = String::new();
    for r in &summary.recordings {
        outln!(out, "{} ({})", r.name, r.path);
        outln!(
            out,
            "  {} vehicles ({} tracks, {} rows), {} frames {}..{} at {} Hz ({:.1} s)",
            r.vehicles,
            r.tracks,
            r.rows,
            r.frames,
            r.first_frame,
            r.last_frame,
            r.frame_rate,
            r.duration_s
        );
        for d in &r.directions {
            outln!(
                out,
                "  {}: {} vehicles, {} lanes, lane changes {} RLC, {} LLC",
                direction_name(d.direction),
                d.vehicles,
                d.lanes,
                d.lane_changes_rlc,
                d.lane_changes_llc
            );
        }
        if r.lane_changes.is_empty() {
            outln!(out, "  no lane changes");
        } else {
            outln!(out, "  lane changes (vehicle, time, lane ids, kind):");
            for c in &r.lane_changes {
                outln!(
                    out,
                    "    vehicle {:>6}  t = {:>8.2} s (frame {})  lane {} -> {}  {} ({})",
                    c.vehicle,
                    c.time_s,
                    c.frame,
                    c.from_lane,
                    c.to_lane,
                    c.kind.short_name(),
                    if c.kind == Manoeuvre::LeftLaneChange {
                        "left"
                    } else {
                        "right"
                    }
                );
            }
        }
    }
    if summary.recordings.len() > 1 {
        let llc = summary
            .lane_changes
            .iter()
            .filter(|c| c.kind == Manoeuvre::LeftLaneChange)
            .count();
        outln!(
            out,
            "total: {} recordings, {} vehicles ({} distinct ids per file), {} frames, \
             {} lane changes ({} RLC, {} LLC)",
            summary.recordings.len(),
            summary.vehicles,
            summary.distinct_vehicle_ids,
            summary.frames,
            summary.lane_changes.len(),
            summary.lane_changes.len() - llc,
            llc
        );
    }
    out
}

fn distinct_ids_per_file(inputs: &[SourceRecording]) -> usize {
    let mut keys: Vec<(&std::path::Path, i64)> = inputs
        .iter()
        .flat_map(|input| {
            input
                .source_ids
                .iter()
                .map(|&id| (input.path.as_path(), id))
        })
        .collect();
    keys.sort_unstable();
    keys.dedup();
    keys.len()
}

pub fn run(args: &InspectArgs) -> Result<(), String> {
    let format = resolve_format(args.format, &args.inputs)?;
    check_location(format, args.location.as_deref())?;
    let options = ReadOptions {
        location: args.location.clone(),
        repair: args.repair,
    };
    let inputs = read_inputs(format, &args.inputs, &options)?;
    eprint!("{}", crate::input::repair_report(&inputs));
    let recordings = inputs
        .iter()
        .map(summarise)
        .collect::<Result<Vec<_>, _>>()?;
    let frame_rate = recordings
        .first()
        .map(|r| r.frame_rate)
        .filter(|&rate| recordings.iter().all(|r| r.frame_rate == rate));
    let summary = InspectSummary {
        format: format!("{format:?}").to_lowercase(),
        vehicles: recordings.iter().map(|r| r.vehicles).sum(),
        distinct_vehicle_ids: distinct_ids_per_file(&inputs),
        tracks: recordings.iter().map(|r| r.tracks).sum(),
        rows: recordings.iter().map(|r| r.rows).sum(),
        frames: recordings.iter().map(|r| r.frames).sum(),
        frame_rate,
        lane_changes: recordings
            .iter()
            .flat_map(|r| r.lane_changes.iter().cloned())
            .collect(),
        recordings,
    };
    if args.json {
        let text = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
        emit(&format!("{text}\n"))
    } else {
        emit(&text_report(&summary))
    }
}
