//! The simulation stepped frame by frame from outside, with one vehicle a caller may drive:
//! closed-loop planning inside reactive traffic (PLANNER.md 5.1, S1). The batch run
//! ([`crate::simulate`]) is this same stepping taken to the end, so a live run without an
//! external vehicle reproduces the batch recording exactly.

use std::ops::Range;

use super::record::Recorder;
use super::{substeps_per_frame, Simulation, DIRECTIONS};
use crate::error::{DataError, Result};
use crate::features::direction_sign;
use crate::recording::{DrivingDirection, Recording, Track, VehicleClass};
use crate::synthetic::{SimulationConfig, SimulationStats};

/// History [`LiveSimulation::new`] keeps for [`LiveSimulation::recent_recording`], s: the
/// predictor's 3 s and room to spare.
pub const DEFAULT_HISTORY_SECONDS: f64 = 10.0;

/// The external vehicle's lateral motion, common frame (see [`ExternalState`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Driven {
    pub(super) lateral: f64,
    pub(super) lateral_velocity: f64,
    pub(super) lateral_acceleration: f64,
}

impl Driven {
    /// One integration step at constant lateral acceleration.
    pub(super) fn advance(&mut self, dt: f64) {
        self.lateral += self.lateral_velocity * dt + 0.5 * self.lateral_acceleration * dt * dt;
        self.lateral_velocity += self.lateral_acceleration * dt;
    }
}

/// The lanes (from the right) that a box of `width` centred at `lateral` overlaps, given the
/// lane boundaries `edges` (ascending lateral positions, lane `r` between `edges[r]` and
/// `edges[r + 1]`). A box edge exactly on a marking does not reach over it.
pub(super) fn overlapped_lanes(edges: &[f64], lateral: f64, width: f64) -> Range<usize> {
    let lanes = edges.len().saturating_sub(1);
    let (right, left) = (lateral - width / 2.0, lateral + width / 2.0);
    // Lanes wholly to the right of the box, then the lanes not wholly to its left.
    let first = edges[1..].partition_point(|&e| e <= right).min(lanes);
    let end = edges[..lanes].partition_point(|&e| e < left);
    first..end.max(first)
}

/// The lane (from the right) containing `lateral`, clamped to the outermost lanes.
fn lane_at(edges: &[f64], lateral: f64) -> usize {
    let lanes = edges.len().saturating_sub(1);
    edges[1..lanes]
        .iter()
        .filter(|&&e| lateral >= e)
        .count()
        .min(lanes.saturating_sub(1))
}

/// The state of the externally driven vehicle, in road coordinates:
/// - `s`: its front bumper along the direction of travel, the simulator's own coordinate: the
///   recorded section is `0..section_length` (the upstream edge at 0) in both driving
///   directions; [`LiveSimulation::image_centre`] and [`LiveSimulation::road_position`]
///   convert to and from the recording's image axes;
/// - `v`, `a`: speed (m/s, not negative) and acceleration (m/s^2) along the travel direction;
/// - `lateral` and its derivatives: the box centre's lateral position in the common frame of
///   [`crate::features`] (`to_common`): metres, positive to the driver's left, the same
///   absolute values as a [`crate::Carriageway`]'s markings (so `direction_sign * image y`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalState {
    pub s: f64,
    pub v: f64,
    pub a: f64,
    pub lateral: f64,
    pub lateral_velocity: f64,
    pub lateral_acceleration: f64,
}

/// One vehicle on the simulated road now, in [`ExternalState`]'s coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveVehicle {
    /// Its track id in the recording; `None` until it first enters the recorded section.
    pub track: Option<u32>,
    pub direction: DrivingDirection,
    pub class: VehicleClass,
    /// Box extents along and across the road, m.
    pub length: f64,
    pub width: f64,
    pub s: f64,
    pub v: f64,
    pub a: f64,
    pub lateral: f64,
    pub lateral_velocity: f64,
    pub lateral_acceleration: f64,
    /// The lane (from the right, 0 = rightmost, the side lane if there is one) containing
    /// the box centre.
    pub lane: usize,
    /// Whether it is the externally driven vehicle.
    pub external: bool,
}

