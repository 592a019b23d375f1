//! NGSIM vehicle trajectories (US-101, I-80; the arterials parse too) into the highD model.
//!
//! Two layouts (DATA-FORMATS section 1.1): the original 18-column whitespace text files with
//! no header (positional by definition), and the 25-column US DOT portal CSV (header, rows in
//! any order, several locations in one file).
//!
//! Conventions (also in the crate README):
//! - Every vehicle is put on the [`DrivingDirection::Lower`] carriageway, which moves `+x`
//!   with image `y` down. Then "right of travel" is `+y`, the side NGSIM's `Local_X` grows
//!   towards, so `y = Local_X` needs no mirror and a move from NGSIM lane 2 to lane 3 is a
//!   right lane change in the model too.
//! - Feet to metres; the front-centre reference point becomes the upper-left box corner:
//!   `x = Local_Y - length`, `y = Local_X - width / 2`.
//! - Lane ids: NGSIM main lane `k` becomes highD lane id `k + 1` (the upper carriageway is
//!   empty, so the first lower lane is 2). Lanes right of the main lanes (US-101 auxiliary 6,
//!   ramps 7 and 8; I-80 on-ramp 7, shoulder 9) all become the single id just outside the
//!   last marking, as highD's unusable edge lanes do; lanes left of lane 1 (none in the
//!   data) become 1. Those lanes stay drivable: [`Recording::lower_road_edges`] reaches half
//!   a standard lane beyond each one's median lateral centre, so the off-road check counts
//!   a vehicle on a ramp as on the road.
//! - Lane markings are estimated: per main lane the median lateral centre of its rows, then
//!   [`markings_from_centres`]; a main lane with no rows gets its centre from a
//!   least-squares line through the others' (lanes are evenly spaced).
//! - Velocities and accelerations are central differences of the positions (per second);
//!   NGSIM's `v_Vel`/`v_Acc` are not used. Neighbours are recomputed geometrically.
//! - A `Vehicle_ID` seen in two disjoint frame ranges of one file (ids are reused, and a
//!   partial export can cut a track) becomes one track per contiguous range; the first
//!   range keeps the NGSIM id, the others get fresh ids above the period's largest one.
//!   [`NgsimPeriod::vehicle_ids`] maps every track back to its `Vehicle_ID`.
//! - The portal export puts all recording periods of a location in one table, and
//!   `Vehicle_ID`/`Frame_ID` restart in each. `Global_Time - 100 Frame_ID` is constant within
//!   a period, so rows are grouped by it (origins more than 1000 apart = different periods)
//!   and each period becomes its own [`Recording`]; the markings are shared.

use std::collections::HashMap;
use std::path::Path;

use rayon::prelude::*;

use crate::cells::Cell;
use crate::error::{DataError, Result};
use crate::geometry::{central_difference, markings_from_centres, median};
use crate::neighbours::fill_neighbours;
use crate::recording::{DrivingDirection, Recording, SourceFormat, Track, VehicleClass};

/// NGSIM's sampling rate.
pub const NGSIM_FRAME_RATE: f64 = 10.0;
const FOOT: f64 = 0.3048;
/// 12 ft, the US standard freeway lane, for a file with a single main lane.
const DEFAULT_LANE_WIDTH: f64 = 12.0 * FOOT;

/// Column names of the headerless text layout, in file order.
pub const TEXT_COLUMNS: [&str; 18] = [
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
];

#[derive(Debug, Clone, Default)]
pub struct NgsimOptions {
    /// Which location of a portal CSV to keep (`us-101`, `i-80`, `lankershim`,
    /// `peachtree`; case-insensitive). Required when the file holds several. For the text
    /// layout it only names the road (and so its main lanes); when absent the road is
    /// recognised from `Global_X`.
    pub location: Option<String>,
    /// Inclusive range of NGSIM `Lane_ID`s that are main lanes. Default: 1-5 on US-101,
    /// 1-6 on I-80, otherwise the ids present that run contiguously from 1.
    pub main_lanes: Option<(i32, i32)>,
}

