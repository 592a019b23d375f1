//! The eight highD neighbour ids, recomputed from positions and lanes.
//!
//! NGSIM has only same-lane leader/follower ids, CommonRoad and our exiD mapping have none
//! that match the highD model, so the readers fill [`Track::neighbours`] here. Definitions
//! follow highD's, "in the direction of travel":
//! - `preceding` / `following`: the nearest vehicle ahead / behind in the same lane, by box
//!   centre along the direction of travel;
//! - on each adjacent lane, `alongside` is a vehicle whose box overlaps the target's box
//!   longitudinally (the one with the nearest centre when there are several), `preceding`
//!   the nearest one entirely ahead, `following` the nearest one entirely behind.
//!
//! Left and right are the driver's: on [`DrivingDirection::Lower`] (moving `+x`, image `y`
//! down) the left lane has the lower lane id, on [`DrivingDirection::Upper`] the higher one.
//! Only vehicles of the same driving direction are neighbours.

use rayon::prelude::*;

use crate::recording::{DrivingDirection, Neighbour, Track};

/// One vehicle in one frame, as the finder sees it.
#[derive(Debug, Clone, Copy)]
struct Occupant {
    frame: i64,
    direction: DrivingDirection,
    lane: i32,
    /// Box centre along the direction of travel (larger = further ahead).
    along: f64,
    half_length: f64,
    track: u32,
    row: u32,
}

/// Overwrites every `neighbours` entry of every track from the tracks' `x`, `length`,
/// `lane_id`, `direction` and `frame` columns.
pub fn fill_neighbours(tracks: &mut [Track]) {
    let mut occupants: Vec<Occupant> = Vec::with_capacity(tracks.iter().map(Track::len).sum());
    for (t, track) in tracks.iter().enumerate() {
        let sign = match track.direction {
            DrivingDirection::Lower => 1.0,
            DrivingDirection::Upper => -1.0,
        };
        for row in 0..track.len() {
            occupants.push(Occupant {
                frame: track.frame[row],
                direction: track.direction,
                lane: track.lane_id[row],
                along: sign * (track.x[row] + track.length / 2.0),
                half_length: track.length / 2.0,
                track: t as u32,
                row: row as u32,
            });
        }
    }
    let ids: Vec<u32> = tracks.iter().map(|t| t.id).collect();
    for track in tracks.iter_mut() {
        track.neighbours.clear();
        track.neighbours.resize(track.len(), [0; 8]);
    }
    if occupants.is_empty() {
        return;
    }
    // Frames are dense integers: bucket by frame (linear), then sort each small frame.
    let first = occupants.iter().map(|o| o.frame).min().unwrap_or(0);
    let last = occupants.iter().map(|o| o.frame).max().unwrap_or(0);
    let span = usize::try_from(last - first).unwrap_or(usize::MAX);
    if span < occupants.len().saturating_mul(4).max(1 << 20) {
        let mut starts = vec![0usize; span + 2];
        for o in &occupants {
            starts[(o.frame - first) as usize + 1] += 1;
        }
        for i in 1..starts.len() {
            starts[i] += starts[i - 1];
        }
        let mut cursor = starts.clone();
        let mut bucketed = occupants.clone();
        for o in &occupants {
            let slot = &mut cursor[(o.frame - first) as usize];
            bucketed[*slot] = *o;
            *slot += 1;
        }
        occupants = bucketed;
        occupants
            .par_chunk_by_mut(|a, b| a.frame == b.frame)
            .for_each(|frame| frame.sort_unstable_by(within_frame));
    } else {
        occupants.sort_unstable_by(|a, b| a.frame.cmp(&b.frame).then(within_frame(a, b)));
    }

    // Frames are independent: find every group's neighbours in parallel, in occupant order.
    let found: Vec<[u32; 8]> = occupants
        .par_chunk_by(|a, b| a.frame == b.frame && a.direction == b.direction)
        .flat_map_iter(|group| group_neighbours(group, &ids))
        .collect();
    for (o, f) in occupants.iter().zip(found) {
        tracks[o.track as usize].neighbours[o.row as usize] = f;
    }
}

fn within_frame(a: &Occupant, b: &Occupant) -> std::cmp::Ordering {
    (a.direction.code(), a.lane)
        .cmp(&(b.direction.code(), b.lane))
        .then(a.along.total_cmp(&b.along))
}

