//! The synthetic highway: a seeded microscopic traffic simulation that produces highD-like
//! recordings, so every part of mmntp runs with no dataset download (SPEC section 6).
//!
//! A straight road of `lanes_per_direction` lanes on each of two carriageways, laid out like
//! highD (image axes, direction 1 on the upper carriageway towards `-x`, direction 2 on the
//! lower one towards `+x`). Vehicles arrive at the upstream end of each carriageway as a
//! Poisson stream at the configured flow and are inserted only where the gap is safe; they
//! follow their leaders with the Intelligent Driver Model (Treiber, Hennecke, Helbing 2000),
//! change lanes by MOBIL (Kesting, Treiber, Helbing 2007) with a keep-right bias, each driver
//! with their own desired speed, time gap, accelerations and politeness, and move sideways
//! along a minimum-jerk (quintic) profile lasting a few seconds. The road is simulated a
//! little beyond the recorded section at both ends, the way a drone sees a piece of a longer
//! motorway. Lane ids are computed per frame from the box centres and the eight neighbour
//! ids by [`crate::fill_neighbours`] (highD's definitions, shared with the other readers).
//! The model and its parameters are described in the crate
//! README.
//!
//! [`LiveSimulation`] runs the same simulation frame by frame, with one vehicle a caller may
//! drive while the others react to it (closed-loop planning); [`simulate`] is that stepping
//! taken to the end. [`find_lane_change_episodes`] picks the planning episodes out of a
//! recording.
//!
//! ```
//! use mmntp_data::synthetic::{lane_changes_per_direction, overlapping_boxes};
//! use mmntp_data::{simulate, SimulationConfig};
//!
//! let config = SimulationConfig { minutes: 0.5, seed: 3, ..SimulationConfig::default() };
//! let synthetic = simulate(&config, "01").unwrap();
//! assert_eq!(synthetic.recording.frame_rate, 25.0);
//! assert!(overlapping_boxes(&synthetic.recording).is_empty());
//! let [upper, lower] = lane_changes_per_direction(&synthetic.recording);
//! assert!(upper + lower > 0);
//! ```

mod episodes;
mod labels;
mod profiles;
mod traffic;

pub use episodes::{find_lane_change_episodes, Episode, EpisodeConfig, EpisodeKind};
pub use profiles::{BottleneckSpec, Profile, ProfileSpec, SideLaneSpec, PROFILES};
pub use traffic::{ExternalState, LiveSimulation, LiveVehicle, DEFAULT_HISTORY_SECONDS};

use std::path::Path;

use crate::error::{DataError, Result};
use crate::highd::{write_highd, HighdPaths, HighdRecordingMeta};
use crate::recording::{DrivingDirection, Recording};

/// One vehicle type's population: every driver draws each parameter uniformly from its
/// `(low, high)` range, except the desired speed, which is normal and then clipped.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverPopulation {
    /// Box extent along the road, m.
    pub length: (f64, f64),
    /// Box extent across the road, m.
    pub width: (f64, f64),
    /// IDM desired speed `v0`: mean and standard deviation (m/s), clipped to `desired_speed_range`.
    pub desired_speed_mean: f64,
    pub desired_speed_std: f64,
    pub desired_speed_range: (f64, f64),
    /// IDM safe time gap `T`, s.
    pub time_gap: (f64, f64),
    /// IDM maximum acceleration `a`, m/s².
    pub max_acceleration: (f64, f64),
    /// IDM comfortable deceleration `b`, m/s².
    pub comfortable_deceleration: (f64, f64),
    /// IDM jam distance `s0`, m.
    pub jam_distance: (f64, f64),
    /// MOBIL politeness `p` (0 = selfish, 1 = weighs others' gain like its own).
    pub politeness: (f64, f64),
    /// MOBIL keep-right bias `a_bias`, m/s²: added to the incentive of a change to the
    /// right and subtracted from one to the left (European rules).
    pub keep_right_bias: f64,
    /// MOBIL switching threshold `Δa_th`, m/s².
    pub lane_change_threshold: f64,
}

impl DriverPopulation {
    /// Passenger cars on a German motorway without a speed limit.
    pub fn cars() -> Self {
        DriverPopulation {
            length: (3.8, 5.2),
            width: (1.7, 2.05),
            desired_speed_mean: 34.0,
            desired_speed_std: 4.5,
            desired_speed_range: (24.0, 46.0),
            time_gap: (0.9, 1.6),
            max_acceleration: (1.0, 2.0),
            comfortable_deceleration: (1.5, 2.5),
            jam_distance: (1.5, 2.5),
            politeness: (0.0, 0.5),
            keep_right_bias: 0.3,
            lane_change_threshold: 0.1,
        }
    }