/// A converted NGSIM file: one recording per recording period found in it.
#[derive(Debug, Clone)]
pub struct NgsimReading {
    /// The location kept (portal CSV) or recognised (text layout), lower case.
    pub location: Option<String>,
    /// The NGSIM lane range the markings were estimated for.
    pub main_lanes: (i32, i32),
    /// In order of time. A text file holds one period; the portal export holds every period
    /// of a location in one table, with `Vehicle_ID` and `Frame_ID` restarting in each.
    pub periods: Vec<NgsimPeriod>,
}

/// One recording period (US-101 and I-80 have three 15-minute periods each).
#[derive(Debug, Clone)]
pub struct NgsimPeriod {
    pub recording: Recording,
    /// NGSIM `Vehicle_ID` of each track, parallel to `recording.tracks`.
    pub vehicle_ids: Vec<u32>,
    /// The smallest `Global_Time` of the period, as written (ms epoch on the freeways).
    pub start_time_ms: i64,
}

/// Reads either layout: a first line starting with `Vehicle_ID` means the portal CSV.
pub fn read_ngsim(path: impl AsRef<Path>, options: &NgsimOptions) -> Result<NgsimReading> {
    let path = path.as_ref();
    let bytes = crate::cells::read_bytes(path)?;
    let first = bytes.split(|&b| b == b'\n').next().unwrap_or(&[]);
    let trimmed = first.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(first);
    // Some mirrors give the whitespace layout a header line: no comma means text.
    if trimmed.trim_ascii_start().starts_with(b"Vehicle_ID") && first.contains(&b',') {
        portal_from_bytes(path, &bytes, options)
    } else {
        text_from_bytes(path, &bytes, options)
    }
}

/// Reads an original 18-column whitespace-separated trajectory file.
pub fn read_ngsim_text(path: impl AsRef<Path>, options: &NgsimOptions) -> Result<NgsimReading> {
    let path = path.as_ref();
    let bytes = crate::cells::read_bytes(path)?;
    text_from_bytes(path, &bytes, options)
}

/// Reads a US DOT portal CSV (25 named columns, any row order).
pub fn read_ngsim_portal_csv(
    path: impl AsRef<Path>,
    options: &NgsimOptions,
) -> Result<NgsimReading> {
    let path = path.as_ref();
    let bytes = crate::cells::read_bytes(path)?;
    portal_from_bytes(path, &bytes, options)
}

/// The columns a row contributes, still in NGSIM units (feet).
#[derive(Debug, Clone, Copy)]
struct RawRow {
    vehicle: u32,
    frame: i64,
    local_x: f64,
    local_y: f64,
    length: f64,
    width: f64,
    class: i64,
    lane: i32,
    /// `Global_Time - 100 Frame_ID`: constant within one recording period.
    origin: i64,
    line: u32,
}

/// Indices into [`TEXT_COLUMNS`] of what the reader uses.
mod text_col {
    pub const VEHICLE: usize = 0;
    pub const FRAME: usize = 1;
    pub const LOCAL_X: usize = 4;
    pub const LOCAL_Y: usize = 5;
    pub const GLOBAL_TIME: usize = 3;
    pub const GLOBAL_X: usize = 6;
    pub const LENGTH: usize = 8;
    pub const WIDTH: usize = 9;
    pub const CLASS: usize = 10;
    pub const LANE: usize = 13;
}

/// Splits `bytes` into pieces ending at line ends (about `CHUNK_BYTES` each) and gives each
/// the 1-based number of its first line, so pieces can be parsed in parallel.
fn line_chunks(bytes: &[u8], first_line: usize) -> Vec<(&[u8], usize)> {
    let pieces = crate::cells::line_pieces(bytes, CHUNK_BYTES);
    let newlines: Vec<usize> = pieces
        .par_iter()
        .map(|p| p.iter().filter(|&&b| b == b'\n').count())
        .collect();
    let mut line = first_line;
    pieces
        .into_iter()
        .zip(newlines)
        .map(|(p, n)| {
            let start = line;
            line += n;
            (p, start)
        })
        .collect()
}

const CHUNK_BYTES: usize = 1 << 22;

