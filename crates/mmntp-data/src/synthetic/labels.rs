//! highD lane ids for simulator output.
//!
//! `laneId` counts the markings of both carriageways (upper then lower, top to bottom) above
//! the box centre, plus one (DATA-FORMATS.md 2.3). The eight neighbour ids are not found here:
//! the simulator fills them for the whole recording with [`crate::fill_neighbours`], the same
//! finder the NGSIM, CommonRoad and exiD readers use.

/// highD lane id of a box centre at image `y`.
pub(super) fn lane_id(all_markings: &[f64], centre_y: f64) -> i32 {
    1 + all_markings.iter().filter(|&&m| m < centre_y).count() as i32
}
