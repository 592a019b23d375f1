//! The highD reader.

use std::collections::HashMap;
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

/// A file's header and the cell parsers that name the file, line and column on failure.
struct Columns {
    path: PathBuf,
    headers: ByteRecord,
    /// Rows of `XX_tracks.csv` with a missing value (see [`is_missing_value`]) are kept as
    /// placeholders marked in [`ParsedRows::missing`] instead of failing the read.
    drop_missing: bool,
}

/// Whether a cell parse failed on a missing value: an empty cell, NaN or an infinity (what
/// exporters write for "no measurement"), as opposed to text that is no number at all.
fn is_missing_value(error: &DataError) -> bool {
    match error {
        DataError::NonFinite { .. } => true,
        DataError::InvalidNumber { value, .. } => value.trim().is_empty(),
        _ => false,
    }
}

/// A CSV file with a header, read record by record without per-cell allocation.
struct Table {
    columns: Columns,
    reader: csv::Reader<std::io::Cursor<Vec<u8>>>,
    lines: LineCounter,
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

fn read_file(path: &Path) -> Result<Vec<u8>> {
    crate::cells::read_bytes(path)
}

impl Table {
    fn open(path: &Path) -> Result<Self> {
        let bytes = read_file(path)?;
        let mut reader = ReaderBuilder::new()
            .has_headers(true)
            // Field counts are checked here so the error can name the row and both counts.
            .flexible(true)
            .from_reader(std::io::Cursor::new(bytes));
        let headers = reader
            .byte_headers()
            .map_err(|e| csv_error(path, e, 0))?
            .clone();
        if empty_header(&headers) {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
            });
        }
        crate::cells::check_unique_header(path, &headers)?;
        Ok(Table {
            columns: Columns {
                path: path.to_path_buf(),
                headers,
                drop_missing: false,
            },
            reader,
            lines: LineCounter::new(1),
        })
    }

    /// Reads the next record; returns its 1-based line number, `None` at the end.
    fn next(&mut self, record: &mut ByteRecord) -> Result<Option<usize>> {
        let found = self.reader.read_byte_record(record);
        let bytes = self.reader.get_ref().get_ref();
        checked_record(found, bytes, &mut self.lines, &self.columns, record)
    }
}

/// Turns byte offsets into 1-based line numbers, moving forward only.
///
/// The csv crate's own `Position::line` counts lines as it consumes terminators, so after a
/// blank line or a `\r\n` it names an earlier line than the record's; counting here from the
/// record's first byte gives the line a user sees in an editor.
#[derive(Debug)]
struct LineCounter {
    byte: usize,
    line: usize,
}

impl LineCounter {
    /// A counter for a slice whose first byte is on line `first_line`.
    fn new(first_line: usize) -> Self {
        LineCounter {
            byte: 0,
            line: first_line,
        }
    }

    /// Line of the first byte at or after `offset` that is not a line terminator (the
    /// start of the record the csv reader says begins at `offset`).
    fn line_of_record(&mut self, bytes: &[u8], offset: usize) -> usize {
        let start = bytes[offset.min(bytes.len())..]
            .iter()
            .position(|&b| b != b'\n' && b != b'\r')
            .map_or(bytes.len(), |i| offset + i);
        let start = start.max(self.byte);
        for i in self.byte..start {
            // `\n`, `\r\n` and a lone `\r` each end one line.
            let ends_line =
                bytes[i] == b'\n' || (bytes[i] == b'\r' && bytes.get(i + 1) != Some(&b'\n'));
            self.line += usize::from(ends_line);
        }
        self.byte = start;
        self.line
    }
}

