//! Closed-loop planning episodes in a simulated recording (PLANNER.md 5.1, S1): a vehicle
//! that changes lane to the left, with a left-following vehicle close behind it in the lane
//! it moves into. The ego replaces the vehicle from the episode's start, a few seconds
//! before its crossing, and the left-following vehicle is the target whose behaviour the
//! planner predicts.
//!
//! Lanes are counted from the right as the sample pipeline counts them
//! ([`crate::Carriageway::lane_of`]), so a left change raises the lane in both driving
//! directions. Run it on a recording without measurement noise
//! ([`crate::SimulationConfig::without_measurement_noise`]): jittered boxes flicker across
//! markings.

use crate::features::{direction_sign, Carriageway};
use crate::recording::{DrivingDirection, Neighbour, Recording, Track};
use crate::synthetic::{SideLaneEnd, SimulationConfig};

/// What makes an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeConfig {
    /// From the episode's start `t0` to the ego's lane crossing, s.
    pub lead_seconds: f64,
    /// History the ego and the target must both have in the recording before `t0`, s (the
    /// predictor's input).
    pub history_seconds: f64,
    /// How long after `t0` the ego must stay in the recording, s: an episode whose ego
    /// leaves the section earlier is not one.
    pub duration_seconds: f64,
    /// Largest bumper gap from the target's front to the ego's rear at `t0`, m.
    pub max_target_gap: f64,
    /// The lane (from the right) that ends and must be merged out of, if any: a left change
    /// out of it is [`EpisodeKind::RampMerge`].
    pub merging_lane: Option<usize>,
}

impl Default for EpisodeConfig {
    /// PLANNER.md's S1: crossing 4 s after the start, 3 s of history, 10 s episodes, a
    /// left-following vehicle within 60 m; no lane that ends.
    fn default() -> Self {
        EpisodeConfig {
            lead_seconds: 4.0,
            history_seconds: 3.0,
            duration_seconds: 10.0,
            max_target_gap: 60.0,
            merging_lane: None,
        }
    }
}

impl EpisodeConfig {
    /// The defaults for recordings of `config`: its side lane is the merging lane when it
    /// ends by merging (an on-ramp's acceleration lane, and also a dropped lane, whose
    /// vehicles must merge out of it the same way).
    pub fn for_simulation(config: &SimulationConfig) -> Self {
        let merges = config
            .side_lane
            .as_ref()
            .is_some_and(|s| s.end_kind == SideLaneEnd::Merge);
        EpisodeConfig {
            merging_lane: merges.then_some(0),
            ..EpisodeConfig::default()
        }
    }
}

/// Whether the ego changes lanes on the open road or merges out of a lane that ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EpisodeKind {
    LaneChange,
    RampMerge,
}

/// One episode: the ego's and target's track ids and the frames that frame it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub ego: u32,
    /// The ego's left-following neighbour at `start_frame`.
    pub target: u32,
    pub direction: DrivingDirection,
    /// `t0`: `lead_seconds` before the crossing.
    pub start_frame: i64,
    /// The first frame in which the ego's box centre is in the new lane.
    pub cross_frame: i64,
    /// The ego's lane (from the right) from `start_frame` until just before the crossing.
    pub from_lane: usize,
    /// The lane it crosses into, `from_lane + 1` (the target's lane).
    pub target_lane: usize,
    /// Bumper gap from the target's front to the ego's rear at `start_frame`, m.
    pub target_gap: f64,
    pub kind: EpisodeKind,
}

/// Every vehicle's first left lane change that makes an episode, in order of start frame,
/// then ego id. A vehicle whose first left change does not qualify (too little history, no
/// close left-following vehicle, another lane change in the lead-up) gives none.
pub fn find_lane_change_episodes(recording: &Recording, config: &EpisodeConfig) -> Vec<Episode> {
    let frames = |seconds: f64| (seconds.max(0.0) * recording.frame_rate).round() as i64;
    let (lead, history, duration) = (
        frames(config.lead_seconds),
        frames(config.history_seconds),
        frames(config.duration_seconds),
    );
    let carriageways = [DrivingDirection::Upper, DrivingDirection::Lower]
        .map(|d| Carriageway::new(recording, d).ok());
    let by_id = |id: u32| recording.tracks.iter().find(|t| t.id == id);
    let mut episodes = Vec::new();
    for ego in &recording.tracks {
        let Some(carriageway) =
            &carriageways[usize::from(ego.direction == DrivingDirection::Lower)]
        else {
            continue;
        };
        let lanes: Vec<usize> = (0..ego.len())
            .map(|r| {
                let lat = direction_sign(ego.direction) * ego.centre(r).1;
                carriageway.lane_of(recording, ego.direction, ego.lane_id[r], lat)
            })
            .collect();
        let Some(cross) = (1..ego.len()).find(|&r| lanes[r] > lanes[r - 1]) else {
            continue;
        };
        let cross_frame = ego.frame[cross];
        let start_frame = cross_frame - lead;
        let (first, last) = (ego.frame[0], ego.frame[ego.len() - 1]);
        if first > start_frame - history || last < start_frame + duration {
            continue;
        }
        let Some(start) = ego.row_of(start_frame) else {
            continue;
        };
        let from_lane = lanes[start];
        if lanes[start..cross].iter().any(|&l| l != from_lane) || lanes[cross] != from_lane + 1 {
            continue;
        }
        let target_id = ego.neighbours[start][Neighbour::LeftFollowing as usize];
        let Some(target) = by_id(target_id).filter(|_| target_id != 0) else {
            continue;
        };
        if target.row_of(start_frame - history).is_none() {
            continue;
        }
        let Some(target_row) = target.row_of(start_frame) else {
            continue;
        };
        let target_gap = rear(ego, start) - front(target, target_row);
        if target_gap > config.max_target_gap {
            continue;
        }
        let kind = if config.merging_lane == Some(from_lane) {
            EpisodeKind::RampMerge
        } else {
            EpisodeKind::LaneChange
        };
        episodes.push(Episode {
            ego: ego.id,
            target: target.id,
            direction: ego.direction,
            start_frame,
            cross_frame,
            from_lane,
            target_lane: lanes[cross],
            target_gap,
            kind,
        });
    }
    episodes.sort_by_key(|e| (e.start_frame, e.ego));
    episodes
}

/// Box centre along the direction of travel (larger = further ahead).
fn along(track: &Track, row: usize) -> f64 {
    let x = track.centre(row).0;
    match track.direction {
        DrivingDirection::Lower => x,
        DrivingDirection::Upper => -x,
    }
}

fn front(track: &Track, row: usize) -> f64 {
    along(track, row) + track.length / 2.0
}

fn rear(track: &Track, row: usize) -> f64 {
    along(track, row) - track.length / 2.0
}
