//! Decimation, the common frame of reference, the eight surrounding vehicles and the 18 input
//! features (SPEC section 1.2, items 1-4).
//!
//! # The common frame
//!
//! highD image axes have `x` to the right and `y` down. Direction 1 ([`DrivingDirection::Upper`])
//! drives towards `-x`; with `y` down, a driver heading towards `-x` has `+y` on the left (the
//! median side: highD is right-hand traffic, the upper carriageway's fast lane is its lowest
//! one). So in direction 1's frame
//!
//! ```text
//! longitudinal = -x_centre        lateral = +y_centre        (direction 1, Upper)
//! ```
//!
//! Direction 2 ([`DrivingDirection::Lower`]) is first rotated by 180 degrees (`x -> -x`,
//! `y -> -y`), which turns its `+x` travel into `-x` travel, then the same formula applies:
//!
//! ```text
//! longitudinal = +x_centre        lateral = -y_centre        (direction 2, Lower)
//! ```
//!
//! With `s = +1` for Upper and `-1` for Lower: `long = -s x`, `lat = s y`, and the same for
//! velocities and accelerations. The inverse is `x = -s long`, `y = s lat`
//! ([`to_image`]). A left lane change is a move towards `+lat` in both directions: lane id
//! 2 -> 3 in direction 1 (`y` grows), lane id 6 -> 5 in direction 2 (`y` shrinks).
//!
//! Lanes are then counted from the right (`0` = rightmost lane) and lane markings are stored
//! as ascending lateral values, so lane `r` lies between markings `r` (right) and `r + 1`
//! (left) whatever the direction.

use std::collections::HashMap;

/// Track index by id: a dense table when ids are small (highD, the simulator: 1..=n), a hash
/// map otherwise (NGSIM-style sparse ids). The pipeline looks ids up millions of times.
#[derive(Debug)]
enum TrackIds {
    Dense(Vec<u32>),
    Sparse(HashMap<u32, usize>),
}

impl TrackIds {
    const NONE: u32 = u32::MAX;

    fn for_tracks(tracks: &[Track]) -> Self {
        let max = tracks.iter().map(|t| t.id as usize).max().unwrap_or(0);
        if max <= 8 * tracks.len() + 4096 {
            TrackIds::Dense(vec![Self::NONE; max + 1])
        } else {
            TrackIds::Sparse(HashMap::with_capacity(tracks.len()))
        }
    }

    /// False when `id` was already there.
    fn insert(&mut self, id: u32, index: usize) -> bool {
        match self {
            TrackIds::Dense(table) => {
                let slot = &mut table[id as usize];
                let fresh = *slot == Self::NONE;
                *slot = index as u32;
                fresh
            }
            TrackIds::Sparse(map) => map.insert(id, index).is_none(),
        }
    }

    fn get(&self, id: u32) -> Option<usize> {
        match self {
            TrackIds::Dense(table) => match table.get(id as usize) {
                Some(&i) if i != Self::NONE => Some(i as usize),
                _ => None,
            },
            TrackIds::Sparse(map) => map.get(&id).copied(),
        }
    }
}

use crate::error::DataError;
use crate::recording::{DrivingDirection, Neighbour, Recording, Track};

/// Number of input features per step.
pub const FEATURES: usize = 18;
/// Number of surrounding-vehicle slots.
pub const SV_SLOTS: usize = 8;

/// Names of the 18 input features, in the SPEC's order.
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "left_lane_exists",
    "right_lane_exists",
    "lane_width",
    "long_dist_pv",
    "long_dist_rpv",
    "long_dist_fv",
    "lat_dist_left_marking",
    "lat_dist_rv",
    "lat_dist_rfv",
    "rel_long_vel_pv",
    "rel_long_vel_fv",
    "rel_lat_vel_pv",
    "rel_lat_vel_rpv",
    "rel_lat_vel_rv",
    "rel_lat_vel_lv",
    "long_acc_tv",
    "rel_long_acc_rpv",
    "lat_acc_tv",
];

/// Default longitudinal distance (m) when a preceding/following SV is absent.
pub const ABSENT_LONG_DISTANCE: f64 = 400.0;
/// Default lateral distance when a side SV is absent, in lane widths.
pub const ABSENT_LAT_DISTANCE_LANES: f64 = 3.0;