/// One frame, one driving direction; `group` is sorted by lane, then `along`. Returns the
/// neighbour ids of each occupant, in `group` order.
fn group_neighbours(group: &[Occupant], ids: &[u32]) -> Vec<[u32; 8]> {
    let direction = group[0].direction;
    let mut out = Vec::with_capacity(group.len());
    // Lane runs: (lane, start, end) into `group`.
    let mut lanes: Vec<(i32, usize, usize)> = Vec::new();
    for (i, o) in group.iter().enumerate() {
        match lanes.last_mut() {
            Some(last) if last.0 == o.lane => last.2 = i + 1,
            _ => lanes.push((o.lane, i, i + 1)),
        }
    }
    let run_of = |lane: i32| {
        lanes
            .binary_search_by_key(&lane, |r| r.0)
            .ok()
            .map(|k| &group[lanes[k].1..lanes[k].2])
    };
    let (left_step, right_step) = match direction {
        DrivingDirection::Lower => (-1, 1),
        DrivingDirection::Upper => (1, -1),
    };
    for &(lane, start, end) in &lanes {
        let own = &group[start..end];
        let left = run_of(lane + left_step);
        let right = run_of(lane + right_step);
        for (k, me) in own.iter().enumerate() {
            let mut found = [0u32; 8];
            if k + 1 < own.len() {
                found[Neighbour::Preceding as usize] = ids[own[k + 1].track as usize];
            }
            if k > 0 {
                found[Neighbour::Following as usize] = ids[own[k - 1].track as usize];
            }
            if let Some(side) = left {
                let [p, a, f] = side_neighbours(me, side);
                found[Neighbour::LeftPreceding as usize] = p.map_or(0, |t| ids[t]);
                found[Neighbour::LeftAlongside as usize] = a.map_or(0, |t| ids[t]);
                found[Neighbour::LeftFollowing as usize] = f.map_or(0, |t| ids[t]);
            }
            if let Some(side) = right {
                let [p, a, f] = side_neighbours(me, side);
                found[Neighbour::RightPreceding as usize] = p.map_or(0, |t| ids[t]);
                found[Neighbour::RightAlongside as usize] = a.map_or(0, |t| ids[t]);
                found[Neighbour::RightFollowing as usize] = f.map_or(0, |t| ids[t]);
            }
            out.push(found);
        }
    }
    out
}