/// Concatenates per-chunk results in file order; the first error in file order wins.
fn concat_chunks<T>(parts: Vec<Result<Vec<T>>>) -> Result<Vec<T>> {
    let total = parts.iter().map(|p| p.as_ref().map_or(0, Vec::len)).sum();
    let mut out = Vec::with_capacity(total);
    for part in parts {
        out.extend(part?);
    }
    Ok(out)
}

fn text_from_bytes(path: &Path, bytes: &[u8], options: &NgsimOptions) -> Result<NgsimReading> {
    // An optional header line (`Vehicle_ID Frame_ID ...`, as some mirrors write) is
    // skipped; the columns stay positional.
    let raw_first = bytes.split(|&b| b == b'\n').next().unwrap_or(&[]);
    let first = raw_first.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(raw_first);
    let (body, first_line) = if first.trim_ascii_start().starts_with(b"Vehicle_ID") {
        (&bytes[(raw_first.len() + 1).min(bytes.len())..], 2)
    } else {
        (bytes, 1)
    };
    let parts: Vec<Result<Vec<RawRow>>> = line_chunks(body, first_line)
        .into_par_iter()
        .map(|(chunk, first_line)| text_chunk(path, chunk, first_line))
        .collect();
    let rows = concat_chunks(parts)?;
    let Some(first) = rows.first() else {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    };
    let global_x = first_global_x(path, bytes, first.line as usize)?;
    let location = options
        .location
        .as_ref()
        .map(|l| l.to_ascii_lowercase())
        .or_else(|| road_from_global_x(global_x).map(str::to_string));
    build(
        path,
        rows,
        location,
        options,
        TEXT_COLUMNS[text_col::VEHICLE],
    )
}

/// Splits a text-layout line into its 18 cells, or says how many it has.
fn text_cells(line: &[u8]) -> std::result::Result<[&[u8]; 18], usize> {
    let mut fields: [&[u8]; 18] = [&[]; 18];
    let mut found = 0;
    for field in line
        .split(|b| b.is_ascii_whitespace())
        .filter(|f| !f.is_empty())
    {
        if found < 18 {
            fields[found] = field;
        }
        found += 1;
    }
    if found == 18 {
        Ok(fields)
    } else {
        Err(found)
    }
}

/// `Global_X` of the first data row (it names the road).
fn first_global_x(path: &Path, bytes: &[u8], row: usize) -> Result<f64> {
    let line = bytes.split(|&b| b == b'\n').nth(row - 1).unwrap_or(&[]);
    let fields = text_cells(line).unwrap_or([&[]; 18]);
    Cell {
        path,
        row,
        column: TEXT_COLUMNS[text_col::GLOBAL_X],
    }
    .real(fields[text_col::GLOBAL_X])
}

fn text_chunk(path: &Path, chunk: &[u8], first_line: usize) -> Result<Vec<RawRow>> {
    let mut rows = Vec::with_capacity(chunk.len() / 120);
    for (index, line) in chunk.split(|&b| b == b'\n').enumerate() {
        let row = first_line + index;
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.trim_ascii().is_empty() {
            continue;
        }
        let fields = text_cells(line).map_err(|found| DataError::TruncatedRow {
            path: path.to_path_buf(),
            row,
            expected: 18,
            found,
            positional: true,
        })?;
        let cell = |column: usize| Cell {
            path,
            row,
            column: TEXT_COLUMNS[column],
        };
        use text_col::*;
        let frame = cell(FRAME).integer(fields[FRAME])?;
        rows.push(RawRow {
            vehicle: cell(VEHICLE).vehicle_id(fields[VEHICLE])?,
            frame,
            origin: period_origin(cell(GLOBAL_TIME).integer(fields[GLOBAL_TIME])?, frame),
            local_x: cell(LOCAL_X).real(fields[LOCAL_X])?,
            local_y: cell(LOCAL_Y).real(fields[LOCAL_Y])?,
            length: cell(LENGTH).positive(fields[LENGTH])?,
            width: cell(WIDTH).positive(fields[WIDTH])?,
            class: cell(CLASS).integer(fields[CLASS])?,
            lane: cell(LANE).lane(fields[LANE])?,
            line: row as u32,
        });
    }
    Ok(rows)
}