/// The eight SV slots, in the SPEC's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SvSlot {
    Pv = 0,
    Fv = 1,
    Rv = 2,
    Rpv = 3,
    Rfv = 4,
    Lv = 5,
    Lpv = 6,
    Lfv = 7,
}

impl SvSlot {
    pub const ALL: [SvSlot; SV_SLOTS] = [
        SvSlot::Pv,
        SvSlot::Fv,
        SvSlot::Rv,
        SvSlot::Rpv,
        SvSlot::Rfv,
        SvSlot::Lv,
        SvSlot::Lpv,
        SvSlot::Lfv,
    ];
}

/// `+1` for direction 1, `-1` for direction 2: the sign in `long = -s x`, `lat = s y`.
pub fn direction_sign(direction: DrivingDirection) -> f64 {
    match direction {
        DrivingDirection::Upper => 1.0,
        DrivingDirection::Lower => -1.0,
    }
}

/// Image `(x, y)` to common-frame `(lat, long)`.
pub fn to_common(direction: DrivingDirection, x: f64, y: f64) -> (f64, f64) {
    let s = direction_sign(direction);
    (s * y, -s * x)
}

/// Common-frame `(lat, long)` back to image `(x, y)`; the exact inverse of [`to_common`].
/// Also maps displacements, since the map is linear.
pub fn to_image(direction: DrivingDirection, lat: f64, long: f64) -> (f64, f64) {
    let s = direction_sign(direction);
    (-s * long, s * lat)
}

/// How many recorded frames make one step, or an error when the frame rate is not a whole
/// multiple of the step rate.
pub fn decimation_factor(recording: &Recording, step_rate: f64) -> Result<i64, DataError> {
    let ratio = recording.frame_rate / step_rate;
    let factor = ratio.round();
    if !ratio.is_finite() || factor < 1.0 || (ratio - factor).abs() > 1e-9 {
        return Err(DataError::FrameRate {
            recording: recording.name.clone(),
            frame_rate: recording.frame_rate,
            step_rate,
        });
    }
    Ok(factor as i64)
}

/// One carriageway's lane markings in the common frame: ascending lateral values, so lane
/// `r` (counted from the right) lies between `markings[r]` and `markings[r + 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Carriageway {
    pub markings: Vec<f64>,
    /// The drivable road's lateral extent `(right, left)`: the outermost markings, or wider
    /// where the recording says so ([`Recording::road_edges`]).
    pub edges: (f64, f64),
}

impl Carriageway {
    /// From a recording's top-to-bottom image markings for `direction`.
    pub fn new(recording: &Recording, direction: DrivingDirection) -> Result<Self, DataError> {
        let image = recording.markings(direction);
        if image.len() < 2 || image.iter().any(|y| !y.is_finite()) {
            return Err(DataError::LaneMarkings {
                recording: recording.name.clone(),
                direction: match direction {
                    DrivingDirection::Upper => "upper",
                    DrivingDirection::Lower => "lower",
                },
                markings: image.len(),
            });
        }
        let s = direction_sign(direction);
        let mut markings: Vec<f64> = image.iter().map(|y| s * y).collect();
        markings.sort_by(f64::total_cmp);
        let [top, bottom] = recording
            .road_edges(direction)
            .filter(|e| e.iter().all(|y| y.is_finite()))
            .unwrap_or([image[0], image[image.len() - 1]]);
        let (a, b) = (s * top, s * bottom);
        Ok(Carriageway {
            markings,
            edges: (a.min(b), a.max(b)),
        })
    }

    pub fn lanes(&self) -> usize {
        self.markings.len() - 1
    }

    /// Lane (from the right) of a highD lane id, falling back to the lateral position when
    /// the id lies outside the markings (a vehicle on the shoulder or a reader's id quirk).
    pub fn lane_of(
        &self,
        recording: &Recording,
        direction: DrivingDirection,
        lane_id: i32,
        lat: f64,
    ) -> usize {
        match recording.lane_index(direction, lane_id) {
            Some(from_top) if from_top < self.lanes() => match direction {
                DrivingDirection::Upper => from_top,
                DrivingDirection::Lower => self.lanes() - 1 - from_top,
            },
            _ => self.lane_at(lat),
        }
    }

