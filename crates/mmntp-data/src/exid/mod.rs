//! exiD recordings (`XX_tracks.csv`, `XX_tracksMeta.csv`, `XX_recordingMeta.csv`, optional
//! Lanelet2 map) into the highD model, in Frenet coordinates (SPEC section 1.1).
//!
//! Conventions (also in the crate README):
//! - A reference line gives `s` (along) and `d` (left of the line). With a map it is the
//!   concatenated left bounds of a chain of consecutive lanelets (given, or by default the
//!   lanelet with the most track rows extended forwards and backwards through lanelets
//!   whose bounds start where the current ones end, preferring the busier one). Without a
//!   map it is a straight line through the centroid of all centres along the dominant axis
//!   of motion (a documented approximation, fair for straight motorway sections only).
//! - Image axes: `x = s`, `y = y0 - d` (travel along the line is `+x` with its left at `-y`;
//!   `y0` puts the leftmost marking at 0). Without a map `x` is shifted so the rearmost box
//!   starts at 0. Tracks moving towards `+s` are [`DrivingDirection::Lower`], the others
//!   [`DrivingDirection::Upper`].
//! - Lanes per direction: the lanelets its tracks use, each with a lateral extent (with a
//!   map: the median `d` of each bound; without: median `d` of the rows in it ± half the
//!   median `laneWidth`), grouped into one lane when a lanelet's centre lies inside the
//!   current lane's extent. Markings are the lanes' edges (a shared edge is the mean of the
//!   two), as constant-`d` lines; they are approximate where ramps converge. A row's lane
//!   is the lane of its first `laneletId`; a row with no lanelet takes the lane its centre
//!   falls in.
//! - Track ids are `trackId + 1` (exiD starts at 0, which means "none" in the model);
//!   neighbour ids (`-1` = none) are remapped the same way, or recomputed geometrically.
//! - Velocities and accelerations are the file's `x/yVelocity`, `x/yAcceleration` rotated
//!   into the road frame at the row's projection. `width` and `length` are exiD's real
//!   dimensions (across and along the vehicle), as in the model.

mod lanelet2;
pub mod utm;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use lanelet2::{read_lanelet2_map, MapLanelet};

use rayon::prelude::*;

use crate::cells::{Cell, CsvTable};
use crate::error::{DataError, Result};
use crate::geometry::{dominant_axis, median, ReferenceLine};
use crate::neighbours::fill_neighbours;
use crate::recording::{DrivingDirection, Recording, SourceFormat, Track, VehicleClass};

/// Where the neighbour ids come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExidNeighbours {
    /// exiD's own `leadId, rearId, left*/right*` columns, remapped (`-1` -> 0, id + 1).
    #[default]
    FromFile,
    /// Recomputed from the converted positions and lanes, as for NGSIM.
    Geometric,
}

#[derive(Debug, Clone)]
pub struct ExidOptions {
    /// The location's Lanelet2 map (`maps/lanelet2/<location>.osm`). Without one the
    /// straight principal-axis approximation is used.
    pub map: Option<PathBuf>,
    /// Lanelet ids, in driving order, whose left bounds form the reference line. Default:
    /// chosen from the tracks (see the module docs). Needs `map`.
    pub reference_lanelets: Option<Vec<i64>>,
    pub neighbours: ExidNeighbours,
    /// UTM zone of the map projection (exiD: 32).
    pub utm_zone: u8,
}

impl Default for ExidOptions {
    fn default() -> Self {
        ExidOptions {
            map: None,
            reference_lanelets: None,
            neighbours: ExidNeighbours::FromFile,
            utm_zone: 32,
        }
    }
}

/// How `s` and `d` were obtained.
#[derive(Debug, Clone, PartialEq)]
pub enum ExidReference {
    /// The left bounds of these map lanelets, in order.
    MapLanelets(Vec<i64>),
    /// A straight line through `origin` with unit direction `direction` (local frame).
    PrincipalAxis {
        origin: (f64, f64),
        direction: (f64, f64),
    },
}