    /// Trucks: about 85 km/h, long, sluggish and polite.
    pub fn trucks() -> Self {
        DriverPopulation {
            length: (10.0, 18.5),
            width: (2.4, 2.55),
            desired_speed_mean: 24.0,
            desired_speed_std: 1.2,
            desired_speed_range: (21.5, 26.5),
            time_gap: (1.4, 2.0),
            max_acceleration: (0.4, 0.8),
            comfortable_deceleration: (1.0, 2.0),
            jam_distance: (2.0, 3.0),
            politeness: (0.3, 1.0),
            keep_right_bias: 0.6,
            lane_change_threshold: 0.2,
        }
    }
}

/// How the extra lane beside the outer (rightmost) main lane ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SideLaneEnd {
    /// The lane ends and its vehicles must merge left before `end` (an on-ramp's
    /// acceleration lane, a lane drop).
    Merge,
    /// The lane diverges from the road at `end` (an off-ramp): vehicles in it leave there.
    Diverge,
}

/// An extra lane to the right of the main lanes that exists only over `start..end`
/// (along the direction of travel, `0` = the recorded section's upstream edge, so a negative
/// `start` reaches upstream of the section). It is lane 0 counted from the right; the main
/// lanes are then 1 to `lanes_per_direction`. In the written highD files its markings are
/// part of the carriageway's markings (highD markings are global), see the crate README.
#[derive(Debug, Clone, PartialEq)]
pub struct SideLane {
    pub start: f64,
    pub end: f64,
    pub end_kind: SideLaneEnd,
    /// Arrivals per hour that enter the road on this lane at `start` (an on-ramp's traffic).
    pub ramp_flow: f64,
    /// Whether ordinary arrivals may be inserted into it at the upstream end (a lane drop:
    /// the lane carries through traffic until it ends).
    pub through_traffic: bool,
    /// Fraction of ordinary arrivals heading for the diverge ([`SideLaneEnd::Diverge`]).
    pub exit_share: f64,
}

/// A stretch of road where drivers keep longer gaps and drive slower (a flow-conserving
/// bottleneck in the sense of Treiber and Kesting: curve, grade, a merge beyond the
/// section). With demand above its capacity traffic breaks down upstream of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Bottleneck {
    /// Along the direction of travel, section coordinates, m.
    pub start: f64,
    pub end: f64,
    /// IDM time gaps are multiplied by this inside.
    pub time_gap_factor: f64,
    /// IDM desired speeds are multiplied by this inside.
    pub desired_speed_factor: f64,
}

/// What a video-tracked dataset adds to the true motion: position jitter, box-size errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasurementNoise {
    /// Standard deviation of the jitter on the written box centre's `x` and `y`, m (0 = none).
    pub position_std: f64,
    /// Correlation time of the jitter, s: a first-order autoregressive process with
    /// `rho = exp(-dt / tau)` per frame; 0 = white noise.
    pub correlation_time: f64,
    /// Relative standard deviation of each track's written box length and width (highD has
    /// one box size per track), e.g. 0.03 = 3 %; 0 = exact.
    pub box_std: f64,
}

impl MeasurementNoise {
    pub const NONE: MeasurementNoise = MeasurementNoise {
        position_std: 0.0,
        correlation_time: 0.0,
        box_std: 0.0,
    };
}