    /// The lane containing lateral position `lat`, clamped to the outermost lanes.
    pub fn lane_at(&self, lat: f64) -> usize {
        let above = self.markings[1..self.lanes()]
            .iter()
            .filter(|&&m| lat >= m)
            .count();
        above.min(self.lanes() - 1)
    }

    pub fn lane_width(&self, lane: usize) -> f64 {
        self.markings[lane + 1] - self.markings[lane]
    }

    pub fn left_marking(&self, lane: usize) -> f64 {
        self.markings[lane + 1]
    }

    /// Lateral positions of the drivable road's edges, `(right, left)`: the outermost
    /// markings unless the recording's road reaches beyond them ([`Carriageway::edges`]).
    pub fn bounds(&self) -> (f64, f64) {
        self.edges
    }
}

/// A track resampled to steps and expressed in the common frame. Positions are box centres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackSteps {
    /// Row in the [`Track`] of each step.
    pub row: Vec<usize>,
    pub frame: Vec<i64>,
    pub lat: Vec<f64>,
    pub long: Vec<f64>,
    pub lat_velocity: Vec<f64>,
    pub long_velocity: Vec<f64>,
    pub lat_acceleration: Vec<f64>,
    pub long_acceleration: Vec<f64>,
    /// Lane counted from the right, `0` = rightmost.
    pub lane: Vec<usize>,
}

impl TrackSteps {
    pub fn len(&self) -> usize {
        self.row.len()
    }

    pub fn is_empty(&self) -> bool {
        self.row.is_empty()
    }
}

/// A recording with what the pipeline looks up again and again: tracks by id and both
/// carriageways in the common frame.
#[derive(Debug)]
pub struct RecordingIndex<'a> {
    pub recording: &'a Recording,
    by_id: TrackIds,
    upper: Option<Carriageway>,
    lower: Option<Carriageway>,
    pub decimation: i64,
}

impl<'a> RecordingIndex<'a> {
    /// Checks what the pipeline relies on: a usable frame rate, unique non-zero track ids,
    /// consecutive frames, finite values, and lane markings for every direction in use.
    pub fn new(recording: &'a Recording, step_rate: f64) -> Result<Self, DataError> {
        let decimation = decimation_factor(recording, step_rate)?;
        let mut by_id = TrackIds::for_tracks(&recording.tracks);
        let mut needs = [false, false];
        for (i, track) in recording.tracks.iter().enumerate() {
            validate_track(recording, track)?;
            if track.id == 0 || !by_id.insert(track.id, i) {
                return Err(invalid(recording, track, "track id is 0 or not unique"));
            }
            needs[usize::from(track.direction == DrivingDirection::Lower)] = true;
        }
        let carriageway = |needed: bool, direction| {
            needed
                .then(|| Carriageway::new(recording, direction))
                .transpose()
        };
        Ok(RecordingIndex {
            recording,
            by_id,
            upper: carriageway(needs[0], DrivingDirection::Upper)?,
            lower: carriageway(needs[1], DrivingDirection::Lower)?,
            decimation,
        })
    }

    /// A direction's carriageway in the common frame; `None` when no track uses it (its
    /// markings were not required then).
    pub fn carriageway(&self, direction: DrivingDirection) -> Option<&Carriageway> {
        match direction {
            DrivingDirection::Upper => self.upper.as_ref(),
            DrivingDirection::Lower => self.lower.as_ref(),
        }
    }

    /// The carriageway of a direction some track of this recording uses.
    pub(crate) fn carriageway_in_use(&self, direction: DrivingDirection) -> &Carriageway {
        // `new` builds the carriageway of every direction a track uses.
        self.carriageway(direction)
            .expect("carriageway of a direction in use")
    }