/// Checks a record just read from `bytes` (field count, line number).
fn checked_record(
    found: csv::Result<bool>,
    bytes: &[u8],
    lines: &mut LineCounter,
    columns: &Columns,
    record: &ByteRecord,
) -> Result<Option<usize>> {
    match found {
        Ok(false) => Ok(None),
        Ok(true) => {
            let offset = record.position().map_or(0, |p| p.byte() as usize);
            let row = lines.line_of_record(bytes, offset);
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
            let offset = e.position().map_or(0, |p| p.byte() as usize);
            let row = lines.line_of_record(bytes, offset);
            Err(csv_error(&columns.path, e, row))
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
        self.real_cell(&record[column], column, row)
    }

    fn real_cell(&self, cell: &[u8], column: usize, row: usize) -> Result<f64> {
        match parse_f64(cell) {
            Some(v) if v.is_finite() => Ok(v),
            Some(_) => Err(self.non_finite(cell, column, row)),
            None => Err(self.invalid_number(cell, column, row, "number")),
        }
    }

    fn int(&self, record: &ByteRecord, column: usize, row: usize) -> Result<i64> {
        self.int_cell(&record[column], column, row)
    }

    fn int_cell(&self, cell: &[u8], column: usize, row: usize) -> Result<i64> {
        // Nearly every integer cell (ids, frames, lanes) is plain digits: one pass, no trim.
        if (1..=18).contains(&cell.len()) {
            let mut value = 0i64;
            let plain = cell.iter().all(|&b| {
                let digit = b.wrapping_sub(b'0');
                value = value * 10 + i64::from(digit);
                digit <= 9
            });
            if plain {
                return Ok(value);
            }
        }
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
        self.int_cell_as(&record[column], column, row, what)
    }

    fn int_cell_as<T: TryFrom<i64>>(
        &self,
        cell: &[u8],
        column: usize,
        row: usize,
        what: &str,
    ) -> Result<T> {
        let v = self.int_cell(cell, column, row)?;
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

fn csv_error(path: &Path, error: csv::Error, row: usize) -> DataError {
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
    /// Positions (ascending) of placeholder rows for rows with a missing value: their `id`
    /// is 0 when the id itself is missing, the other values are meaningless.
    missing: Vec<usize>,
}

/// A chunk's rows up to its first bad cell, and that error.
type ChunkRows = (ParsedRows, Option<DataError>);

/// Below this size a file is parsed on one thread; above, in one chunk per thread.
const PARALLEL_MIN_BYTES: usize = 1 << 20;

fn with_capacity(capacity: usize) -> ParsedRows {
    ParsedRows {
        line: Vec::with_capacity(capacity),
        id: Vec::with_capacity(capacity),
        frame: Vec::with_capacity(capacity),
        motion: Vec::with_capacity(capacity),
        lane_id: Vec::with_capacity(capacity),
        neighbours: Vec::with_capacity(capacity),
        missing: Vec::new(),
    }
}

/// Parses one data row whose cells `cell(column)` returns; with `drop_missing`, a row with a
/// missing value becomes a placeholder listed in `rows.missing`.
fn parse_row<'a>(
    columns: &Columns,
    cols: &TrackColumns,
    row: usize,
    cell: impl Fn(usize) -> &'a [u8] + Copy,
    rows: &mut ParsedRows,
) -> Result<()> {
    match parse_values(columns, cols, row, cell, rows) {
        Err(e) if columns.drop_missing && is_missing_value(&e) => {
            let id = columns
                .int_cell_as(cell(cols.id), cols.id, row, "track id")
                .unwrap_or(0);
            rows.missing.push(rows.id.len());
            rows.line.push(row);
            rows.id.push(id);
            rows.frame.push(0);
            rows.motion.push([0.0; 6]);
            rows.lane_id.push(0);
            rows.neighbours.push([0; 8]);
            Ok(())
        }
        other => other,
    }
}

fn parse_values<'a>(
    columns: &Columns,
    cols: &TrackColumns,
    row: usize,
    cell: impl Fn(usize) -> &'a [u8],
    rows: &mut ParsedRows,
) -> Result<()> {
    let id: u32 = columns.int_cell_as(cell(cols.id), cols.id, row, "track id")?;
    let frame = columns.int_cell(cell(cols.frame), cols.frame, row)?;
    let motion_cols = [
        cols.x,
        cols.y,
        cols.x_velocity,
        cols.y_velocity,
        cols.x_acceleration,
        cols.y_acceleration,
    ];
    let mut motion = [0.0; 6];
    for (slot, &col) in motion.iter_mut().zip(&motion_cols) {
        *slot = columns.real_cell(cell(col), col, row)?;
    }
    let lane_id = columns.int_cell_as(cell(cols.lane_id), cols.lane_id, row, "lane id")?;
    let mut neighbours = [0u32; 8];
    for (slot, &col) in neighbours.iter_mut().zip(&cols.neighbours) {
        *slot = columns.int_cell_as(cell(col), col, row, "track id (0 = none)")?;
    }
    rows.line.push(row);
    rows.id.push(id);
    rows.frame.push(frame);
    rows.motion.push(motion);
    rows.lane_id.push(lane_id);
    rows.neighbours.push(neighbours);
    Ok(())
}

/// Parses records with the csv crate until the end or the first bad cell. The rows before
/// the error are kept so that the caller can report an earlier consistency error first,
/// exactly as a line-by-line reader would.
fn parse_rows(
    mut reader: csv::Reader<&[u8]>,
    bytes: &[u8],
    mut lines: LineCounter,
    columns: &Columns,
    cols: &TrackColumns,
    capacity: usize,
) -> ChunkRows {
    let mut rows = with_capacity(capacity);
    let mut record = ByteRecord::new();
    loop {
        let found = reader.read_byte_record(&mut record);
        let row = match checked_record(found, bytes, &mut lines, columns, &record) {
            Ok(Some(row)) => row,
            Ok(None) => return (rows, None),
            Err(e) => return (rows, Some(e)),
        };
        if let Err(e) = parse_row(columns, cols, row, |c| &record[c], &mut rows) {
            return (rows, Some(e));
        }
    }
}

/// [`parse_plain_chunk`] without the line count.
#[cfg(test)]
fn parse_plain_rows(
    data: &[u8],
    columns: &Columns,
    cols: &TrackColumns,
    first_line: usize,
    capacity: usize,
) -> ChunkRows {
    parse_plain_chunk(data, columns, cols, first_line, capacity).0
}

/// The same as [`parse_rows`] for data with no quote and no lone carriage return, where a
/// record is a line and a field is what lies between commas. Splitting by hand is several
/// times faster than the general CSV state machine. `first_line` is the line number of
/// `data`'s first byte. Also returns the number of lines read (all of them when there is
/// no error).
fn parse_plain_chunk(
    data: &[u8],
    columns: &Columns,
    cols: &TrackColumns,
    first_line: usize,
    capacity: usize,
) -> (ChunkRows, usize) {
    let mut rows = with_capacity(capacity);
    let n_fields = columns.headers.len();
    let mut bounds: Vec<(usize, usize)> = Vec::with_capacity(n_fields + 1);
    let mut row = first_line;
    let mut start = 0;
    while start < data.len() {
        // One pass finds the commas and the end of the line.
        bounds.clear();
        let mut field_start = start;
        let mut end = data.len();
        for (i, &b) in data[start..].iter().enumerate() {
            if b == b',' {
                bounds.push((field_start, start + i));
                field_start = start + i + 1;
            } else if b == b'\n' {
                end = start + i;
                break;
            }
        }
        let line_end = if end > field_start && data[end - 1] == b'\r' {
            end - 1
        } else {
            end
        };
        bounds.push((field_start, line_end));
        let this_row = row;
        row += 1;
        let is_empty = line_end == start;
        start = end + 1;
        // The csv crate skips empty lines too.
        if is_empty {
            continue;
        }
        if bounds.len() != n_fields {
            let error = DataError::TruncatedRow {
                path: columns.path.clone(),
                row: this_row,
                expected: n_fields,
                found: bounds.len(),
                positional: false,
            };
            return ((rows, Some(error)), row - first_line);
        }
        let cell = |c: usize| {
            let (a, b) = bounds[c];
            &data[a..b]
        };
        if let Err(e) = parse_row(columns, cols, this_row, cell, &mut rows) {
            return ((rows, Some(e)), row - first_line);
        }
    }
    ((rows, None), row - first_line)
}

/// Whether a piece of data needs the general CSV parser: it has a quote (a quoted field may
/// hold commas and line breaks) or a carriage return that does not end a line.
fn needs_csv_parser(data: &[u8]) -> bool {
    // `contains` on bytes is a memchr; the pairwise scan only runs for CR files.
    data.contains(&b'"')
        || (data.contains(&b'\r')
            && data
                .iter()
                .enumerate()
                .any(|(i, &b)| b == b'\r' && data.get(i + 1) != Some(&b'\n')))
}

/// Parses the whole of `XX_tracks.csv`: the header first, then the data rows, split at
/// line ends into one chunk per thread when the file is large. Each chunk checks on its own
/// thread that it needs no general CSV parsing (no quote, no lone carriage return) and
/// parses with line numbers relative to its start, so that nothing scans the whole file
/// on one thread; the numbers are made absolute afterwards from the chunks' line counts.
/// A file that needs the general parser anywhere is parsed in one piece by the csv crate.
fn parse_tracks_file(
    path: &Path,
    drop_missing: bool,
) -> Result<(Columns, TrackColumns, Vec<ChunkRows>)> {
    let bytes = read_file(path)?;
    let builder = || {
        let mut b = ReaderBuilder::new();
        b.flexible(true);
        b
    };
    let header_end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .map_or(bytes.len(), |i| i + 1);
    // A quoted header may span lines: then the csv crate reads the whole file.
    let quoted_header = bytes[..header_end].contains(&b'"');
    let mut header_reader = builder().has_headers(true).from_reader(if quoted_header {
        &bytes[..]
    } else {
        &bytes[..header_end]
    });
    let headers = header_reader
        .byte_headers()
        .map_err(|e| csv_error(path, e, 1))?
        .clone();
    if empty_header(&headers) {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    crate::cells::check_unique_header(path, &headers)?;
    let columns = Columns {
        path: path.to_path_buf(),
        headers,
        drop_missing,
    };
    let cols = TrackColumns::find(&columns)?;
    // A highD row is about 110 bytes; reserving from that avoids most regrowth.
    let estimate = |n: usize| n / 96 + 16;
    if quoted_header {
        let parsed = parse_rows(
            header_reader,
            &bytes,
            LineCounter::new(1),
            &columns,
            &cols,
            estimate(bytes.len()),
        );
        return Ok((columns, cols, vec![parsed]));
    }
    let data = &bytes[header_end..];
    let n_chunks = if data.len() < PARALLEL_MIN_BYTES {
        1
    } else {
        rayon::current_num_threads().clamp(1, 64)
    };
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
    let chunks: Vec<&[u8]> = bounds.windows(2).map(|w| &data[w[0]..w[1]]).collect();
    let parsed: Vec<Option<(ChunkRows, usize)>> = chunks
        .par_iter()
        .map(|&chunk| {
            (!needs_csv_parser(chunk))
                .then(|| parse_plain_chunk(chunk, &columns, &cols, 0, estimate(chunk.len())))
        })
        .collect();
    if parsed.iter().any(Option::is_none) {
        let reader = builder().has_headers(false).from_reader(data);
        let parsed = parse_rows(
            reader,
            data,
            LineCounter::new(2),
            &columns,
            &cols,
            estimate(data.len()),
        );
        return Ok((columns, cols, vec![parsed]));
    }
    // Data starts on line 2, after the header.
    let mut first_line = 2;
    let mut out = Vec::with_capacity(chunks.len());
    for (chunk, parsed) in chunks.iter().zip(parsed.into_iter().flatten()) {
        let ((mut rows, error), lines) = parsed;
        if error.is_some() {
            // Rows after an error are never used; parse this chunk again with true line
            // numbers so that the error (and the rows before it) name the right lines.
            let (again, _) =
                parse_plain_chunk(chunk, &columns, &cols, first_line, estimate(chunk.len()));
            out.push(again);
            break;
        }
        for line in &mut rows.line {
            *line += first_line;
        }
        first_line += lines;
        out.push((rows, None));
    }
    Ok((columns, cols, out))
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

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "frame,id,x,y,xVelocity,yVelocity,xAcceleration,yAcceleration,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId";

    /// Lines, frames, motion columns and the error message of one parse.
    type Parsed = (Vec<usize>, Vec<i64>, Vec<[f64; 6]>, Option<String>);

    /// Both data-row parsers on the same bytes (everything after the header line).
    fn both(data: &str) -> [Parsed; 2] {
        let columns = Columns {
            path: PathBuf::from("t.csv"),
            headers: ByteRecord::from(HEADER.split(',').collect::<Vec<_>>()),
            drop_missing: false,
        };
        let cols = TrackColumns::find(&columns).unwrap();
        let reader = ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(data.as_bytes());
        let general = parse_rows(
            reader,
            data.as_bytes(),
            LineCounter::new(2),
            &columns,
            &cols,
            4,
        );
        let plain = parse_plain_rows(data.as_bytes(), &columns, &cols, 2, 4);
        [general, plain].map(|(rows, error)| {
            (
                rows.line,
                rows.frame,
                rows.motion,
                error.map(|e| e.to_string()),
            )
        })
    }

    #[test]
    fn hand_split_rows_match_the_csv_crate() {
        let row = |frame: i64| format!("{frame}, 3,1.5,2.5 ,30,0,0.1,0,0,0,0,0,0,0,0,0,2");
        let cases = [
            format!("{}\n{}\n", row(1), row(2)),
            format!("{}\r\n{}\r\n\r\n1,2\r\n", row(1), row(2)),
            format!("{}\n\n{}", row(1), row(2)),
            format!("\n{}\n\r\n{}\n\n", row(1), row(2)),
            format!("{}\n{}\n1,2,3\n{}\n", row(1), row(2), row(3)),
            format!("{}\n{}\n", row(1), row(2).replace("2.5 ", "x")),
            format!("{}\n{}\n", row(1), row(2).replace("30", "NaN")),
            String::new(),
        ];
        // Delimiters at every offset of the line, for the hand splitter's field bounds.
        let shifted: Vec<String> = (0..9)
            .map(|pad| {
                let x = format!("1.5{}", "0".repeat(pad));
                let line = |frame: i64| format!("{frame},3,{x},2.5,30,0,0.1,0,0,0,0,0,0,0,0,0,2");
                let tail = if pad % 2 == 0 { "\n" } else { "" };
                format!("{}\r\n{}\n1,{x}\n{}{tail}", line(1), line(2), line(3))
            })
            .collect();
        for data in cases.iter().chain(&shifted) {
            let [general, plain] = both(data);
            assert_eq!(general, plain, "{data:?}");
        }
        // Data starts on line 2: a blank line 3 puts the second row on line 4.
        let [general, _] = both(&format!("{}\n\n{}\n", row(1), row(2)));
        assert_eq!(general.0, vec![2, 4]);
        let [general, plain] = both(&format!("{}\r\n{}\r\n", row(1), row(2)));
        assert_eq!(general, plain);
        assert_eq!(plain.0, vec![2, 3]);
    }
}
