//! highD lane ids and neighbour ids for one frame of simulator output.
//!
//! Semantics as highD's (DATA-FORMATS.md 2.3): `laneId` counts the markings of both
//! carriageways (upper then lower, top to bottom) above the box centre, plus one; neighbours
//! are "in the direction of travel": `preceding` / `following` the nearest box centre ahead /
//! behind in the same lane; on each adjacent lane `alongside` is a box overlapping the
//! vehicle's box longitudinally (nearest centre if several), `preceding` the nearest box
//! entirely ahead and `following` the nearest entirely behind. Left and right are the
//! driver's: moving `+x` (lower carriageway) the left lane is the one above (lower lane id),
//! moving `-x` it is the one below.

use crate::recording::{DrivingDirection, Neighbour, Track};

/// highD lane id of a box centre at image `y`.
pub(super) fn lane_id(all_markings: &[f64], centre_y: f64) -> i32 {
    1 + all_markings.iter().filter(|&&m| m < centre_y).count() as i32
}

/// One recorded vehicle in one frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Occupant {
    pub track: usize,
    pub row: usize,
    pub direction: DrivingDirection,
    pub lane: i32,
    /// Box centre along the direction of travel (larger = further ahead).
    pub along: f64,
    pub half_length: f64,
}

/// Fills `neighbours[row]` of every occupant's track. `occupants` is reordered.
pub(super) fn label_frame(occupants: &mut [Occupant], tracks: &mut [Track]) {
    occupants.sort_by(|a, b| {
        (a.direction.code(), a.lane)
            .cmp(&(b.direction.code(), b.lane))
            .then(a.along.total_cmp(&b.along))
    });
    let group = |occupants: &[Occupant], direction: DrivingDirection, lane: i32| {
        let key = (direction.code(), lane);
        let start = occupants.partition_point(|o| (o.direction.code(), o.lane) < key);
        let end = occupants.partition_point(|o| (o.direction.code(), o.lane) <= key);
        start..end
    };
    for i in 0..occupants.len() {
        let me = occupants[i];
        let mut ids = [0u32; 8];
        let id_of = |o: &Occupant| tracks[o.track].id;
        let same = group(occupants, me.direction, me.lane);
        if i > same.start {
            ids[Neighbour::Following as usize] = id_of(&occupants[i - 1]);
        }
        if i + 1 < same.end {
            ids[Neighbour::Preceding as usize] = id_of(&occupants[i + 1]);
        }
        let (left, right) = match me.direction {
            DrivingDirection::Lower => (me.lane - 1, me.lane + 1),
            DrivingDirection::Upper => (me.lane + 1, me.lane - 1),
        };
        for (lane, slots) in [
            (
                left,
                [
                    Neighbour::LeftPreceding,
                    Neighbour::LeftAlongside,
                    Neighbour::LeftFollowing,
                ],
            ),
            (
                right,
                [
                    Neighbour::RightPreceding,
                    Neighbour::RightAlongside,
                    Neighbour::RightFollowing,
                ],
            ),
        ] {
            let mut preceding: Option<(f64, u32)> = None;
            let mut alongside: Option<(f64, u32)> = None;
            let mut following: Option<(f64, u32)> = None;
            for other in &occupants[group(occupants, me.direction, lane)] {
                let offset = other.along - me.along;
                let id = id_of(other);
                let closer = |best: &Option<(f64, u32)>, d: f64| best.is_none_or(|(b, _)| d < b);
                if offset.abs() < me.half_length + other.half_length {
                    if closer(&alongside, offset.abs()) {
                        alongside = Some((offset.abs(), id));
                    }
                } else if offset > 0.0 {
                    if closer(&preceding, offset) {
                        preceding = Some((offset, id));
                    }
                } else if closer(&following, -offset) {
                    following = Some((-offset, id));
                }
            }
            for (slot, found) in slots.into_iter().zip([preceding, alongside, following]) {
                ids[slot as usize] = found.map_or(0, |(_, id)| id);
            }
        }
        tracks[me.track].neighbours[me.row] = ids;
    }
}