/// A converted exiD recording.
#[derive(Debug, Clone)]
pub struct ExidReading {
    pub recording: Recording,
    /// exiD `trackId` of each track (the model id is `trackId + 1`).
    pub track_ids: Vec<i64>,
    pub reference: ExidReference,
    /// Lanelet ids of each lane, top of the image first, per carriageway.
    pub upper_lanes: Vec<Vec<i64>>,
    pub lower_lanes: Vec<Vec<i64>>,
}

/// Reads recording `id` (`"01"`, ...) from an exiD `data` folder.
pub fn read_exid(
    data_dir: impl AsRef<Path>,
    id: &str,
    options: &ExidOptions,
) -> Result<ExidReading> {
    let dir = data_dir.as_ref();
    read_exid_files(
        &dir.join(format!("{id}_tracks.csv")),
        &dir.join(format!("{id}_tracksMeta.csv")),
        &dir.join(format!("{id}_recordingMeta.csv")),
        options,
    )
}

struct RecordingMeta {
    name: String,
    frame_rate: f64,
    utm_origin: (f64, f64),
}

struct TrackMeta {
    width: f64,
    length: f64,
    class: VehicleClass,
}

struct Row {
    track: i64,
    frame: i64,
    centre: (f64, f64),
    velocity: (f64, f64),
    acceleration: (f64, f64),
    lanelet: Option<i64>,
    lane_width: Option<f64>,
    neighbours: [i64; 8],
    line: usize,
}

