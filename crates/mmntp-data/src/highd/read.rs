//! The highD reader: `recordingMeta` and `tracksMeta`, lane-id validation, track assembly
//! and frame repair. The CSV layer is `crate::cells::table`; `XX_tracks.csv` is parsed by
//! [`super::tracks_file`].

use std::collections::HashMap;
use std::path::Path;

use csv::ByteRecord;

use super::tracks_file::parse_tracks_file;
use super::{
    FrameRepair, FrameRepairs, HighdPaths, HighdRead, HighdReadOptions, HighdRecordingMeta,
};
use crate::cells::number::parse_f64;
use crate::cells::table::Table;
use crate::error::{DataError, Result};
use crate::recording::{DrivingDirection, Recording, SourceFormat, Track, VehicleClass};

/// Longest run of missing frames [`FrameRepair::SortAndFill`] interpolates over (5 s at
/// 25 Hz); a longer hole is more likely a wrong frame number than a dropped detection.
const MAX_FILLED_GAP: i64 = 125;

/// Reads recording `id` (the file prefix, e.g. `"01"`) from `dir`, rejecting any file that
/// needs repair. The recording's `name` is `id`.
pub fn read_highd(dir: impl AsRef<Path>, id: &str) -> Result<Recording> {
    read_highd_with(dir, id, HighdReadOptions::default()).map(|read| read.recording)
}

/// Reads recording `id` from `dir` with explicit options, returning the descriptive
/// metadata and the repair counts as well.
pub fn read_highd_with(
    dir: impl AsRef<Path>,
    id: &str,
    options: HighdReadOptions,
) -> Result<HighdRead> {
    let paths = HighdPaths::new(dir, id);
    let recording_meta = read_recording_meta(&paths.recording_meta)?;
    let metas = read_tracks_meta(&paths.tracks_meta)?;
    let lanes = LaneIds::new(&recording_meta.upper, &recording_meta.lower);
    let (tracks, repairs) = read_tracks(&paths, metas, options.frame_repair, &lanes)?;
    Ok(HighdRead {
        recording: Recording {
            name: id.to_string(),
            source: SourceFormat::HighD,
            frame_rate: recording_meta.frame_rate,
            upper_lane_markings: recording_meta.upper,
            lower_lane_markings: recording_meta.lower,
            lower_road_edges: None,
            tracks,
        },
        meta: recording_meta.meta,
        repairs,
    })
}

/// The ids (file prefixes) of every complete recording in `dir` (all three files present),
/// sorted.
pub fn find_highd_recordings(dir: impl AsRef<Path>) -> Result<Vec<String>> {
    let dir = dir.as_ref();
    let io = |source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let name = entry.map_err(io)?.file_name();
        let Some(id) = name.to_str().and_then(|n| n.strip_suffix("_tracks.csv")) else {
            continue;
        };
        let paths = HighdPaths::new(dir, id);
        if paths.tracks_meta.is_file() && paths.recording_meta.is_file() {
            ids.push(id.to_string());
        }
    }
    ids.sort();
    Ok(ids)
}

struct RecordingMetaRow {
    frame_rate: f64,
    upper: Vec<f64>,
    lower: Vec<f64>,
    meta: HighdRecordingMeta,
}

fn read_recording_meta(path: &Path) -> Result<RecordingMetaRow> {
    let mut table = Table::open(path)?;
    let frame_rate_col = table.column("frameRate")?;
    let upper_col = table.column("upperLaneMarkings")?;
    let lower_col = table.column("lowerLaneMarkings")?;
    // Descriptive columns are optional: nothing downstream depends on them.
    let location_col = table.optional_column("locationId");
    let speed_col = table.optional_column("speedLimit");
    let month_col = table.optional_column("month");
    let week_day_col = table.optional_column("weekDay");
    let start_col = table.optional_column("startTime");

    let mut record = ByteRecord::new();
    let Some(row) = table.next(&mut record)? else {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    };
    let frame_rate = table.real(&record, frame_rate_col, row)?;
    if frame_rate <= 0.0 {
        return Err(table.invalid_value(
            frame_rate_col,
            row,
            format!("frame rate {frame_rate} is not positive"),
        ));
    }
    let upper = lane_markings(&table, &record, upper_col, row)?;
    let lower = lane_markings(&table, &record, lower_col, row)?;
    let mut meta = HighdRecordingMeta::default();
    if let Some(c) = location_col {
        meta.location_id = table.int(&record, c, row)?;
    }
    if let Some(c) = speed_col {
        let limit = table.real(&record, c, row)?;
        meta.speed_limit = (limit > 0.0).then_some(limit);
    }
    for (col, field) in [
        (month_col, &mut meta.month),
        (week_day_col, &mut meta.week_day),
        (start_col, &mut meta.start_time),
    ] {
        if let Some(c) = col {
            *field = table.text(&record, c, row)?.to_string();
        }
    }
    if let Some(extra) = table.next(&mut record)? {
        return Err(DataError::Inconsistent {
            path: path.to_path_buf(),
            message: format!("row {extra}: a recordingMeta file has exactly one data row"),
        });
    }
    Ok(RecordingMetaRow {
        frame_rate,
        upper,
        lower,
        meta,
    })
}

