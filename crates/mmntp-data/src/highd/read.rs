//! The highD reader.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use csv::{ByteRecord, ReaderBuilder};
use rayon::prelude::*;

use super::number::{parse_f64, parse_i64};
use super::{
    FrameRepair, FrameRepairs, HighdPaths, HighdRead, HighdReadOptions, HighdRecordingMeta,
};
use crate::error::{DataError, Result};
use crate::recording::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};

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
    let (tracks, repairs) = read_tracks(&paths, metas, options.frame_repair)?;
    Ok(HighdRead {
        recording: Recording {
            name: id.to_string(),
            source: SourceFormat::HighD,
            frame_rate: recording_meta.frame_rate,
            upper_lane_markings: recording_meta.upper,
            lower_lane_markings: recording_meta.lower,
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

/// A file's header and the cell parsers that name the file, line and column on failure.
struct Columns {
    path: PathBuf,
    headers: ByteRecord,
}

/// A CSV file with a header, read record by record without per-cell allocation.
struct Table {
    columns: Columns,
    reader: csv::Reader<File>,
}

impl std::ops::Deref for Table {
    type Target = Columns;
    fn deref(&self) -> &Columns {
        &self.columns
    }
}

fn empty_header(headers: &ByteRecord) -> bool {
    headers
        .iter()
        .all(|h| h.iter().all(u8::is_ascii_whitespace))
}

impl Table {
    fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut reader = ReaderBuilder::new()
            .has_headers(true)
            // Field counts are checked here so the error can name the row and both counts.
            .flexible(true)
            .from_reader(file);
        let headers = reader
            .byte_headers()
            .map_err(|e| csv_error(path, e))?
            .clone();
        if empty_header(&headers) {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(Table {
            columns: Columns {
                path: path.to_path_buf(),
                headers,
            },
            reader,
        })
    }

    /// Reads the next record; returns its 1-based line number, `None` at the end.
    fn next(&mut self, record: &mut ByteRecord) -> Result<Option<usize>> {
        next_record(&mut self.reader, &self.columns, 0, record)
    }
}

/// Reads the next record of `reader` (whose first line is line `line_offset + 1` of the
/// file) and checks its field count.
fn next_record<R: std::io::Read>(
    reader: &mut csv::Reader<R>,
    columns: &Columns,
    line_offset: usize,
    record: &mut ByteRecord,
) -> Result<Option<usize>> {
    match reader.read_byte_record(record) {
        Ok(false) => Ok(None),
        Ok(true) => {
            let row = line_offset + record.position().map_or(0, |p| p.line() as usize);
            if record.len() != columns.headers.len() {
                return Err(DataError::TruncatedRow {
                    path: columns.path.clone(),
                    row,
                    expected: columns.headers.len(),
                    found: record.len(),
                    positional: false,
                });
            }
            Ok(Some(row))
        }
        Err(e) => {
            let mut error = csv_error(&columns.path, e);
            if let DataError::Csv { row, .. } = &mut error {
                *row += line_offset;
            }
            Err(error)
        }
    }
}

impl Columns {
    fn optional_column(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| {
            let h = std::str::from_utf8(h).unwrap_or("");
            h.trim().trim_start_matches('\u{feff}') == name
        })
    }

    fn column(&self, name: &str) -> Result<usize> {
        self.optional_column(name)
            .ok_or_else(|| DataError::MissingColumn {
                path: self.path.clone(),
                column: name.to_string(),
            })
    }

    fn column_name(&self, column: usize) -> String {
        String::from_utf8_lossy(&self.headers[column])
            .trim()
            .to_string()
    }

    fn real(&self, record: &ByteRecord, column: usize, row: usize) -> Result<f64> {
        let cell = &record[column];
        match parse_f64(cell) {
            Some(v) if v.is_finite() => Ok(v),
            Some(_) => Err(self.non_finite(cell, column, row)),
            None => Err(self.invalid_number(cell, column, row, "number")),
        }
    }

    fn int(&self, record: &ByteRecord, column: usize, row: usize) -> Result<i64> {
        let cell = &record[column];
        match parse_i64(cell) {
            Some(v) => Ok(v),
            None => match parse_f64(cell) {
                Some(v) if !v.is_finite() => Err(self.non_finite(cell, column, row)),
                _ => Err(self.invalid_number(cell, column, row, "integer")),
            },
        }
    }

    /// An integer that must fit `T` (ids, lane ids); out of range is an invalid value.
    fn int_as<T: TryFrom<i64>>(
        &self,
        record: &ByteRecord,
        column: usize,
        row: usize,
        what: &str,
    ) -> Result<T> {
        let v = self.int(record, column, row)?;
        T::try_from(v)
            .map_err(|_| self.invalid_value(column, row, format!("{v} is not a valid {what}")))
    }

    fn text<'r>(&self, record: &'r ByteRecord, column: usize, row: usize) -> Result<&'r str> {
        std::str::from_utf8(&record[column])
            .map(str::trim)
            .map_err(|_| self.invalid_value(column, row, "not valid UTF-8".into()))
    }

    #[cold]
    fn invalid_number(
        &self,
        cell: &[u8],
        column: usize,
        row: usize,
        expected: &'static str,
    ) -> DataError {
        DataError::InvalidNumber {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            value: String::from_utf8_lossy(cell).into_owned(),
            expected,
        }
    }

    #[cold]
    fn non_finite(&self, cell: &[u8], column: usize, row: usize) -> DataError {
        DataError::NonFinite {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            value: String::from_utf8_lossy(cell).into_owned(),
        }
    }

    #[cold]
    fn invalid_value(&self, column: usize, row: usize, message: String) -> DataError {
        DataError::InvalidValue {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            message,
        }
    }
}