/// Reads the three files of one recording.
pub fn read_exid_files(
    tracks: &Path,
    tracks_meta: &Path,
    recording_meta: &Path,
    options: &ExidOptions,
) -> Result<ExidReading> {
    let meta = read_recording_meta(recording_meta)?;
    let track_meta = read_tracks_meta(tracks_meta)?;
    let mut rows = read_tracks(tracks, &track_meta, options.neighbours)?;
    rows.sort_by_key(|r| (r.track, r.frame));
    for w in rows.windows(2) {
        if w[0].track == w[1].track && w[0].frame == w[1].frame {
            return Err(DataError::DuplicateFrame {
                path: tracks.to_path_buf(),
                row: w[1].line.max(w[0].line),
                column: "trackId".to_string(),
                vehicle: w[0].track,
                frame: w[0].frame,
                first_row: w[1].line.min(w[0].line),
            });
        }
        if w[0].track == w[1].track && w[1].frame != w[0].frame + 1 {
            // The same variant as highD's for the same fault (an id beyond u32 cannot be
            // named by it).
            return Err(match u32::try_from(w[0].track) {
                Ok(id) => DataError::FrameGap {
                    path: tracks.to_path_buf(),
                    row: w[1].line,
                    column: "frame".to_string(),
                    id,
                    frame: w[1].frame,
                    previous: w[0].frame,
                },
                Err(_) => DataError::InvalidValue {
                    path: tracks.to_path_buf(),
                    row: w[1].line,
                    column: "frame".to_string(),
                    message: format!(
                        "track {} jumps from frame {} to {}",
                        w[0].track, w[0].frame, w[1].frame
                    ),
                },
            });
        }
    }

    let map = match &options.map {
        Some(p) => Some(read_lanelet2_map(p, meta.utm_origin, options.utm_zone)?),
        None => None,
    };
    let (line, reference) = reference_line(tracks, &rows, map.as_deref(), options)?;

    // Road coordinates of every row; the projection scans every segment of the reference
    // line, so rows go in parallel.
    let projected: Vec<(f64, f64, RoadVector)> = rows
        .par_iter()
        .map(|r| {
            let (si, di, (tx, ty)) = line.frenet_with_tangent(r.centre);
            let rotate = |(vx, vy): (f64, f64)| (vx * tx + vy * ty, -vx * ty + vy * tx);
            (si, di, (rotate(r.velocity), rotate(r.acceleration)))
        })
        .collect();
    let s: Vec<f64> = projected.iter().map(|p| p.0).collect();
    let d: Vec<f64> = projected.iter().map(|p| p.1).collect();
    let along: Vec<RoadVector> = projected.into_iter().map(|p| p.2).collect();

    // Track ranges and directions.
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    while start < rows.len() {
        let mut end = start + 1;
        while end < rows.len() && rows[end].track == rows[start].track {
            end += 1;
        }
        ranges.push((start, end));
        start = end;
    }
    let directions: Vec<DrivingDirection> = ranges
        .iter()
        .map(|&(a, b)| {
            let moved = s[b - 1] - s[a];
            let speed_sum: f64 = along[a..b].iter().map(|v| v.0 .0).sum();
            if moved < 0.0 || (moved == 0.0 && speed_sum < 0.0) {
                DrivingDirection::Upper
            } else {
                DrivingDirection::Lower
            }
        })
        .collect();
    let mut row_direction = vec![DrivingDirection::Lower; rows.len()];
    for (&(a, b), &dir) in ranges.iter().zip(&directions) {
        row_direction[a..b].fill(dir);
    }

    // Lanes and markings per direction, as d values (descending).
    let lanes_of = |dir: DrivingDirection| -> Vec<LaneExtent> {
        let mut per_lanelet: HashMap<i64, (Vec<f64>, Vec<f64>)> = HashMap::new();
        for (i, r) in rows.iter().enumerate() {
            if row_direction[i] == dir {
                if let Some(l) = r.lanelet {
                    let entry = per_lanelet.entry(l).or_default();
                    entry.0.push(d[i]);
                    if let Some(w) = r.lane_width {
                        entry.1.push(w);
                    }
                }
            }
        }
        let mut extents: Vec<LaneletExtent> = per_lanelet
            .into_iter()
            .map(|(id, (mut ds, mut widths))| {
                let from_map = map
                    .as_ref()
                    .and_then(|m| m.iter().find(|l| l.id == id))
                    .map(|l| {
                        let mut a: Vec<f64> = l.left.iter().map(|&p| line.frenet(p).1).collect();
                        let mut b: Vec<f64> = l.right.iter().map(|&p| line.frenet(p).1).collect();
                        let (a, b) = (median(&mut a), median(&mut b));
                        (a.max(b), a.min(b))
                    });
                let (high, low) = from_map.unwrap_or_else(|| {
                    let centre = median(&mut ds);
                    let width = if widths.is_empty() {
                        DEFAULT_LANE_WIDTH
                    } else {
                        median(&mut widths)
                    };
                    (centre + width / 2.0, centre - width / 2.0)
                });
                LaneletExtent { id, high, low }
            })
            .collect();
        extents.sort_by(|a, b| {
            (b.high + b.low)
                .total_cmp(&(a.high + a.low))
                .then(a.id.cmp(&b.id))
        });
        let mut lanes: Vec<LaneExtent> = Vec::new();
        for e in extents {
            let centre = (e.high + e.low) / 2.0;
            match lanes.last_mut() {
                Some(lane) if centre <= lane.high && centre >= lane.low => lane.members.push(e),
                _ => lanes.push(LaneExtent {
                    high: e.high,
                    low: e.low,
                    members: vec![e],
                }),
            }
        }
        for lane in &mut lanes {
            let mut highs: Vec<f64> = lane.members.iter().map(|m| m.high).collect();
            let mut lows: Vec<f64> = lane.members.iter().map(|m| m.low).collect();
            lane.high = median(&mut highs);
            lane.low = median(&mut lows);
        }
        lanes
    };
    let upper = lanes_of(DrivingDirection::Upper);
    let lower = lanes_of(DrivingDirection::Lower);
    let marking_d = |lanes: &[LaneExtent]| -> Vec<f64> {
        if lanes.is_empty() {
            return Vec::new();
        }
        let mut out = vec![lanes[0].high];
        for w in lanes.windows(2) {
            out.push((w[0].low + w[1].high) / 2.0);
        }
        out.push(lanes[lanes.len() - 1].low);
        out
    };
    let (upper_d, lower_d) = (marking_d(&upper), marking_d(&lower));
    let y0 = upper_d
        .iter()
        .chain(&lower_d)
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let to_y = |ds: &[f64]| -> Vec<f64> { ds.iter().map(|v| y0 - v).collect() };
    let upper_lane_markings = to_y(&upper_d);
    let lower_lane_markings = to_y(&lower_d);
    let lower_offset = upper_lane_markings.len() as i32 + 2;
    let lane_index: HashMap<(u8, i64), i32> = upper
        .iter()
        .enumerate()
        .flat_map(|(k, lane)| {
            lane.members
                .iter()
                .map(move |m| ((1u8, m.id), 2 + k as i32))
        })
        .chain(lower.iter().enumerate().flat_map(|(k, lane)| {
            lane.members
                .iter()
                .map(move |m| ((2u8, m.id), lower_offset + k as i32))
        }))
        .collect();

    let x_shift = if map.is_some() {
        0.0
    } else {
        ranges
            .iter()
            .map(|&(a, b)| {
                let half = track_meta[&rows[a].track].length / 2.0;
                s[a..b].iter().fold(f64::INFINITY, |m, &v| m.min(v - half))
            })
            .fold(f64::INFINITY, f64::min)
    };

    let mut out = Vec::with_capacity(ranges.len());
    let mut track_ids = Vec::with_capacity(ranges.len());
    for (&(a, b), &dir) in ranges.iter().zip(&directions) {
        let exid_id = rows[a].track;
        let m = &track_meta[&exid_id];
        let mut t = Track::new(model_id(exid_id), m.length, m.width, m.class, dir);
        let (offset, markings_y) = match dir {
            DrivingDirection::Upper => (2, &upper_lane_markings),
            DrivingDirection::Lower => (lower_offset, &lower_lane_markings),
        };
        for i in a..b {
            let r = &rows[i];
            t.frame.push(r.frame);
            t.x.push(s[i] - x_shift - m.length / 2.0);
            let y_centre = y0 - d[i];
            t.y.push(y_centre - m.width / 2.0);
            let ((v_along, v_left), (a_along, a_left)) = along[i];
            t.x_velocity.push(v_along);
            t.y_velocity.push(-v_left);
            t.x_acceleration.push(a_along);
            t.y_acceleration.push(-a_left);
            let lane = r
                .lanelet
                .and_then(|l| lane_index.get(&(dir.code(), l)).copied())
                .unwrap_or_else(|| offset + lane_from_markings(markings_y, y_centre));
            t.lane_id.push(lane);
            t.neighbours.push(r.neighbours.map(model_neighbour));
        }
        track_ids.push(exid_id);
        out.push(t);
    }
    if options.neighbours == ExidNeighbours::Geometric {
        fill_neighbours(&mut out);
    }
    Ok(ExidReading {
        recording: Recording {
            name: meta.name,
            source: SourceFormat::ExiD,
            frame_rate: meta.frame_rate,
            upper_lane_markings,
            lower_lane_markings,
            lower_road_edges: None,
            tracks: out,
        },
        track_ids,
        reference,
        upper_lanes: upper
            .iter()
            .map(|l| l.members.iter().map(|m| m.id).collect())
            .collect(),
        lower_lanes: lower
            .iter()
            .map(|l| l.members.iter().map(|m| m.id).collect())
            .collect(),
    })
}