/// Recognises the freeway from the state-plane x of the front centre (feet), using the
/// extents of the NGSIM.jl road geometry (DATA-FORMATS section 1.4) with a margin.
fn road_from_global_x(global_x: f64) -> Option<&'static str> {
    if (6_449_000.0..6_455_000.0).contains(&global_x) {
        Some("us-101")
    } else if (6_040_000.0..6_046_000.0).contains(&global_x) {
        Some("i-80")
    } else {
        None
    }
}

fn portal_from_bytes(path: &Path, bytes: &[u8], options: &NgsimOptions) -> Result<NgsimReading> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(bytes);
    let csv_error = |e: csv::Error| DataError::Csv {
        path: path.to_path_buf(),
        row: e.position().map_or(0, |p| p.line() as usize),
        message: e.to_string(),
    };
    let header = reader.byte_headers().map_err(csv_error)?.clone();
    if header.is_empty() || (header.len() == 1 && header[0].is_empty()) {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    crate::cells::check_unique_header(path, &header)?;
    let find = |name: &str| -> Result<usize> {
        header
            .iter()
            .position(|h| {
                let h = h.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(h);
                h.trim_ascii().eq_ignore_ascii_case(name.as_bytes())
            })
            .ok_or_else(|| DataError::MissingColumn {
                path: path.to_path_buf(),
                column: name.to_string(),
            })
    };
    // `v_length` is spelled with a lower-case l in the portal export; names match
    // case-insensitively so both spellings work.
    let names = [
        "Vehicle_ID",
        "Frame_ID",
        "Local_X",
        "Local_Y",
        "v_length",
        "v_Width",
        "v_Class",
        "Lane_ID",
        "Global_Time",
    ];
    let mut columns = [0usize; 9];
    for (slot, name) in columns.iter_mut().zip(names) {
        *slot = find(name)?;
    }
    let location_column = find("Location").ok();
    let needed = columns
        .iter()
        .chain(location_column.iter())
        .max()
        .map_or(0, |m| m + 1);
    let wanted = options
        .location
        .as_ref()
        .map(|l| l.trim().to_ascii_lowercase());
    let layout = PortalLayout {
        path,
        names,
        columns,
        location_column,
        needed,
        header_len: header.len(),
        wanted: wanted.as_deref(),
    };
    let body_start = reader.position().byte() as usize;
    let body_line = reader.position().line() as usize;
    let body = &bytes[body_start.min(bytes.len())..];
    // NGSIM exports quote nothing; a quoted cell could hide a line break, so such files
    // are read as one piece.
    let chunks = if body.contains(&b'"') {
        vec![(body, body_line)]
    } else {
        line_chunks(body, body_line)
    };
    let parts: Vec<Result<(Vec<RawRow>, Vec<String>)>> = chunks
        .into_par_iter()
        .map(|(chunk, first_line)| layout.chunk(chunk, first_line))
        .collect();
    let mut present: Vec<String> = Vec::new();
    let mut row_parts = Vec::with_capacity(parts.len());
    for part in parts {
        let (rows, seen) = part?;
        for l in seen {
            if !present.contains(&l) {
                present.push(l);
            }
        }
        row_parts.push(Ok(rows));
    }
    let rows = concat_chunks(row_parts)?;
    if present.is_empty() && rows.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    if (wanted.is_none() && present.len() > 1) || (wanted.is_some() && rows.is_empty()) {
        present.sort();
        return Err(DataError::Location {
            path: path.to_path_buf(),
            requested: wanted,
            present,
        });
    }
    let chosen = wanted.or_else(|| present.into_iter().next());
    build(path, rows, chosen, options, names[0])
}

/// What a chunk of a portal CSV needs to know about the file's columns.
struct PortalLayout<'a> {
    path: &'a Path,
    names: [&'static str; 9],
    columns: [usize; 9],
    location_column: Option<usize>,
    needed: usize,
    header_len: usize,
    wanted: Option<&'a str>,
}