/// The synthetic highway stepped one output frame at a time, with (optionally) one vehicle
/// driven from outside while the others keep reacting to it.
///
/// The external vehicle ([`Self::take_over`]) is no longer driven by IDM, MOBIL or the
/// integrator's safety net: it moves only as [`Self::set_external`] says, at constant
/// acceleration (longitudinal and lateral) between calls, and never leaves the road. A
/// contact with it is the caller's to detect (box overlap, from [`Self::vehicles`]), not
/// hidden. It occupies every lane its box overlaps laterally, so the followers in each of
/// them take it as their IDM leader, other drivers' MOBIL incentive and safety criterion
/// count it (as a leader or a follower, modelled by the IDM of the driver it replaced), and
/// vehicles changing into a lane it occupies respect it.
///
/// For episodes the recorded section must hold the ego and its target for the whole
/// episode: with the default 420 m a car at motorway speed crosses it in about 12 s, so use
/// `section_length` of 1000-1500 m for 3 s of history and 10 s of episode (longer sections
/// cost proportionally more per frame). A `LiveSimulation` is `Clone`: stepping one run to
/// each episode's start and cloning it there is cheaper than a new warm-up per episode.
#[derive(Debug, Clone)]
pub struct LiveSimulation {
    sim: Simulation,
    /// Integration sub-steps taken since the start of the warm-up.
    step: i64,
    substeps: i64,
    warm_up_frames: i64,
    final_frame: i64,
    /// Time of the current frame, s since the start of the warm-up (the end of its last
    /// sub-step, computed as the batch run computes it).
    now: f64,
}

impl LiveSimulation {
    /// The road after the configured warm-up, at frame 0 (nothing recorded yet), keeping
    /// [`DEFAULT_HISTORY_SECONDS`] of history. Errors for the configs [`crate::simulate`]
    /// rejects.
    pub fn new(config: &SimulationConfig) -> Result<LiveSimulation> {
        config.validate()?;
        let keep = (DEFAULT_HISTORY_SECONDS * config.frame_rate).ceil() as usize;
        Ok(LiveSimulation::start(config, Some(keep)))
    }

    /// [`Self::new`] without the validation; `keep` as in [`Self::with_history`].
    pub(in crate::synthetic) fn start(config: &SimulationConfig, keep: Option<usize>) -> Self {
        let substeps = substeps_per_frame(config);
        let mut live = LiveSimulation {
            sim: Simulation::new(config, keep),
            step: 0,
            substeps,
            warm_up_frames: (config.warm_up_seconds * config.frame_rate).round() as i64,
            final_frame: (config.minutes * 60.0 * config.frame_rate).round() as i64,
            now: 0.0,
        };
        for _ in 0..live.warm_up_frames {
            live.step_frame();
        }
        live
    }

    /// Keeps the last `frames` frames of every track for [`Self::recent_recording`]
    /// (`None`: the whole run, as a batch recording does; `Some(0)` counts as 1).
    pub fn with_history(mut self, frames: Option<usize>) -> Self {
        self.sim.recorder.set_keep(frames);
        self
    }

    /// Frames of history kept (`None`: all).
    pub fn history_frames(&self) -> Option<usize> {
        self.sim.recorder.keep()
    }

    pub fn config(&self) -> &SimulationConfig {
        &self.sim.config
    }

    pub fn stats(&self) -> SimulationStats {
        self.sim.stats
    }

    /// The current frame, numbered as [`crate::simulate`]'s recording numbers them: 0 after
    /// the warm-up, `n` after `n` calls of [`Self::step_frame`].
    pub fn frame(&self) -> i64 {
        self.step / self.substeps - self.warm_up_frames
    }

    /// The last frame of the configured duration (`minutes`): a batch run ends there. Live
    /// stepping may go on beyond it.
    pub fn final_frame(&self) -> i64 {
        self.final_frame
    }

    /// Advances one output frame (its integration sub-steps: arrivals, lane-change
    /// decisions, IDM, integration) and records it.
    pub fn step_frame(&mut self) {
        let dt = self.sim.dt;
        for _ in 0..self.substeps {
            let t = self.step as f64 * dt;
            self.sim.step(t);
            self.step += 1;
            self.now = t + dt;
        }
        let frame = self.frame();
        if frame >= 1 {
            self.sim.record(frame, self.now);
        }
    }

    /// From now on the vehicle the recording calls `track_id` is driven from outside,
    /// starting from its current state (a lane change under way stops where it is: the
    /// lateral velocity and acceleration it had carry on until [`Self::set_external`]).
    /// Errors if no such vehicle is on the road, or another one is driven already.
    pub fn take_over(&mut self, track_id: u32) -> Result<()> {
        let frame = self.frame();
        if let Some(current) = self.external() {
            if current == track_id {
                return Ok(());
            }
            return Err(DataError::ExternalVehicle {
                frame,
                reason: format!("track {current} is driven already; only one vehicle can be"),
            });
        }
        let Some(i) = self
            .sim
            .vehicles
            .iter()
            .position(|v| v.track == Some(track_id))
        else {
            return Err(DataError::VehicleNotOnRoad {
                track: track_id,
                frame,
            });
        };
        let v = &self.sim.vehicles[i];
        let (y, y_velocity, y_acceleration) = self.sim.lateral(v, self.now);
        let sign = direction_sign(DIRECTIONS[v.direction]);
        let driven = Driven {
            lateral: sign * y,
            lateral_velocity: sign * y_velocity,
            lateral_acceleration: sign * y_acceleration,
        };
        let lane = lane_at(&self.sim.lane_edges[v.direction], driven.lateral);
        let v = &mut self.sim.vehicles[i];
        v.driven = Some(driven);
        v.change = None;
        v.lane = lane;
        Ok(())
    }