const DEFAULT_LANE_WIDTH: f64 = 3.5;

/// ((velocity along, velocity left), (acceleration along, acceleration left)).
type RoadVector = ((f64, f64), (f64, f64));

struct LaneletExtent {
    id: i64,
    /// Lateral extent along `d` (left positive).
    high: f64,
    low: f64,
}

struct LaneExtent {
    members: Vec<LaneletExtent>,
    high: f64,
    low: f64,
}

fn model_id(exid_id: i64) -> u32 {
    (exid_id + 1) as u32
}

fn model_neighbour(exid_id: i64) -> u32 {
    if exid_id < 0 {
        0
    } else {
        model_id(exid_id)
    }
}

/// Lane index (from 0 = between markings 0 and 1) of an image y; -1 above the first
/// marking and `len - 1` below the last, like highD's unusable edge lanes.
fn lane_from_markings(markings: &[f64], y: f64) -> i32 {
    markings.iter().filter(|&&m| m <= y).count() as i32 - 1
}

fn read_recording_meta(path: &Path) -> Result<RecordingMeta> {
    let mut table = CsvTable::open(path)?;
    let cols = [
        table.column("recordingId")?,
        table.column("frameRate")?,
        table.column("xUtmOrigin")?,
        table.column("yUtmOrigin")?,
    ];
    let mut record = csv::ByteRecord::new();
    let Some(row) = table.next_row(&mut record)? else {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    };
    let cell = |column: &'static str| Cell { path, row, column };
    let frame_rate = cell("frameRate").real(&record[cols[1]])?;
    if frame_rate <= 0.0 {
        return Err(DataError::InvalidValue {
            path: path.to_path_buf(),
            row,
            column: "frameRate".into(),
            message: format!("frame rate must be positive, got {frame_rate}"),
        });
    }
    let id = cell("recordingId").integer(&record[cols[0]])?;
    Ok(RecordingMeta {
        name: format!("{id:02}"),
        frame_rate,
        utm_origin: (
            cell("xUtmOrigin").real(&record[cols[2]])?,
            cell("yUtmOrigin").real(&record[cols[3]])?,
        ),
    })
}