    /// The track with `id` (`None` for 0 and unknown ids).
    pub fn track(&self, id: u32) -> Option<&'a Track> {
        if id == 0 {
            return None;
        }
        Some(&self.recording.tracks[self.by_id.get(id)?])
    }

    /// The track with `id` and its row at `frame`, when it covers that frame.
    pub fn locate(&self, id: u32, frame: i64) -> Option<(&'a Track, usize)> {
        let track = self.track(id)?;
        Some((track, track.row_of(frame)?))
    }

    /// Common-frame centre `(lat, long)` of `track` at `row`, in `direction`'s frame.
    fn centre(track: &Track, row: usize, direction: DrivingDirection) -> (f64, f64) {
        let (x, y) = track.centre(row);
        to_common(direction, x, y)
    }

    /// The track's steps (frames with `frame % decimation == 0`) in the common frame.
    pub fn steps(&self, track: &Track) -> TrackSteps {
        let direction = track.direction;
        let s = direction_sign(direction);
        let carriageway = self.carriageway_in_use(direction);
        let mut steps = TrackSteps::default();
        for (row, &frame) in track.frame.iter().enumerate() {
            if frame.rem_euclid(self.decimation) != 0 {
                continue;
            }
            let (lat, long) = Self::centre(track, row, direction);
            steps.row.push(row);
            steps.frame.push(frame);
            steps.lat.push(lat);
            steps.long.push(long);
            steps.lat_velocity.push(s * track.y_velocity[row]);
            steps.long_velocity.push(-s * track.x_velocity[row]);
            steps.lat_acceleration.push(s * track.y_acceleration[row]);
            steps.long_acceleration.push(-s * track.x_acceleration[row]);
            steps.lane.push(carriageway.lane_of(
                self.recording,
                direction,
                track.lane_id[row],
                lat,
            ));
        }
        steps
    }

    /// The eight SV ids (`0` = none) of `track` at `row`, in [`SvSlot`] order.
    ///
    /// `pv`/`fv` are the preceding/following ids. Each side is filled on its own (SPEC
    /// Deviation: the reference skipped the left side when the right one was empty): with an
    /// alongside vehicle it is `rv`/`lv` and the side's preceding/following ids fill the other
    /// two slots; without one, the longitudinally closer of the side's preceding and following
    /// vehicles (the preceding one on a tie) becomes `rv`/`lv` and its own preceding and
    /// following vehicles fill the other two. Ids whose track does not cover the frame count
    /// as absent.
    pub fn surrounding_vehicles(&self, track: &Track, row: usize) -> [u32; SV_SLOTS] {
        let frame = track.frame[row];
        let ids = &track.neighbours[row];
        let present = |id: u32| {
            if self.locate(id, frame).is_some() {
                id
            } else {
                0
            }
        };
        let (_, tv_long) = Self::centre(track, row, track.direction);
        let side = |alongside: Neighbour, preceding: Neighbour, following: Neighbour| {
            let alongside = present(ids[alongside as usize]);
            let preceding = present(ids[preceding as usize]);
            let following = present(ids[following as usize]);
            if alongside != 0 {
                return [alongside, preceding, following];
            }
            let distance = |id: u32| {
                self.locate(id, frame).map(|(sv, sv_row)| {
                    (Self::centre(sv, sv_row, track.direction).1 - tv_long).abs()
                })
            };
            let closest = match (distance(preceding), distance(following)) {
                (Some(p), Some(f)) => {
                    if p <= f {
                        preceding
                    } else {
                        following
                    }
                }
                (Some(_), None) => preceding,
                (None, Some(_)) => following,
                (None, None) => return [0, 0, 0],
            };
            let (sv, sv_row) = self
                .locate(closest, frame)
                .expect("closest side vehicle was located above");
            let own = &sv.neighbours[sv_row];
            [
                closest,
                present(own[Neighbour::Preceding as usize]),
                present(own[Neighbour::Following as usize]),
            ]
        };
        let right = side(
            Neighbour::RightAlongside,
            Neighbour::RightPreceding,
            Neighbour::RightFollowing,
        );
        let left = side(
            Neighbour::LeftAlongside,
            Neighbour::LeftPreceding,
            Neighbour::LeftFollowing,
        );
        [
            present(ids[Neighbour::Preceding as usize]),
            present(ids[Neighbour::Following as usize]),
            right[0],
            right[1],
            right[2],
            left[0],
            left[1],
            left[2],
        ]
    }

    /// The 18 features of step `step` of `track` (SPEC table), given its SVs.
    pub fn features(
        &self,
        track: &Track,
        steps: &TrackSteps,
        step: usize,
        svs: &[u32; SV_SLOTS],
    ) -> [f64; FEATURES] {
        let direction = track.direction;
        let s = direction_sign(direction);
        let frame = steps.frame[step];
        let carriageway = self.carriageway_in_use(direction);
        let lane = steps.lane[step];
        let lane_width = carriageway.lane_width(lane);
        let (tv_lat, tv_long) = (steps.lat[step], steps.long[step]);
        let located = svs.map(|id| self.locate(id, frame));
        let sv = |slot: SvSlot| located[slot as usize];
        let long_distance = |slot: SvSlot| {
            sv(slot).map_or(ABSENT_LONG_DISTANCE, |(t, r)| {
                (Self::centre(t, r, direction).1 - tv_long).abs()
            })
        };
        let lat_distance = |slot: SvSlot| {
            sv(slot).map_or(ABSENT_LAT_DISTANCE_LANES * lane_width, |(t, r)| {
                (Self::centre(t, r, direction).0 - tv_lat).abs()
            })
        };
        let rel_long_velocity = |slot: SvSlot| {
            sv(slot).map_or(0.0, |(t, r)| {
                -s * t.x_velocity[r] - steps.long_velocity[step]
            })
        };
        let rel_lat_velocity = |slot: SvSlot| {
            sv(slot).map_or(0.0, |(t, r)| s * t.y_velocity[r] - steps.lat_velocity[step])
        };
        let rel_long_acceleration = |slot: SvSlot| {
            sv(slot).map_or(0.0, |(t, r)| {
                -s * t.x_acceleration[r] - steps.long_acceleration[step]
            })
        };
        [
            f64::from(u8::from(lane + 1 < carriageway.lanes())),
            f64::from(u8::from(lane > 0)),
            lane_width,
            long_distance(SvSlot::Pv),
            long_distance(SvSlot::Rpv),
            long_distance(SvSlot::Fv),
            (carriageway.left_marking(lane) - tv_lat).abs(),
            lat_distance(SvSlot::Rv),
            lat_distance(SvSlot::Rfv),
            rel_long_velocity(SvSlot::Pv),
            rel_long_velocity(SvSlot::Fv),
            rel_lat_velocity(SvSlot::Pv),
            rel_lat_velocity(SvSlot::Rpv),
            rel_lat_velocity(SvSlot::Rv),
            rel_lat_velocity(SvSlot::Lv),
            steps.long_acceleration[step],
            rel_long_acceleration(SvSlot::Rpv),
            steps.lat_acceleration[step],
        ]
    }
}