impl PortalLayout<'_> {
    /// Rows of the wanted location (all rows when none is wanted) and every location seen.
    fn chunk(&self, chunk: &[u8], first_line: usize) -> Result<(Vec<RawRow>, Vec<String>)> {
        let path = self.path;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(chunk);
        let mut present: Vec<String> = Vec::new();
        let mut rows = Vec::with_capacity(chunk.len() / 150);
        let mut record = csv::ByteRecord::new();
        loop {
            match reader.read_byte_record(&mut record) {
                Ok(true) => {}
                Ok(false) => break,
                Err(e) => {
                    return Err(DataError::Csv {
                        path: path.to_path_buf(),
                        row: first_line + e.position().map_or(1, |p| p.line() as usize) - 1,
                        message: e.to_string(),
                    })
                }
            }
            let row = first_line + record.position().map_or(1, |p| p.line() as usize) - 1;
            if record.len() == 1 && record[0].trim_ascii().is_empty() {
                continue;
            }
            if record.len() < self.needed {
                return Err(DataError::TruncatedRow {
                    path: path.to_path_buf(),
                    row,
                    expected: self.header_len,
                    found: record.len(),
                    positional: false,
                });
            }
            if let Some(lc) = self.location_column {
                let here = record[lc].trim_ascii();
                if !present
                    .iter()
                    .any(|p| p.as_bytes().eq_ignore_ascii_case(here))
                {
                    present.push(String::from_utf8_lossy(here).to_ascii_lowercase());
                }
                if self
                    .wanted
                    .is_some_and(|w| !w.as_bytes().eq_ignore_ascii_case(here))
                {
                    continue;
                }
            }
            let (names, columns) = (&self.names, &self.columns);
            let cell = |k: usize| Cell {
                path,
                row,
                column: names[k],
            };
            let frame = cell(1).integer(&record[columns[1]])?;
            rows.push(RawRow {
                vehicle: cell(0).vehicle_id(&record[columns[0]])?,
                frame,
                origin: period_origin(cell(8).integer(&record[columns[8]])?, frame),
                local_x: cell(2).real(&record[columns[2]])?,
                local_y: cell(3).real(&record[columns[3]])?,
                length: cell(4).positive(&record[columns[4]])?,
                width: cell(5).positive(&record[columns[5]])?,
                class: cell(6).integer(&record[columns[6]])?,
                lane: cell(7).lane(&record[columns[7]])?,
                line: row as u32,
            });
        }
        Ok((rows, present))
    }
}

fn default_main_lanes(location: Option<&str>, rows: &[RawRow]) -> (i32, i32) {
    match location {
        Some("us-101") => (1, 5),
        Some("i-80") => (1, 6),
        _ => {
            let mut seen: Vec<i32> = rows.iter().map(|r| r.lane).collect();
            seen.sort_unstable();
            seen.dedup();
            let mut last = 1;
            while seen.binary_search(&(last + 1)).is_ok() {
                last += 1;
            }
            (1, last)
        }
    }
}

fn build(
    path: &Path,
    mut rows: Vec<RawRow>,
    location: Option<String>,
    options: &NgsimOptions,
    vehicle_column: &str,
) -> Result<NgsimReading> {
    if rows.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let main_lanes = options
        .main_lanes
        .unwrap_or_else(|| default_main_lanes(location.as_deref(), &rows));
    if main_lanes.0 > main_lanes.1 || main_lanes.0 < 0 || main_lanes.1 > 1000 {
        return Err(DataError::Inconsistent {
            path: path.to_path_buf(),
            message: format!("main-lane range {main_lanes:?} is empty or outside 0..=1000"),
        });
    }
    // One road, so one set of markings for all periods.
    let lower_lane_markings = estimate_markings(&rows, main_lanes);
    let lower_road_edges = estimate_road_edges(&rows, main_lanes, &lower_lane_markings);

    // Periods: `Global_Time - 100 Frame_ID` is the period's time origin; distinct origins
    // more than a second apart are different periods.
    // Stable sorts: both layouts are usually sorted already, which makes these linear.
    rows.sort_by_key(|r| r.origin);
    let mut period_bounds = vec![0];
    for i in 1..rows.len() {
        if rows[i].origin.saturating_sub(rows[i - 1].origin) > PERIOD_SEPARATION {
            period_bounds.push(i);
        }
    }
    period_bounds.push(rows.len());
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let several = period_bounds.len() > 2;
    let mut periods = Vec::with_capacity(period_bounds.len() - 1);
    for (k, bounds) in period_bounds.windows(2).enumerate() {
        let name = if several {
            format!("{stem}-{}", k + 1)
        } else {
            stem.clone()
        };
        periods.push(build_period(
            path,
            &mut rows[bounds[0]..bounds[1]],
            name,
            main_lanes,
            &lower_lane_markings,
            lower_road_edges,
            vehicle_column,
        )?);
    }
    Ok(NgsimReading {
        location,
        main_lanes,
        periods,
    })
}