/// Everything that defines a synthetic recording; same config (seed included), same output.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationConfig {
    /// The traffic profile this config was drawn from (a label for the meta; the behaviour
    /// is in the other fields). See [`Profile::config`].
    pub profile: Profile,
    pub seed: u64,
    /// Recorded duration, minutes (after the warm-up).
    pub minutes: f64,
    /// Main lanes on each carriageway (1-6), not counting `side_lane`.
    pub lanes_per_direction: usize,
    /// Frames per second of the output (25 = highD, 10 = NGSIM). The integration step is
    /// the frame period divided into as many sub-steps as keep it at most 0.05 s.
    pub frame_rate: f64,
    /// An on-ramp's acceleration lane, an off-ramp's auxiliary lane or a lane that ends.
    pub side_lane: Option<SideLane>,
    /// Bottlenecks anywhere on the simulated road (usually beyond the section, so the
    /// section records the congestion upstream of them).
    pub bottlenecks: Vec<Bottleneck>,
    /// Length of the recorded section along x, m (highD: about 420).
    pub section_length: f64,
    /// Arrivals per hour on each carriageway.
    pub flow_per_direction: f64,
    /// Fraction of arrivals that are trucks.
    pub truck_share: f64,
    /// Standard deviation of Gaussian noise added to the written `x` and `y`, m (0 = none).
    /// Velocities, lane ids and neighbours stay noise-free, as highD's smoothed columns are.
    pub noise_std: f64,
    /// Standard deviation of the noise on the written `xAcceleration` and `yAcceleration`,
    /// m/s^2 (0 = none), with the jitter's correlation time: accelerations differentiated from
    /// tracked positions are rough (real US-101 in CommonRoad: 1.6 m/s^2 longitudinal and
    /// 1.0 m/s^2 lateral spread, against 0.7 and 0.25 in the noise-free simulation).
    pub acceleration_noise_std: f64,
    /// Correlation time of that noise, s (0 = white), see [`MeasurementNoise`].
    pub noise_correlation_time: f64,
    /// Relative noise on each track's written box length and width (0 = exact).
    pub box_noise_std: f64,
    /// Driver noise: a first-order autoregressive perturbation of each driver's IDM
    /// acceleration, m/s^2 (0 = the deterministic IDM), with its correlation time in s. Unlike
    /// the measurement noise it changes the motion: people do not hold an acceleration the way
    /// IDM does, so a recent trend says less about the next seconds (stochastic car-following
    /// in the sense of Treiber and Kesting, "Traffic Flow Dynamics", 2013, section 12.4).
    pub driver_noise: (f64, f64),
    /// Duration of a lane change, s: each driver draws theirs uniformly from this range.
    pub lane_change_duration: (f64, f64),
    /// Lane width, m (the markings are equally spaced).
    pub lane_width: f64,
    /// A posted limit in m/s caps every desired speed; `None` = no limit (most of highD).
    pub speed_limit: Option<f64>,
    /// Simulated seconds before recording starts, so the section is full at frame 1.
    pub warm_up_seconds: f64,
    /// Road simulated upstream / downstream of the recorded section, m.
    pub entry_length: f64,
    pub exit_length: f64,
    /// MOBIL safety criterion: the new follower may be made to brake at most this hard, m/s².
    pub safe_deceleration: f64,
    pub cars: DriverPopulation,
    pub trucks: DriverPopulation,
}

impl Default for SimulationConfig {
    /// About highD's size: 20 minutes, 3 lanes each way, ~1,000 vehicles.
    fn default() -> Self {
        SimulationConfig {
            profile: Profile::Motorway,
            seed: 1,
            minutes: 20.0,
            lanes_per_direction: 3,
            frame_rate: 25.0,
            side_lane: None,
            bottlenecks: Vec::new(),
            section_length: 420.0,
            flow_per_direction: 1500.0,
            truck_share: 0.15,
            noise_std: 0.0,
            acceleration_noise_std: 0.0,
            driver_noise: (0.0, 1.0),
            noise_correlation_time: 0.0,
            box_noise_std: 0.0,
            lane_change_duration: (3.0, 7.0),
            lane_width: 4.0,
            speed_limit: None,
            warm_up_seconds: 60.0,
            entry_length: 40.0,
            exit_length: 100.0,
            safe_deceleration: 4.0,
            cars: DriverPopulation::cars(),
            trucks: DriverPopulation::trucks(),
        }
    }
}

/// y of the upper carriageway's first (top) marking, m, as in highD's images.
const FIRST_MARKING_Y: f64 = 8.5;
/// Gap between the two carriageways' innermost markings, m.
const MEDIAN_WIDTH: f64 = 3.5;

impl SimulationConfig {
    /// Lanes on each carriageway including the side lane.
    pub fn total_lanes(&self) -> usize {
        self.lanes_per_direction + usize::from(self.side_lane.is_some())
    }