fn csv_error(path: &Path, error: csv::Error) -> DataError {
    let row = error.position().map_or(0, |p| p.line() as usize);
    let message = error.to_string();
    match error.into_kind() {
        csv::ErrorKind::Io(source) => DataError::Io {
            path: path.to_path_buf(),
            source,
        },
        _ => DataError::Csv {
            path: path.to_path_buf(),
            row,
            message,
        },
    }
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

/// Column indices of the trajectory quantities in `XX_tracks.csv`.
struct TrackColumns {
    frame: usize,
    id: usize,
    x: usize,
    y: usize,
    x_velocity: usize,
    y_velocity: usize,
    x_acceleration: usize,
    y_acceleration: usize,
    lane_id: usize,
    neighbours: [usize; 8],
}

impl TrackColumns {
    fn find(table: &Columns) -> Result<Self> {
        let mut neighbours = [0; 8];
        for (slot, n) in neighbours.iter_mut().zip(Neighbour::ALL) {
            *slot = table.column(n.highd_column())?;
        }
        Ok(TrackColumns {
            frame: table.column("frame")?,
            id: table.column("id")?,
            x: table.column("x")?,
            y: table.column("y")?,
            x_velocity: table.column("xVelocity")?,
            y_velocity: table.column("yVelocity")?,
            x_acceleration: table.column("xAcceleration")?,
            y_acceleration: table.column("yAcceleration")?,
            lane_id: table.column("laneId")?,
            neighbours,
        })
    }
}

/// Trajectory rows parsed from one chunk of `XX_tracks.csv`, in file order.
#[derive(Default)]
struct ParsedRows {
    line: Vec<usize>,
    id: Vec<u32>,
    frame: Vec<i64>,
    /// x, y, xVelocity, yVelocity, xAcceleration, yAcceleration.
    motion: Vec<[f64; 6]>,
    lane_id: Vec<i32>,
    neighbours: Vec<[u32; 8]>,
}

/// A chunk's rows up to its first bad cell, and that error.
type ChunkRows = (ParsedRows, Option<DataError>);

/// Below this size a file is parsed on one thread; above, in one chunk per thread.
const PARALLEL_MIN_BYTES: usize = 1 << 20;

/// Parses records until the end or the first bad cell. The rows before the error are kept
/// so that the caller can report an earlier consistency error first, exactly as a
/// sequential reader would.
fn parse_rows<R: std::io::Read>(
    mut reader: csv::Reader<R>,
    columns: &Columns,
    cols: &TrackColumns,
    line_offset: usize,
    capacity: usize,
) -> (ParsedRows, Option<DataError>) {
    let mut rows = ParsedRows::default();
    rows.line.reserve(capacity);
    rows.id.reserve(capacity);
    rows.frame.reserve(capacity);
    rows.motion.reserve(capacity);
    rows.lane_id.reserve(capacity);
    rows.neighbours.reserve(capacity);
    let mut record = ByteRecord::new();
    let motion_cols = [
        cols.x,
        cols.y,
        cols.x_velocity,
        cols.y_velocity,
        cols.x_acceleration,
        cols.y_acceleration,
    ];
    let parse_one = |record: &ByteRecord, row: usize, rows: &mut ParsedRows| -> Result<()> {
        let id: u32 = columns.int_as(record, cols.id, row, "track id")?;
        let frame = columns.int(record, cols.frame, row)?;
        let mut motion = [0.0; 6];
        for (slot, &col) in motion.iter_mut().zip(&motion_cols) {
            *slot = columns.real(record, col, row)?;
        }
        let lane_id = columns.int_as(record, cols.lane_id, row, "lane id")?;
        let mut neighbours = [0u32; 8];
        for (slot, &col) in neighbours.iter_mut().zip(&cols.neighbours) {
            *slot = columns.int_as(record, col, row, "track id (0 = none)")?;
        }
        rows.line.push(row);
        rows.id.push(id);
        rows.frame.push(frame);
        rows.motion.push(motion);
        rows.lane_id.push(lane_id);
        rows.neighbours.push(neighbours);
        Ok(())
    };
    loop {
        let row = match next_record(&mut reader, columns, line_offset, &mut record) {
            Ok(Some(row)) => row,
            Ok(None) => return (rows, None),
            Err(e) => return (rows, Some(e)),
        };
        if let Err(e) = parse_one(&record, row, &mut rows) {
            return (rows, Some(e));
        }
    }
}

/// Parses the whole of `XX_tracks.csv`: the header first, then the data rows, split at
/// line ends into one chunk per thread when the file is large and has no quoted fields
/// (a quoted field may hold a line break, so such a file is parsed in one piece).
fn parse_tracks_file(path: &Path) -> Result<(Columns, TrackColumns, Vec<ChunkRows>)> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let builder = || {
        let mut b = ReaderBuilder::new();
        b.flexible(true);
        b
    };
    let quoted = bytes.contains(&b'"');
    let header_end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .map_or(bytes.len(), |i| i + 1);
    let mut header_reader = builder().has_headers(true).from_reader(if quoted {
        &bytes[..]
    } else {
        &bytes[..header_end]
    });
    let headers = header_reader
        .byte_headers()
        .map_err(|e| csv_error(path, e))?
        .clone();
    if empty_header(&headers) {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let columns = Columns {
        path: path.to_path_buf(),
        headers,
    };
    let cols = TrackColumns::find(&columns)?;
    // A highD row is about 110 bytes; reserving from that avoids most regrowth.
    let estimate = |n: usize| n / 96 + 16;
    if quoted || bytes.len() < PARALLEL_MIN_BYTES {
        let parsed = if quoted {
            parse_rows(header_reader, &columns, &cols, 0, estimate(bytes.len()))
        } else {
            let data = &bytes[header_end..];
            parse_rows(
                builder().has_headers(false).from_reader(data),
                &columns,
                &cols,
                1,
                estimate(data.len()),
            )
        };
        return Ok((columns, cols, vec![parsed]));
    }
    let data = &bytes[header_end..];
    let n_chunks = rayon::current_num_threads().clamp(1, 64);
    let mut bounds = vec![0usize];
    for k in 1..n_chunks {
        let target = (data.len() * k / n_chunks).max(*bounds.last().unwrap_or(&0));
        let cut = data[target..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |i| target + i + 1);
        bounds.push(cut);
    }
    bounds.push(data.len());
    bounds.dedup();
    // Line of each chunk's first byte: the header is line 1.
    let mut first_lines = vec![2usize];
    for w in bounds.windows(2).take(bounds.len().saturating_sub(2)) {
        let newlines = data[w[0]..w[1]].iter().filter(|&&b| b == b'\n').count();
        first_lines.push(first_lines.last().unwrap_or(&2) + newlines);
    }
    let chunks: Vec<(&[u8], usize)> = bounds
        .windows(2)
        .map(|w| &data[w[0]..w[1]])
        .zip(first_lines)
        .collect();
    let parsed = chunks
        .par_iter()
        .map(|&(chunk, first_line)| {
            parse_rows(
                builder().has_headers(false).from_reader(chunk),
                &columns,
                &cols,
                first_line - 1,
                estimate(chunk.len()),
            )
        })
        .collect();
    Ok((columns, cols, parsed))
}

fn read_tracks(
    paths: &HighdPaths,
    metas: Vec<(Track, TrackMeta)>,
    repair: FrameRepair,
) -> Result<(Vec<Track>, FrameRepairs)> {
    let path = &paths.tracks;
    let (columns, cols, chunks) = parse_tracks_file(path)?;
    let (mut tracks, metas): (Vec<Track>, Vec<TrackMeta>) = metas.into_iter().unzip();
    for (track, meta) in tracks.iter_mut().zip(&metas) {
        // The metadata says how long each track is; trust it only as far as is sane.
        let n = usize::try_from(meta.final_frame - meta.initial_frame + 1)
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
        for k in 0..rows.id.len() {
            let (row, id, frame) = (rows.line[k], rows.id[k], rows.frame[k]);
            n_rows += 1;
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
                if frame <= previous || frame > previous + 1 {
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
            repairs.tracks_repaired += 1;
        }
    }
    for (track, meta) in tracks.iter().zip(&metas) {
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
        if first != meta.initial_frame {
            return Err(inconsistent(
                "initialFrame",
                format!(
                    "says {} but the rows of track {} start at frame {first}",
                    meta.initial_frame, track.id
                ),
            ));
        }
        if last != meta.final_frame {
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
            let gap = old.frame[i] - old.frame[j];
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