fn read_tracks_meta(path: &Path) -> Result<HashMap<i64, TrackMeta>> {
    let mut table = CsvTable::open(path)?;
    let names = ["trackId", "width", "length", "class"];
    let mut cols = [0; 4];
    for (c, n) in cols.iter_mut().zip(names) {
        *c = table.column(n)?;
    }
    let mut out = HashMap::new();
    let mut record = csv::ByteRecord::new();
    while let Some(row) = table.next_row(&mut record)? {
        let cell = |k: usize| Cell {
            path,
            row,
            column: names[k],
        };
        let id = cell(0).integer(&record[cols[0]])?;
        if !(0..i64::from(u32::MAX)).contains(&id) {
            return Err(DataError::InvalidValue {
                path: path.to_path_buf(),
                row,
                column: "trackId".into(),
                message: format!("track id {id} is outside 0..2^32-1"),
            });
        }
        let width = cell(1).positive(&record[cols[1]])?;
        let length = cell(2).positive(&record[cols[2]])?;
        let class = VehicleClass::parse(&String::from_utf8_lossy(&record[cols[3]]));
        if out
            .insert(
                id,
                TrackMeta {
                    width,
                    length,
                    class,
                },
            )
            .is_some()
        {
            return Err(DataError::InvalidValue {
                path: path.to_path_buf(),
                row,
                column: "trackId".into(),
                message: format!("track {id} is listed twice"),
            });
        }
    }
    if out.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

/// exiD neighbour columns in [`Neighbour`] order.
const NEIGHBOUR_COLUMNS: [&str; 8] = [
    "leadId",
    "rearId",
    "leftLeadId",
    "leftAlongsideId",
    "leftRearId",
    "rightLeadId",
    "rightAlongsideId",
    "rightRearId",
];

fn read_tracks(
    path: &Path,
    meta: &HashMap<i64, TrackMeta>,
    neighbours: ExidNeighbours,
) -> Result<Vec<Row>> {
    let mut table = CsvTable::open(path)?;
    let names = [
        "trackId",
        "frame",
        "xCenter",
        "yCenter",
        "xVelocity",
        "yVelocity",
        "xAcceleration",
        "yAcceleration",
        "laneletId",
        "laneWidth",
    ];
    let mut cols = [0; 10];
    for (c, n) in cols.iter_mut().zip(names) {
        *c = table.column(n)?;
    }
    let mut neighbour_cols = [0; 8];
    if neighbours == ExidNeighbours::FromFile {
        for (c, n) in neighbour_cols.iter_mut().zip(NEIGHBOUR_COLUMNS) {
            *c = table.column(n)?;
        }
    }
    let mut rows = Vec::new();
    let mut record = csv::ByteRecord::new();
    while let Some(row) = table.next_row(&mut record)? {
        let cell = |k: usize| Cell {
            path,
            row,
            column: names[k],
        };
        let real = |k: usize| cell(k).real(&record[cols[k]]);
        let track = cell(0).integer(&record[cols[0]])?;
        if !meta.contains_key(&track) {
            return Err(DataError::InvalidValue {
                path: path.to_path_buf(),
                row,
                column: "trackId".into(),
                message: format!("track {track} is not in the tracksMeta file"),
            });
        }
        let lanelet = first_of_list(&record[cols[8]])
            .map(|v| cell(8).integer(v))
            .transpose()?
            .filter(|&l| l >= 0);
        let lane_width = first_of_list(&record[cols[9]])
            .map(|v| cell(9).real(v))
            .transpose()?;
        if let Some(w) = lane_width.filter(|&w| !(w > 0.0 && w < 20.0)) {
            return Err(DataError::InvalidValue {
                path: path.to_path_buf(),
                row,
                column: "laneWidth".into(),
                message: format!("lane width {w} m is not between 0 and 20 m"),
            });
        }
        let mut ids = [-1i64; 8];
        if neighbours == ExidNeighbours::FromFile {
            for (k, slot) in ids.iter_mut().enumerate() {
                let c = Cell {
                    path,
                    row,
                    column: NEIGHBOUR_COLUMNS[k],
                };
                if let Some(v) = first_of_list(&record[neighbour_cols[k]]) {
                    *slot = c.integer(v)?;
                    if *slot >= 0 && !meta.contains_key(slot) {
                        return Err(DataError::InvalidValue {
                            path: path.to_path_buf(),
                            row,
                            column: NEIGHBOUR_COLUMNS[k].into(),
                            message: format!("neighbour {slot} is not in the tracksMeta file"),
                        });
                    }
                }
            }
        }
        rows.push(Row {
            track,
            frame: cell(1).integer(&record[cols[1]])?,
            centre: (real(2)?, real(3)?),
            velocity: (real(4)?, real(5)?),
            acceleration: (real(6)?, real(7)?),
            lanelet,
            lane_width,
            neighbours: ids,
            line: row,
        });
    }
    if rows.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(rows)
}

/// The first entry of a `;`-separated exiD list, `None` when the cell is empty.
fn first_of_list(cell: &[u8]) -> Option<&[u8]> {
    let first = cell
        .split(|&b| b == b';')
        .next()
        .unwrap_or(&[])
        .trim_ascii();
    (!first.is_empty()).then_some(first)
}

fn reference_line(
    tracks: &Path,
    rows: &[Row],
    map: Option<&[MapLanelet]>,
    options: &ExidOptions,
) -> Result<(ReferenceLine, ExidReference)> {
    let Some(map) = map else {
        if options.reference_lanelets.is_some() {
            return Err(DataError::Inconsistent {
                path: tracks.to_path_buf(),
                message: "`reference_lanelets` needs a map".to_string(),
            });
        }
        let centres: Vec<(f64, f64)> = rows.iter().map(|r| r.centre).collect();
        let degenerate = || DataError::Inconsistent {
            path: tracks.to_path_buf(),
            message: "the track centres do not span a direction, so no reference line".to_string(),
        };
        // The dominant axis of motion (uncentred second moment of the velocities, so both
        // carriageways agree on it), far steadier than the spread of the positions.
        let velocities: Vec<(f64, f64)> = rows.iter().map(|r| r.velocity).collect();
        let mut direction = dominant_axis(&velocities).ok_or_else(degenerate)?;
        let forward = rows
            .iter()
            .filter(|r| r.velocity.0 * direction.0 + r.velocity.1 * direction.1 > 0.0)
            .count();
        if 2 * forward < rows.len() {
            direction = (-direction.0, -direction.1);
        }
        let n = centres.len() as f64;
        let origin = centres
            .iter()
            .fold((0.0, 0.0), |acc, c| (acc.0 + c.0 / n, acc.1 + c.1 / n));
        let line = ReferenceLine::new(&[origin, (origin.0 + direction.0, origin.1 + direction.1)])
            .ok_or_else(degenerate)?;
        return Ok((line, ExidReference::PrincipalAxis { origin, direction }));
    };
    let by_id: HashMap<i64, usize> = map.iter().enumerate().map(|(k, l)| (l.id, k)).collect();
    let mut busy: HashMap<i64, usize> = HashMap::new();
    for r in rows {
        if let Some(l) = r.lanelet {
            *busy.entry(l).or_default() += 1;
        }
    }
    let chain: Vec<i64> = match &options.reference_lanelets {
        Some(ids) => {
            if let Some(missing) = ids.iter().find(|id| !by_id.contains_key(id)) {
                return Err(DataError::Inconsistent {
                    path: options.map.clone().unwrap_or_default(),
                    message: format!("reference lanelet {missing} is not in the map"),
                });
            }
            ids.clone()
        }
        None => {
            let start = map
                .iter()
                .filter_map(|l| busy.get(&l.id).map(|&n| (n, l.id)))
                .max_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)))
                .map(|(_, id)| id)
                .ok_or_else(|| DataError::Inconsistent {
                    path: tracks.to_path_buf(),
                    message: "no track row lies on a lanelet of the map".to_string(),
                })?;
            auto_chain(map, &by_id, &busy, start)
        }
    };
    let mut points = Vec::new();
    for id in &chain {
        points.extend_from_slice(&map[by_id[id]].left);
    }
    let line = ReferenceLine::new(&points).ok_or_else(|| DataError::Inconsistent {
        path: options.map.clone().unwrap_or_default(),
        message: "the reference lanelets' left bounds have no length".to_string(),
    })?;
    Ok((line, ExidReference::MapLanelets(chain)))
}