    /// Lane markings (upper, lower), top to bottom: e.g. `8.5;12.5;16.5;20.5` and
    /// `24;28;32;36` for 3 lanes of 4 m. A side lane adds one lane at the outer edge of each
    /// carriageway (the top of the upper one, the bottom of the lower one).
    pub fn lane_markings(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.total_lanes();
        let upper: Vec<f64> = (0..=n)
            .map(|i| FIRST_MARKING_Y + i as f64 * self.lane_width)
            .collect();
        let lower_start = upper[n] + MEDIAN_WIDTH;
        let lower = (0..=n)
            .map(|i| lower_start + i as f64 * self.lane_width)
            .collect();
        (upper, lower)
    }

    /// This config with the measurement noise off (position, acceleration and box-size
    /// noise): the same traffic, recorded exactly, as [`LiveSimulation`] records it and as
    /// [`find_lane_change_episodes`] needs it.
    pub fn without_measurement_noise(&self) -> SimulationConfig {
        SimulationConfig {
            noise_std: 0.0,
            acceleration_noise_std: 0.0,
            box_noise_std: 0.0,
            ..self.clone()
        }
    }

    fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, message: String| Err(DataError::Config { field, message });
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.minutes) || self.minutes > 24.0 * 60.0 {
            return bad("minutes", format!("{} is not in (0, 1440]", self.minutes));
        }
        if !(1..=6).contains(&self.lanes_per_direction) {
            return bad(
                "lanes_per_direction",
                format!("{} is not in 1..=6", self.lanes_per_direction),
            );
        }
        if !(self.frame_rate.is_finite() && (1.0..=100.0).contains(&self.frame_rate)) {
            return bad(
                "frame_rate",
                format!("{} Hz is not in [1, 100]", self.frame_rate),
            );
        }
        if let Some(side) = &self.side_lane {
            let finite = side.start.is_finite() && side.end.is_finite();
            if !(finite && side.start + 50.0 <= side.end) {
                return bad(
                    "side_lane",
                    format!(
                        "start {} m and end {} m must be finite and at least 50 m apart",
                        side.start, side.end
                    ),
                );
            }
            if !(side.ramp_flow.is_finite() && (0.0..=5000.0).contains(&side.ramp_flow)) {
                return bad(
                    "side_lane",
                    format!("ramp flow {} veh/h is not in [0, 5000]", side.ramp_flow),
                );
            }
            if !(0.0..=1.0).contains(&side.exit_share) {
                return bad(
                    "side_lane",
                    format!("exit share {} is not a fraction", side.exit_share),
                );
            }
            if side.ramp_flow > 0.0 && side.start > 0.0 {
                return bad(
                    "side_lane",
                    "ramp vehicles enter upstream of the section: start must be <= 0".into(),
                );
            }
            if side.through_traffic && side.start > -self.entry_length {
                return bad(
                    "side_lane",
                    "a lane with through traffic must start at or before the road's entry".into(),
                );
            }
        }
        for b in &self.bottlenecks {
            let ok = b.start.is_finite()
                && b.end.is_finite()
                && b.start < b.end
                && b.time_gap_factor.is_finite()
                && (0.5..=5.0).contains(&b.time_gap_factor)
                && b.desired_speed_factor.is_finite()
                && (0.1..=2.0).contains(&b.desired_speed_factor);
            if !ok {
                return bad(
                    "bottlenecks",
                    format!("{b:?}: need start < end, factors in [0.5, 5] and [0.1, 2]"),
                );
            }
        }
        if !(self.noise_correlation_time.is_finite() && self.noise_correlation_time >= 0.0) {
            return bad(
                "noise_correlation_time",
                format!("{} s is negative", self.noise_correlation_time),
            );
        }
        if !(self.box_noise_std.is_finite() && (0.0..=0.2).contains(&self.box_noise_std)) {
            return bad(
                "box_noise_std",
                format!("{} is not in [0, 0.2]", self.box_noise_std),
            );
        }
        if !(self.section_length.is_finite() && (50.0..=10_000.0).contains(&self.section_length)) {
            return bad(
                "section_length",
                format!("{} m is not in [50, 10000]", self.section_length),
            );
        }
        if !positive(self.flow_per_direction) || self.flow_per_direction > 20_000.0 {
            return bad(
                "flow_per_direction",
                format!("{} veh/h is not in (0, 20000]", self.flow_per_direction),
            );
        }
        if !(0.0..=1.0).contains(&self.truck_share) {
            return bad(
                "truck_share",
                format!("{} is not a fraction", self.truck_share),
            );
        }
        if !(self.noise_std.is_finite() && self.noise_std >= 0.0) {
            return bad(
                "noise_std",
                format!("{} is not a standard deviation", self.noise_std),
            );
        }
        let (driver_std, driver_time) = self.driver_noise;
        if !(driver_std.is_finite()
            && driver_std >= 0.0
            && driver_time.is_finite()
            && driver_time > 0.0)
        {
            return bad(
                "driver_noise",
                format!(
                    "({driver_std}, {driver_time}) must be a standard deviation >= 0 and a correlation time > 0"
                ),
            );
        }
        if !(self.acceleration_noise_std.is_finite() && self.acceleration_noise_std >= 0.0) {
            return bad(
                "acceleration_noise_std",
                format!(
                    "{} is not a standard deviation",
                    self.acceleration_noise_std
                ),
            );
        }
        let (lo, hi) = self.lane_change_duration;
        if !(lo.is_finite() && hi.is_finite() && 0.5 <= lo && lo <= hi) {
            return bad(
                "lane_change_duration",
                format!("({lo}, {hi}) is not a range of at least 0.5 s"),
            );
        }
        if let Some(limit) = self.speed_limit {
            if !positive(limit) {
                return bad("speed_limit", format!("{limit} m/s is not positive"));
            }
        }
        for (field, v) in [
            ("warm_up_seconds", self.warm_up_seconds),
            ("entry_length", self.entry_length),
            ("exit_length", self.exit_length),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("{v} is negative"));
            }
        }
        if !positive(self.safe_deceleration) {
            return bad(
                "safe_deceleration",
                format!("{} is not positive", self.safe_deceleration),
            );
        }
        for (field, p) in [("cars", &self.cars), ("trucks", &self.trucks)] {
            let ranges = [
                p.length,
                p.width,
                p.desired_speed_range,
                p.time_gap,
                p.max_acceleration,
                p.comfortable_deceleration,
                p.jam_distance,
            ];
            if ranges
                .iter()
                .any(|&(lo, hi)| !(positive(lo) && lo <= hi && hi.is_finite()))
            {
                return bad(
                    field,
                    "every range must be (low, high) with 0 < low <= high".into(),
                );
            }
            let (plo, phi) = p.politeness;
            if !(0.0 <= plo && plo <= phi && phi <= 2.0) {
                return bad(
                    field,
                    format!("politeness ({plo}, {phi}) is not a range in [0, 2]"),
                );
            }
            if !(positive(p.desired_speed_mean)
                && p.desired_speed_std.is_finite()
                && p.desired_speed_std >= 0.0)
            {
                return bad(
                    field,
                    "desired speed mean must be positive and std non-negative".into(),
                );
            }
            if !(p.keep_right_bias.is_finite() && p.lane_change_threshold.is_finite()) {
                return bad(field, "keep-right bias and threshold must be finite".into());
            }
            // Side by side in adjacent lanes, boxes must not touch even with a lateral offset
            // (two of the widest vehicles need `width + 2 * offset`; 0.3 m more to spare).
            if p.width.1 + 2.0 * traffic::MAX_LANE_OFFSET + 0.3 > self.lane_width {
                return bad(
                    "lane_width",
                    format!(
                        "{} m lanes are too narrow for {field} {} m wide",
                        self.lane_width, p.width.1
                    ),
                );
            }
        }
        Ok(())
    }
}