/// `Global_Time - 100 Frame_ID`, saturating so absurd cells cannot overflow.
fn period_origin(global_time: i64, frame: i64) -> i64 {
    global_time.saturating_sub(frame.saturating_mul(100))
}

/// `Global_Time` units (ms) between period origins that make two periods; NGSIM's periods
/// are minutes apart (Peachtree's corrupted 10-digit times: 11.7 s), frames are 100 apart.
const PERIOD_SEPARATION: i64 = 1000;

fn build_period(
    path: &Path,
    rows: &mut [RawRow],
    name: String,
    main_lanes: (i32, i32),
    lower_lane_markings: &[f64],
    lower_road_edges: Option<[f64; 2]>,
    vehicle_column: &str,
) -> Result<NgsimPeriod> {
    rows.sort_by_key(|r| (r.vehicle, r.frame));
    if let Some(w) = rows
        .windows(2)
        .find(|w| w[0].vehicle == w[1].vehicle && w[0].frame == w[1].frame)
    {
        return Err(DataError::DuplicateFrame {
            path: path.to_path_buf(),
            row: w[1].line as usize,
            column: vehicle_column.to_string(),
            vehicle: i64::from(w[0].vehicle),
            frame: w[0].frame,
            first_row: w[0].line as usize,
        });
    }
    let start_time_ms = rows
        .iter()
        .map(|r| r.origin.saturating_add(r.frame.saturating_mul(100)))
        .min()
        .unwrap_or(0);
    let mut next_id = rows.iter().map(|r| r.vehicle).max().unwrap_or(0) + 1;
    let mut tracks = Vec::new();
    let mut vehicle_ids = Vec::new();
    let mut start = 0;
    while start < rows.len() {
        let mut end = start + 1;
        while end < rows.len()
            && rows[end].vehicle == rows[start].vehicle
            && rows[end].frame == rows[end - 1].frame + 1
        {
            end += 1;
        }
        let vehicle = rows[start].vehicle;
        let first_segment = start == 0 || rows[start - 1].vehicle != vehicle;
        let id = if first_segment && vehicle != 0 {
            vehicle
        } else {
            next_id += 1;
            next_id - 1
        };
        tracks.push(make_track(id, &rows[start..end], main_lanes));
        vehicle_ids.push(vehicle);
        start = end;
    }
    fill_neighbours(&mut tracks);
    Ok(NgsimPeriod {
        recording: Recording {
            name,
            source: SourceFormat::Ngsim,
            frame_rate: NGSIM_FRAME_RATE,
            upper_lane_markings: Vec::new(),
            lower_lane_markings: lower_lane_markings.to_vec(),
            lower_road_edges,
            tracks,
        },
        vehicle_ids,
        start_time_ms,
    })
}