/// `8.51;12.59;16.43` → the y values, which must increase (top to bottom).
fn lane_markings(
    table: &Table,
    record: &ByteRecord,
    column: usize,
    row: usize,
) -> Result<Vec<f64>> {
    let cell = &record[column];
    let mut markings = Vec::new();
    if cell.iter().all(u8::is_ascii_whitespace) {
        return Ok(markings);
    }
    for piece in cell.split(|&b| b == b';') {
        match parse_f64(piece) {
            Some(v) if v.is_finite() => markings.push(v),
            Some(_) => return Err(table.non_finite(piece, column, row)),
            None => {
                return Err(table.invalid_number(
                    piece,
                    column,
                    row,
                    "`;`-separated list of numbers",
                ))
            }
        }
    }
    if markings.windows(2).any(|w| w[1] <= w[0]) {
        return Err(table.invalid_value(
            column,
            row,
            format!("lane markings {markings:?} do not increase top to bottom"),
        ));
    }
    Ok(markings)
}

/// One `tracksMeta` row, kept to check the trajectory rows against it.
struct TrackMeta {
    row: usize,
    initial_frame: i64,
    final_frame: i64,
}

fn read_tracks_meta(path: &Path) -> Result<Vec<(Track, TrackMeta)>> {
    let mut table = Table::open(path)?;
    let id_col = table.column("id")?;
    let width_col = table.column("width")?;
    let height_col = table.column("height")?;
    let initial_col = table.column("initialFrame")?;
    let final_col = table.column("finalFrame")?;
    let class_col = table.column("class")?;
    let direction_col = table.column("drivingDirection")?;

    let mut record = ByteRecord::new();
    let mut tracks = Vec::new();
    let mut rows_by_id: HashMap<u32, usize> = HashMap::new();
    while let Some(row) = table.next(&mut record)? {
        let id: u32 = table.int_as(&record, id_col, row, "track id")?;
        if id == 0 {
            return Err(table.invalid_value(
                id_col,
                row,
                "track id 0 is reserved for \"no vehicle\"".into(),
            ));
        }
        if let Some(first) = rows_by_id.insert(id, row) {
            return Err(table.invalid_value(
                id_col,
                row,
                format!("track {id} is already defined at row {first}"),
            ));
        }
        // highD's `width` is the extent along x (the vehicle's length), `height` across.
        let length = table.real(&record, width_col, row)?;
        let width = table.real(&record, height_col, row)?;
        for (value, col) in [(length, width_col), (width, height_col)] {
            if value <= 0.0 {
                return Err(table.invalid_value(
                    col,
                    row,
                    format!("box size {value} is not positive"),
                ));
            }
        }
        let initial_frame = table.int(&record, initial_col, row)?;
        let final_frame = table.int(&record, final_col, row)?;
        if final_frame < initial_frame {
            return Err(table.invalid_value(
                final_col,
                row,
                format!("final frame {final_frame} is before initial frame {initial_frame}"),
            ));
        }
        let class = VehicleClass::parse(table.text(&record, class_col, row)?);
        let code = table.int(&record, direction_col, row)?;
        let direction = DrivingDirection::from_code(code).ok_or_else(|| {
            table.invalid_value(
                direction_col,
                row,
                format!("driving direction {code} is neither 1 nor 2"),
            )
        })?;
        tracks.push((
            Track::new(id, length, width, class, direction),
            TrackMeta {
                row,
                initial_frame,
                final_frame,
            },
        ));
    }
    if tracks.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(tracks)
}

/// The `laneId` values each carriageway's markings allow (DATA-FORMATS.md 2.3: ids count the
/// markings of both carriageways from the top, so the upper lanes are `2..=n_upper` and the
/// lower ones follow after the median). A carriageway with fewer than two markings allows
/// none; the pipeline reports that recording-wide (`LaneMarkings`), so rows are not checked.
struct LaneIds {
    upper: Option<std::ops::RangeInclusive<i32>>,
    lower: Option<std::ops::RangeInclusive<i32>>,
}

impl LaneIds {
    fn new(upper: &[f64], lower: &[f64]) -> Self {
        let range = |first: i32, markings: usize| {
            let lanes = i32::try_from(markings).ok()?.checked_sub(1)?;
            (lanes >= 1).then(|| first..=first + lanes - 1)
        };
        let upper_first = 2;
        let lower_first = i32::try_from(upper.len()).unwrap_or(i32::MAX - 2) + 2;
        LaneIds {
            upper: range(upper_first, upper.len()),
            lower: range(lower_first, lower.len()),
        }
    }