/// Counters of what happened in the simulation, for reports and checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimulationStats {
    /// Vehicles inserted, indexed `[upper, lower]`.
    pub vehicles_inserted: [usize; 2],
    /// Arrivals given up because the entry stayed blocked (the flow exceeded capacity).
    pub arrivals_dropped: [usize; 2],
    /// Lane changes started anywhere on the simulated road (including outside the section).
    pub lane_changes_started: [usize; 2],
    /// Times the integrator had to stop a vehicle from running into its leader. IDM keeps
    /// this at zero in normal traffic; anything else means the parameters are extreme.
    pub emergency_stops: usize,
    /// Vehicles that left the road by an off-ramp (both carriageways).
    pub vehicles_exited: usize,
}

/// A simulated recording with the metadata the highD writer needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticRecording {
    pub recording: Recording,
    pub meta: HighdRecordingMeta,
    pub stats: SimulationStats,
}

/// Runs the simulation; the recording is called `name` (the highD file prefix, e.g. `"01"`).
pub fn simulate(config: &SimulationConfig, name: &str) -> Result<SyntheticRecording> {
    config.validate()?;
    let (recording, stats) = traffic::run(config, name);
    Ok(SyntheticRecording {
        recording,
        meta: HighdRecordingMeta {
            speed_limit: config.speed_limit,
            ..HighdRecordingMeta::default()
        },
        stats,
    })
}