fn invalid(recording: &Recording, track: &Track, reason: &str) -> DataError {
    DataError::InvalidTrack {
        recording: recording.name.clone(),
        track: track.id,
        reason: reason.to_owned(),
    }
}

fn validate_track(recording: &Recording, track: &Track) -> Result<(), DataError> {
    let n = track.frame.len();
    let columns = [
        track.x.len(),
        track.y.len(),
        track.x_velocity.len(),
        track.y_velocity.len(),
        track.x_acceleration.len(),
        track.y_acceleration.len(),
        track.lane_id.len(),
        track.neighbours.len(),
    ];
    if columns.iter().any(|&len| len != n) {
        return Err(invalid(recording, track, "columns differ in length"));
    }
    if track.frame.windows(2).any(|w| w[1] != w[0] + 1) {
        return Err(invalid(
            recording,
            track,
            "frames are not consecutive (the pipeline needs gap-free tracks)",
        ));
    }
    if !(track.length.is_finite() && track.width.is_finite()) {
        return Err(invalid(recording, track, "length or width is not finite"));
    }
    let values = [
        &track.x,
        &track.y,
        &track.x_velocity,
        &track.y_velocity,
        &track.x_acceleration,
        &track.y_acceleration,
    ];
    for (column, name) in values.iter().zip([
        "x",
        "y",
        "x_velocity",
        "y_velocity",
        "x_acceleration",
        "y_acceleration",
    ]) {
        if let Some(row) = column.iter().position(|v| !v.is_finite()) {
            return Err(invalid(
                recording,
                track,
                &format!("{name} is not finite at frame {}", track.frame[row]),
            ));
        }
    }
    crate::motion::check_track(recording, track)
}

/// Fastest plausible road vehicle, m/s: see [`crate::motion`].
pub use crate::motion::MAX_SPEED_M_S;