    /// The externally driven vehicle's track id.
    pub fn external(&self) -> Option<u32> {
        self.sim
            .vehicles
            .iter()
            .find(|v| v.driven.is_some())
            .and_then(|v| v.track)
    }

    /// The externally driven vehicle's state now.
    pub fn external_state(&self) -> Option<ExternalState> {
        let v = self.sim.vehicles.iter().find(|v| v.driven.is_some())?;
        let driven = v.driven?;
        Some(ExternalState {
            s: v.s,
            v: v.v,
            a: v.a,
            lateral: driven.lateral,
            lateral_velocity: driven.lateral_velocity,
            lateral_acceleration: driven.lateral_acceleration,
        })
    }

    /// Sets the external vehicle's state at the current frame: the next [`Self::step_frame`]
    /// starts from it and advances it at constant `a` and `lateral_acceleration` (stopping
    /// at zero speed rather than reversing). The current frame's row in the recording
    /// becomes this state, so the recording shows the positions set. Keep `s` continuous: a
    /// vehicle that leaves the section and is put back into it leaves a gap in its track.
    /// Errors for a value that is not finite, a negative speed, or no vehicle taken over;
    /// nothing changes then.
    pub fn set_external(&mut self, state: ExternalState) -> Result<()> {
        let frame = self.frame();
        let bad = |reason: String| Err(DataError::ExternalVehicle { frame, reason });
        let values = [
            ("s", state.s),
            ("v", state.v),
            ("a", state.a),
            ("lateral", state.lateral),
            ("lateral_velocity", state.lateral_velocity),
            ("lateral_acceleration", state.lateral_acceleration),
        ];
        if let Some((name, value)) = values.iter().find(|(_, v)| !v.is_finite()) {
            return bad(format!("{name} = {value} is not finite"));
        }
        if state.v < 0.0 {
            return bad(format!("speed {} m/s is negative", state.v));
        }
        let Some(i) = self.sim.vehicles.iter().position(|v| v.driven.is_some()) else {
            return bad("no vehicle has been taken over (call take_over first)".into());
        };
        let lane = lane_at(
            &self.sim.lane_edges[self.sim.vehicles[i].direction],
            state.lateral,
        );
        let v = &mut self.sim.vehicles[i];
        v.s = state.s;
        v.v = state.v;
        v.a = state.a;
        v.lane = lane;
        v.driven = Some(Driven {
            lateral: state.lateral,
            lateral_velocity: state.lateral_velocity,
            lateral_acceleration: state.lateral_acceleration,
        });
        if let Some(id) = v.track {
            let row = self.sim.row(&self.sim.vehicles[i], self.now);
            self.sim.recorder.overwrite_last(id, frame, row);
        }
        Ok(())
    }

    /// Every vehicle on the simulated road now (the recorded section and the road simulated
    /// beyond it), in a deterministic order.
    pub fn vehicles(&self) -> Vec<LiveVehicle> {
        self.sim
            .vehicles
            .iter()
            .map(|v| {
                let direction = DIRECTIONS[v.direction];
                let sign = direction_sign(direction);
                let (y, y_velocity, y_acceleration) = self.sim.lateral(v, self.now);
                LiveVehicle {
                    track: v.track,
                    direction,
                    class: v.class,
                    length: v.length,
                    width: v.width,
                    s: v.s,
                    v: v.v,
                    a: v.a,
                    lateral: sign * y,
                    lateral_velocity: sign * y_velocity,
                    lateral_acceleration: sign * y_acceleration,
                    lane: lane_at(&self.sim.lane_edges[v.direction], sign * y),
                    external: v.driven.is_some(),
                }
            })
            .collect()
    }

    /// The recording of the last `frames` frames up to the current one (at most the history
    /// kept, [`Self::with_history`]): every vehicle that was in the section in those frames,
    /// the external one with the states set, neighbours filled from these frames (which are
    /// the neighbours a whole recording has in them), no measurement noise. Named after the
    /// config's profile. Its cost is that of the rows it copies, not of the run's length.
    pub fn recent_recording(&self, frames: usize) -> Recording {
        let frames = self.sim.recorder.keep().map_or(frames, |k| frames.min(k));
        let last = self.frame();
        let first = last.saturating_sub(i64::try_from(frames).unwrap_or(i64::MAX)) + 1;
        let tracks = self.sim.recorder.window(first, last);
        self.sim.recording(self.sim.config.profile.name(), tracks)
    }