/// `[preceding, alongside, following]` track indices on one adjacent lane (`side` sorted by
/// `along`). Walks outwards from the target's position: the first box wholly ahead is the
/// nearest preceding one and nothing beyond it can overlap the target (vehicles in one lane
/// do not overlap each other); likewise behind.
fn side_neighbours(me: &Occupant, side: &[Occupant]) -> [Option<usize>; 3] {
    let my_front = me.along + me.half_length;
    let my_rear = me.along - me.half_length;
    let split = side.partition_point(|o| o.along < me.along);
    let mut preceding = None;
    let mut alongside: Option<(f64, usize)> = None;
    for other in &side[split..] {
        if other.along - other.half_length > my_front {
            preceding = Some(other.track as usize);
            break;
        }
        let gap = other.along - me.along;
        if alongside.is_none_or(|(best, _)| gap < best) {
            alongside = Some((gap, other.track as usize));
        }
    }
    let mut following = None;
    for other in side[..split].iter().rev() {
        if other.along + other.half_length < my_rear {
            following = Some(other.track as usize);
            break;
        }
        let gap = me.along - other.along;
        if alongside.is_none_or(|(best, _)| gap < best) {
            alongside = Some((gap, other.track as usize));
        }
    }
    [preceding, alongside.map(|(_, t)| t), following]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::VehicleClass;

    fn one_frame(id: u32, direction: DrivingDirection, lane: i32, x: f64, length: f64) -> Track {
        let mut t = Track::new(id, length, 2.0, VehicleClass::Car, direction);
        t.frame = vec![7];
        t.x = vec![x];
        t.y = vec![0.0];
        t.lane_id = vec![lane];
        t
    }

    #[test]
    fn upper_carriageway_looks_towards_minus_x_and_left_is_the_higher_id() {
        use DrivingDirection::{Lower, Upper};
        let mut tracks = vec![
            // Upper, lane 3: box x [100, 105] and, ahead of it (smaller x), [60, 65].
            one_frame(1, Upper, 3, 100.0, 5.0),
            one_frame(2, Upper, 3, 60.0, 5.0),
            // Upper, lane 4 (the driver's left on the upper carriageway), overlapping 1.
            one_frame(3, Upper, 4, 98.0, 5.0),
            // Upper, lane 2 (right), wholly behind 1 (larger x).
            one_frame(4, Upper, 2, 130.0, 5.0),
            // Lower, lane 3 in the other carriageway's numbering: never a neighbour.
            one_frame(5, Lower, 3, 101.0, 5.0),
        ];
        fill_neighbours(&mut tracks);
        let n1 = tracks[0].neighbours[0];
        assert_eq!(n1[Neighbour::Preceding as usize], 2);
        assert_eq!(n1[Neighbour::Following as usize], 0);
        assert_eq!(n1[Neighbour::LeftAlongside as usize], 3);
        assert_eq!(n1[Neighbour::RightFollowing as usize], 4);
        assert_eq!(n1[Neighbour::RightAlongside as usize], 0);
        assert_eq!(tracks[1].neighbours[0][Neighbour::Following as usize], 1);
        assert_eq!(
            tracks[2].neighbours[0][Neighbour::RightAlongside as usize],
            1
        );
        assert_eq!(tracks[4].neighbours[0], [0; 8]);
    }

    #[test]
    fn alongside_prefers_the_nearest_centre_and_edges_touching_count_as_overlap() {
        use DrivingDirection::Lower;
        let mut tracks = vec![
            one_frame(1, Lower, 2, 100.0, 10.0), // [100, 110], centre 105
            one_frame(2, Lower, 3, 95.0, 6.0),   // [95, 101]: overlaps, centre 98
            one_frame(3, Lower, 3, 103.0, 4.0),  // [103, 107]: overlaps, centre 105
            one_frame(4, Lower, 3, 110.0, 4.0),  // [110, 114]: touches the front edge
            one_frame(5, Lower, 3, 120.0, 4.0),  // wholly ahead
        ];
        fill_neighbours(&mut tracks);
        let n1 = tracks[0].neighbours[0];
        assert_eq!(n1[Neighbour::RightAlongside as usize], 3);
        assert_eq!(n1[Neighbour::RightPreceding as usize], 5);
        assert_eq!(n1[Neighbour::RightFollowing as usize], 0);
    }

    /// Brute-force reference: every definition checked against every other vehicle.
    fn reference(tracks: &[Track]) -> Vec<[u32; 8]> {
        let along = |t: &Track| match t.direction {
            DrivingDirection::Lower => t.x[0] + t.length / 2.0,
            DrivingDirection::Upper => -(t.x[0] + t.length / 2.0),
        };
        tracks
            .iter()
            .map(|me| {
                let mut out = [0u32; 8];
                let (left, right) = match me.direction {
                    DrivingDirection::Lower => (me.lane_id[0] - 1, me.lane_id[0] + 1),
                    DrivingDirection::Upper => (me.lane_id[0] + 1, me.lane_id[0] - 1),
                };
                let nearest = |lane: i32, keep: &dyn Fn(&Track) -> bool| {
                    tracks
                        .iter()
                        .filter(|o| {
                            o.id != me.id
                                && o.direction == me.direction
                                && o.lane_id[0] == lane
                                && keep(o)
                        })
                        .min_by(|a, b| {
                            (along(a) - along(me))
                                .abs()
                                .total_cmp(&(along(b) - along(me)).abs())
                        })
                        .map_or(0, |o| o.id)
                };
                let front = along(me) + me.length / 2.0;
                let rear = along(me) - me.length / 2.0;
                let lane = me.lane_id[0];
                out[Neighbour::Preceding as usize] = nearest(lane, &|o| along(o) > along(me));
                out[Neighbour::Following as usize] = nearest(lane, &|o| along(o) < along(me));
                for (side, p, a, f) in [
                    (
                        left,
                        Neighbour::LeftPreceding,
                        Neighbour::LeftAlongside,
                        Neighbour::LeftFollowing,
                    ),
                    (
                        right,
                        Neighbour::RightPreceding,
                        Neighbour::RightAlongside,
                        Neighbour::RightFollowing,
                    ),
                ] {
                    out[p as usize] = nearest(side, &|o| along(o) - o.length / 2.0 > front);
                    out[f as usize] = nearest(side, &|o| along(o) + o.length / 2.0 < rear);
                    out[a as usize] = nearest(side, &|o| {
                        along(o) - o.length / 2.0 <= front && along(o) + o.length / 2.0 >= rear
                    });
                }
                out
            })
            .collect()
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config { cases: 200, ..Default::default() })]

        /// Random single-frame traffic on both carriageways (boxes in one lane never
        /// overlap, as on a road) agrees with the brute-force definitions.
        #[test]
        fn agrees_with_brute_force(
            vehicles in proptest::collection::vec((0u8..2, 2i32..6, 0.0f64..300.0, 3.0f64..18.0), 1..40)
        ) {
            let mut tracks: Vec<Track> = Vec::new();
            for (k, (dir, lane, x, length)) in vehicles.into_iter().enumerate() {
                let direction = if dir == 0 { DrivingDirection::Lower } else { DrivingDirection::Upper };
                let overlaps = tracks.iter().any(|t| {
                    t.direction == direction && t.lane_id[0] == lane && x < t.x[0] + t.length && t.x[0] < x + length
                });
                if !overlaps {
                    tracks.push(one_frame(k as u32 + 1, direction, lane, x, length));
                }
            }
            let expected = reference(&tracks);
            fill_neighbours(&mut tracks);
            for (t, e) in tracks.iter().zip(&expected) {
                proptest::prop_assert_eq!(&t.neighbours[0], e, "track {}", t.id);
            }
        }
    }
}