/// The column `write_synthetic` appends to `XX_recordingMeta.csv`: the profile's name.
/// highD readers read columns by name, so they ignore it.
pub const PROFILE_COLUMN: &str = "profile";

/// Simulates and writes the recording in highD format into `dir` as `<name>_*.csv`, with a
/// [`PROFILE_COLUMN`] in the recording meta naming `config.profile`.
pub fn write_synthetic(
    dir: impl AsRef<Path>,
    name: &str,
    config: &SimulationConfig,
) -> Result<(SyntheticRecording, HighdPaths)> {
    let synthetic = simulate(config, name)?;
    let paths = write_highd(dir, &synthetic.recording, &synthetic.meta)?;
    append_meta_column(&paths.recording_meta, PROFILE_COLUMN, config.profile.name())?;
    Ok((synthetic, paths))
}

/// Adds one column to a one-row highD meta file, atomically (temp file + rename).
fn append_meta_column(path: &Path, column: &str, value: &str) -> Result<()> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let text = std::fs::read_to_string(path).map_err(io)?;
    let mut lines = text.lines();
    let (Some(header), Some(row)) = (lines.next(), lines.next()) else {
        return Err(DataError::Inconsistent {
            path: path.to_path_buf(),
            message: "a recordingMeta file needs a header and one row".into(),
        });
    };
    mmntp_io::write_file(
        path,
        format!("{header},{column}\n{row},{value}\n").as_bytes(),
    )
    .map_err(io)?;
    Ok(())
}

/// The profile named in a synthetic recording's meta file (`None` for other highD files).
pub fn recorded_profile(recording_meta: impl AsRef<Path>) -> Result<Option<Profile>> {
    let path = recording_meta.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = text.lines();
    let (Some(header), Some(row)) = (lines.next(), lines.next()) else {
        return Ok(None);
    };
    let Some(i) = header.split(',').position(|h| h.trim() == PROFILE_COLUMN) else {
        return Ok(None);
    };
    Ok(row.split(',').nth(i).and_then(|v| Profile::parse(v.trim())))
}

/// Lane changes in a recording, counted as changes of `laneId` between consecutive frames,
/// indexed `[upper, lower]` (driving directions 1 and 2).
pub fn lane_changes_per_direction(recording: &Recording) -> [usize; 2] {
    let mut counts = [0; 2];
    for t in &recording.tracks {
        let changes = t.lane_id.windows(2).filter(|w| w[0] != w[1]).count();
        counts[usize::from(t.direction == DrivingDirection::Lower)] += changes;
    }
    counts
}

/// Two boxes that overlap in the same frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Overlap {
    pub frame: i64,
    pub first: u32,
    pub second: u32,
}

/// Every pair of boxes that overlap (in both x and y) in some frame: a collision, or two
/// vehicles drawn on top of each other. Checked on the boxes themselves, so a vehicle in
/// the middle of a lane change is checked against both lanes it spans.
pub fn overlapping_boxes(recording: &Recording) -> Vec<Overlap> {
    let mut by_frame: Vec<(i64, usize, usize)> = recording
        .tracks
        .iter()
        .enumerate()
        .flat_map(|(t, track)| (0..track.len()).map(move |r| (track.frame[r], t, r)))
        .collect();
    by_frame.sort_unstable();
    let mut overlaps = Vec::new();
    for frame in by_frame.chunk_by(|a, b| a.0 == b.0) {
        for (i, &(f, ta, ra)) in frame.iter().enumerate() {
            let a = &recording.tracks[ta];
            for &(_, tb, rb) in &frame[i + 1..] {
                let b = &recording.tracks[tb];
                let x_overlap = a.x[ra] < b.x[rb] + b.length && b.x[rb] < a.x[ra] + a.length;
                let y_overlap = a.y[ra] < b.y[rb] + b.width && b.y[rb] < a.y[ra] + a.width;
                if x_overlap && y_overlap {
                    overlaps.push(Overlap {
                        frame: f,
                        first: a.id.min(b.id),
                        second: a.id.max(b.id),
                    });
                }
            }
        }
    }
    overlaps
}