    /// Why `lane` cannot be a lane of `direction`, if it cannot.
    fn check(&self, direction: DrivingDirection, lane: i32) -> Option<String> {
        let (range, side) = match direction {
            DrivingDirection::Upper => (self.upper.as_ref()?, "upper"),
            DrivingDirection::Lower => (self.lower.as_ref()?, "lower"),
        };
        (!range.contains(&lane)).then(|| {
            format!(
                "lane {lane} is outside the {side} carriageway's lanes {} to {} \
                 (from the recording's lane markings)",
                range.start(),
                range.end()
            )
        })
    }
}

fn read_tracks(
    paths: &HighdPaths,
    metas: Vec<(Track, TrackMeta)>,
    repair: FrameRepair,
    lanes: &LaneIds,
) -> Result<(Vec<Track>, FrameRepairs)> {
    let path = &paths.tracks;
    let drop_missing = repair == FrameRepair::SortAndFill;
    let (columns, cols, chunks) = parse_tracks_file(path, drop_missing)?;
    let (mut tracks, metas): (Vec<Track>, Vec<TrackMeta>) = metas.into_iter().unzip();
    for (track, meta) in tracks.iter_mut().zip(&metas) {
        // The metadata says how long each track is; trust it only as far as is sane.
        let n = usize::try_from(
            meta.final_frame
                .saturating_sub(meta.initial_frame)
                .saturating_add(1),
        )
        .unwrap_or(0)
        .min(1 << 20);
        track.frame.reserve_exact(n);
        track.x.reserve_exact(n);
        track.y.reserve_exact(n);
        track.x_velocity.reserve_exact(n);
        track.y_velocity.reserve_exact(n);
        track.x_acceleration.reserve_exact(n);
        track.y_acceleration.reserve_exact(n);
        track.lane_id.reserve_exact(n);
        track.neighbours.reserve_exact(n);
    }
    let index: HashMap<u32, usize> = tracks.iter().enumerate().map(|(i, t)| (t.id, i)).collect();
    let mut previous_frame: Vec<Option<i64>> = vec![None; tracks.len()];
    let mut needs_repair = vec![false; tracks.len()];
    // Tracks that lost rows with missing values, which may now start late or end early;
    // `lost_unknown` when a row's id itself was missing (any track may have lost it).
    let mut lost_rows = vec![false; tracks.len()];
    let mut lost_unknown = false;
    // Line numbers are only needed to report a gap too long to repair.
    let mut lines: Vec<Vec<usize>> = match repair {
        FrameRepair::Reject => Vec::new(),
        FrameRepair::SortAndFill => vec![Vec::new(); tracks.len()],
    };
    let mut repairs = FrameRepairs::default();
    // highD files group rows by track, so the id of the previous row is almost always it.
    let mut last: Option<(u32, usize)> = None;
    let mut n_rows = 0usize;

    for (rows, error) in chunks {
        let mut missing = rows.missing.iter().copied().peekable();
        for k in 0..rows.id.len() {
            let (row, id, frame) = (rows.line[k], rows.id[k], rows.frame[k]);
            n_rows += 1;
            if missing.next_if_eq(&k).is_some() {
                // Dropped: the gap it leaves is found and filled like any other.
                repairs.rows_with_missing_values += 1;
                match index.get(&id) {
                    Some(&t) => lost_rows[t] = true,
                    None => lost_unknown = true,
                }
                continue;
            }
            let t = match last {
                Some((last_id, t)) if last_id == id => t,
                _ => {
                    let t = *index.get(&id).ok_or_else(|| DataError::UnknownTrack {
                        path: path.clone(),
                        row,
                        column: columns.column_name(cols.id),
                        id,
                        meta: paths.tracks_meta.clone(),
                    })?;
                    last = Some((id, t));
                    t
                }
            };
            if let Some(previous) = previous_frame[t] {
                if frame <= previous || frame > previous.saturating_add(1) {
                    if repair == FrameRepair::Reject {
                        let column = columns.column_name(cols.frame);
                        return Err(if frame <= previous {
                            DataError::FrameOrder {
                                path: path.clone(),
                                row,
                                column,
                                id,
                                frame,
                                previous,
                            }
                        } else {
                            DataError::FrameGap {
                                path: path.clone(),
                                row,
                                column,
                                id,
                                frame,
                                previous,
                            }
                        });
                    }
                    if frame <= previous {
                        repairs.rows_out_of_order += 1;
                    }
                    needs_repair[t] = true;
                }
            }
            previous_frame[t] = Some(frame);

            let track = &mut tracks[t];
            if let Some(message) = lanes.check(track.direction, rows.lane_id[k]) {
                return Err(DataError::InvalidValue {
                    path: path.clone(),
                    row,
                    column: columns.column_name(cols.lane_id),
                    message,
                });
            }
            let [x, y, vx, vy, ax, ay] = rows.motion[k];
            track.frame.push(frame);
            track.x.push(x);
            track.y.push(y);
            track.x_velocity.push(vx);
            track.y_velocity.push(vy);
            track.x_acceleration.push(ax);
            track.y_acceleration.push(ay);
            track.lane_id.push(rows.lane_id[k]);
            track.neighbours.push(rows.neighbours[k]);
            if let Some(lines) = lines.get_mut(t) {
                lines.push(row);
            }
        }
        if let Some(error) = error {
            return Err(error);
        }
    }
    if n_rows == 0 {
        return Err(DataError::Empty { path: path.clone() });
    }

    for (t, track) in tracks.iter_mut().enumerate() {
        if needs_repair[t] {
            repair_track(track, &lines[t], path, &mut repairs)?;
        }
        if needs_repair[t] || lost_rows[t] {
            repairs.tracks_repaired += 1;
        }
    }
    for (t, (track, meta)) in tracks.iter().zip(&metas).enumerate() {
        // Rows dropped at a track's ends cannot be interpolated: the track is shorter.
        let shortened = lost_rows[t] || lost_unknown;
        let inconsistent = |column: &str, message: String| DataError::InvalidValue {
            path: paths.tracks_meta.clone(),
            row: meta.row,
            column: column.to_string(),
            message,
        };
        let (Some(&first), Some(&last)) = (track.frame.first(), track.frame.last()) else {
            return Err(inconsistent(
                "id",
                format!("track {} has no rows in {}", track.id, path.display()),
            ));
        };
        if first != meta.initial_frame && !(shortened && first > meta.initial_frame) {
            return Err(inconsistent(
                "initialFrame",
                format!(
                    "says {} but the rows of track {} start at frame {first}",
                    meta.initial_frame, track.id
                ),
            ));
        }
        if last != meta.final_frame && !(shortened && last < meta.final_frame) {
            return Err(inconsistent(
                "finalFrame",
                format!(
                    "says {} but the rows of track {} end at frame {last}",
                    meta.final_frame, track.id
                ),
            ));
        }
    }
    Ok((tracks, repairs))
}

