//! Parsing `XX_tracks.csv`, the one large highD file: the header, then the data rows split
//! at line ends into one chunk per thread, each parsed by hand (a record is a line, a field
//! what lies between commas) unless it needs the general CSV parser, with true line numbers.

use std::path::Path;

use csv::{ByteRecord, ReaderBuilder};
use rayon::prelude::*;

use crate::cells::table::{
    checked_record, csv_error_at, empty_header, is_missing_value, read_file, Columns, LineCounter,
};
use crate::error::{DataError, Result};
use crate::recording::Neighbour;

/// Column indices of the trajectory quantities in `XX_tracks.csv`.
pub(super) struct TrackColumns {
    pub(super) frame: usize,
    pub(super) id: usize,
    pub(super) x: usize,
    pub(super) y: usize,
    pub(super) x_velocity: usize,
    pub(super) y_velocity: usize,
    pub(super) x_acceleration: usize,
    pub(super) y_acceleration: usize,
    pub(super) lane_id: usize,
    pub(super) neighbours: [usize; 8],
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
pub(super) struct ParsedRows {
    pub(super) line: Vec<usize>,
    pub(super) id: Vec<u32>,
    pub(super) frame: Vec<i64>,
    /// x, y, xVelocity, yVelocity, xAcceleration, yAcceleration.
    pub(super) motion: Vec<[f64; 6]>,
    pub(super) lane_id: Vec<i32>,
    pub(super) neighbours: Vec<[u32; 8]>,
    /// Positions (ascending) of placeholder rows for rows with a missing value: their `id`
    /// is 0 when the id itself is missing, the other values are meaningless.
    pub(super) missing: Vec<usize>,
}

/// A chunk's rows up to its first bad cell, and that error.
pub(super) type ChunkRows = (ParsedRows, Option<DataError>);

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
pub(super) fn parse_tracks_file(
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
        .map_err(|e| csv_error_at(path, e, 1))?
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
    let chunks = crate::cells::line_pieces(data, data.len().div_ceil(n_chunks));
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

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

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