/// Consecutive lanelets: the next one's bounds start within 0.5 m of where the current
/// ones end.
fn auto_chain(
    map: &[MapLanelet],
    by_id: &HashMap<i64, usize>,
    busy: &HashMap<i64, usize>,
    start: i64,
) -> Vec<i64> {
    let near = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1) < 0.5;
    let follows = |prev: &MapLanelet, next: &MapLanelet| {
        near(*prev.left.last().unwrap_or(&prev.left[0]), next.left[0])
            && near(*prev.right.last().unwrap_or(&prev.right[0]), next.right[0])
    };
    let pick = |candidates: Vec<&MapLanelet>| {
        candidates
            .into_iter()
            .max_by(|a, b| {
                let (na, nb) = (busy.get(&a.id).unwrap_or(&0), busy.get(&b.id).unwrap_or(&0));
                na.cmp(nb).then(b.id.cmp(&a.id))
            })
            .map(|l| l.id)
    };
    let mut chain = vec![start];
    let mut seen = vec![start];
    loop {
        let current = &map[by_id[chain.last().unwrap_or(&start)]];
        let next = pick(
            map.iter()
                .filter(|l| !seen.contains(&l.id) && follows(current, l))
                .collect(),
        );
        match next {
            Some(id) => {
                chain.push(id);
                seen.push(id);
            }
            None => break,
        }
    }
    loop {
        let current = &map[by_id[&chain[0]]];
        let previous = pick(
            map.iter()
                .filter(|l| !seen.contains(&l.id) && follows(l, current))
                .collect(),
        );
        match previous {
            Some(id) => {
                chain.insert(0, id);
                seen.push(id);
            }
            None => break,
        }
    }
    chain
}