    /// Everything the history holds as a recording called `name`, with the run's counters:
    /// with [`Self::with_history`]`(None)` the whole run, otherwise [`Self::recent_recording`]
    /// of the history kept. No measurement noise.
    pub fn into_recording(self, name: &str) -> (Recording, SimulationStats) {
        let frame = self.frame();
        let mut sim = self.sim;
        let tracks = match sim.recorder.keep() {
            None => std::mem::replace(&mut sim.recorder, Recorder::new(None)).into_tracks(),
            Some(keep) => sim.recorder.window(frame - keep as i64 + 1, frame),
        };
        (sim.recording(name, tracks), sim.stats)
    }

    /// A recorded row as an external state (for starting a planner from the logged state, or
    /// replaying a log). The integrator applies the acceleration of the step it takes, so to
    /// replay a batch run's motion exactly, use the next row's acceleration as `a`.
    pub fn state_of_row(&self, track: &Track, row: usize) -> ExternalState {
        let sign = direction_sign(track.direction);
        let (s, along) = match track.direction {
            DrivingDirection::Upper => (self.sim.config.section_length - track.x[row], -1.0),
            DrivingDirection::Lower => (track.x[row] + track.length, 1.0),
        };
        ExternalState {
            s,
            v: along * track.x_velocity[row],
            a: along * track.x_acceleration[row],
            lateral: sign * (track.y[row] + track.width / 2.0),
            lateral_velocity: sign * track.y_velocity[row],
            lateral_acceleration: sign * track.y_acceleration[row],
        }
    }

    /// Image-axes box centre `(x, y)` of a vehicle of `length` with front bumper at `s` and
    /// centre at `lateral` (road coordinates, see [`ExternalState`]).
    pub fn image_centre(
        &self,
        direction: DrivingDirection,
        s: f64,
        lateral: f64,
        length: f64,
    ) -> (f64, f64) {
        let y = direction_sign(direction) * lateral;
        match direction {
            DrivingDirection::Upper => (self.sim.config.section_length - s + length / 2.0, y),
            DrivingDirection::Lower => (s - length / 2.0, y),
        }
    }

    /// The inverse of [`Self::image_centre`]: `(s, lateral)` of a box centre `(x, y)`.
    pub fn road_position(
        &self,
        direction: DrivingDirection,
        (x, y): (f64, f64),
        length: f64,
    ) -> (f64, f64) {
        let lateral = direction_sign(direction) * y;
        match direction {
            DrivingDirection::Upper => (self.sim.config.section_length - x + length / 2.0, lateral),
            DrivingDirection::Lower => (x + length / 2.0, lateral),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three 4 m lanes from lateral 10 to 22: lane 0 is 10-14, lane 1 14-18, lane 2 18-22.
    const EDGES: [f64; 4] = [10.0, 14.0, 18.0, 22.0];

    #[test]
    fn a_box_occupies_the_lanes_it_overlaps() {
        // Centred in lane 1, 2 m wide: 15-17.
        assert_eq!(overlapped_lanes(&EDGES, 16.0, 2.0), 1..2);
        // 13.1-15.1 reaches over the marking at 14.
        assert_eq!(overlapped_lanes(&EDGES, 14.1, 2.0), 0..2);
        // 12-14 touches the marking only.
        assert_eq!(overlapped_lanes(&EDGES, 13.0, 2.0), 0..1);
        // On the marking at 18, and a wide box over all three lanes.
        assert_eq!(overlapped_lanes(&EDGES, 18.0, 2.0), 1..3);
        assert_eq!(overlapped_lanes(&EDGES, 16.0, 9.0), 0..3);
        // Half off the road on the left, wholly off it on the right.
        assert_eq!(overlapped_lanes(&EDGES, 22.0, 2.0), 2..3);
        assert!(overlapped_lanes(&EDGES, 5.0, 2.0).is_empty());
        assert!(overlapped_lanes(&EDGES, 30.0, 2.0).is_empty());
    }

    #[test]
    fn the_lane_of_a_centre_is_clamped_to_the_road() {
        assert_eq!(lane_at(&EDGES, 11.0), 0);
        assert_eq!(lane_at(&EDGES, 14.0), 1);
        assert_eq!(lane_at(&EDGES, 21.9), 2);
        assert_eq!(lane_at(&EDGES, 40.0), 2);
        assert_eq!(lane_at(&EDGES, -3.0), 0);
    }
}