/// Sorts a track's rows by frame, drops repeated frames and interpolates missing ones.
fn repair_track(
    track: &mut Track,
    lines: &[usize],
    path: &Path,
    repairs: &mut FrameRepairs,
) -> Result<()> {
    let mut order: Vec<usize> = (0..track.len()).collect();
    // Stable, so among rows with the same frame the first in the file comes first and is kept.
    order.sort_by_key(|&i| track.frame[i]);
    order.dedup_by_key(|i| track.frame[*i]);
    repairs.duplicate_rows_dropped += track.len() - order.len();

    let old = std::mem::replace(
        track,
        Track::new(
            track.id,
            track.length,
            track.width,
            track.class,
            track.direction,
        ),
    );
    for (k, &i) in order.iter().enumerate() {
        if k > 0 {
            let j = order[k - 1];
            let gap = old.frame[i].saturating_sub(old.frame[j]);
            if gap > MAX_FILLED_GAP {
                return Err(DataError::FrameGap {
                    path: path.to_path_buf(),
                    row: lines[i],
                    column: "frame".into(),
                    id: old.id,
                    frame: old.frame[i],
                    previous: old.frame[j],
                });
            }
            for step in 1..gap {
                let w = step as f64 / gap as f64;
                let lerp = |c: &[f64]| c[j] + w * (c[i] - c[j]);
                track.frame.push(old.frame[j] + step);
                track.x.push(lerp(&old.x));
                track.y.push(lerp(&old.y));
                track.x_velocity.push(lerp(&old.x_velocity));
                track.y_velocity.push(lerp(&old.y_velocity));
                track.x_acceleration.push(lerp(&old.x_acceleration));
                track.y_acceleration.push(lerp(&old.y_acceleration));
                track.lane_id.push(old.lane_id[j]);
                track.neighbours.push(old.neighbours[j]);
                repairs.frames_interpolated += 1;
            }
        }
        track.frame.push(old.frame[i]);
        track.x.push(old.x[i]);
        track.y.push(old.y[i]);
        track.x_velocity.push(old.x_velocity[i]);
        track.y_velocity.push(old.y_velocity[i]);
        track.x_acceleration.push(old.x_acceleration[i]);
        track.y_acceleration.push(old.y_acceleration[i]);
        track.lane_id.push(old.lane_id[i]);
        track.neighbours.push(old.neighbours[i]);
    }
    Ok(())
}