/// The drivable road's image-y extent where lanes outside the main ones hold vehicles
/// (US-101's auxiliary lane 6 and ramps 7 and 8, I-80's on-ramp 7): per such lane the median
/// lateral centre of its rows, half a standard lane beyond it; `None` when every row is on a
/// main lane.
fn estimate_road_edges(
    rows: &[RawRow],
    (first, last): (i32, i32),
    markings: &[f64],
) -> Option<[f64; 2]> {
    let mut per_lane: HashMap<i32, Vec<f64>> = HashMap::new();
    for r in rows.iter().filter(|r| !(first..=last).contains(&r.lane)) {
        per_lane.entry(r.lane).or_default().push(r.local_x * FOOT);
    }
    if per_lane.is_empty() {
        return None;
    }
    let (mut top, mut bottom) = (markings[0], markings[markings.len() - 1]);
    for xs in per_lane.values_mut() {
        let centre = median(xs);
        top = top.min(centre - DEFAULT_LANE_WIDTH / 2.0);
        bottom = bottom.max(centre + DEFAULT_LANE_WIDTH / 2.0);
    }
    Some([top, bottom])
}

/// Marking y values (metres, image axes) for the main lanes.
fn estimate_markings(rows: &[RawRow], (first, last): (i32, i32)) -> Vec<f64> {
    let mut per_lane: HashMap<i32, Vec<f64>> = HashMap::new();
    for r in rows {
        if (first..=last).contains(&r.lane) {
            per_lane.entry(r.lane).or_default().push(r.local_x * FOOT);
        }
    }
    let known: Vec<(f64, f64)> = per_lane
        .iter_mut()
        .map(|(&lane, xs)| (f64::from(lane), median(xs)))
        .collect();
    let centre_of = |lane: i32| -> f64 {
        if let Some(&(_, c)) = known.iter().find(|(l, _)| *l == f64::from(lane)) {
            return c;
        }
        // Least-squares line through the known centres; one known lane: standard spacing.
        let n = known.len() as f64;
        let (mean_l, mean_c) = known
            .iter()
            .fold((0.0, 0.0), |(a, b), (l, c)| (a + l / n, b + c / n));
        let var: f64 = known.iter().map(|(l, _)| (l - mean_l).powi(2)).sum();
        let slope = if var > 0.0 {
            known
                .iter()
                .map(|(l, c)| (l - mean_l) * (c - mean_c))
                .sum::<f64>()
                / var
        } else {
            DEFAULT_LANE_WIDTH
        };
        mean_c + slope * (f64::from(lane) - mean_l)
    };
    if known.is_empty() {
        // No vehicle on any main lane: standard 12 ft lanes from the left edge.
        return (0..=(last - first + 1))
            .map(|k| f64::from(k) * DEFAULT_LANE_WIDTH)
            .collect();
    }
    let centres: Vec<f64> = (first..=last).map(centre_of).collect();
    markings_from_centres(&centres, DEFAULT_LANE_WIDTH)
}

fn make_track(id: u32, rows: &[RawRow], (first, last): (i32, i32)) -> Track {
    let mut lengths: Vec<f64> = rows.iter().map(|r| r.length * FOOT).collect();
    let mut widths: Vec<f64> = rows.iter().map(|r| r.width * FOOT).collect();
    let length = median(&mut lengths);
    let width = median(&mut widths);
    let class = match rows[0].class {
        1 => VehicleClass::Motorcycle,
        2 => VehicleClass::Car,
        3 => VehicleClass::Truck,
        _ => VehicleClass::Other,
    };
    let mut track = Track::new(id, length, width, class, DrivingDirection::Lower);
    track.frame = rows.iter().map(|r| r.frame).collect();
    track.x = rows.iter().map(|r| r.local_y * FOOT - length).collect();
    track.y = rows
        .iter()
        .map(|r| r.local_x * FOOT - width / 2.0)
        .collect();
    let dt = 1.0 / NGSIM_FRAME_RATE;
    track.x_velocity = central_difference(&track.x, dt);
    track.y_velocity = central_difference(&track.y, dt);
    track.x_acceleration = central_difference(&track.x_velocity, dt);
    track.y_acceleration = central_difference(&track.y_velocity, dt);
    // Main lane k -> highD id k + 1 (first lower lane is 2 with no upper carriageway).
    let offset = 2 - first;
    track.lane_id = rows
        .iter()
        .map(|r| r.lane.clamp(first - 1, last + 1) + offset)
        .collect();
    track
}
