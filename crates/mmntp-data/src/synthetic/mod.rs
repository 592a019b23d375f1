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

mod labels;
mod traffic;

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

/// Everything that defines a synthetic recording; same config (seed included), same output.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationConfig {
    pub seed: u64,
    /// Recorded duration, minutes (after the warm-up).
    pub minutes: f64,
    /// Lanes on each carriageway (1-5).
    pub lanes_per_direction: usize,
    /// Length of the recorded section along x, m (highD: about 420).
    pub section_length: f64,
    /// Arrivals per hour on each carriageway.
    pub flow_per_direction: f64,
    /// Fraction of arrivals that are trucks.
    pub truck_share: f64,
    /// Standard deviation of Gaussian noise added to the written `x` and `y`, m (0 = none).
    /// Velocities, accelerations, lane ids and neighbours stay noise-free, as highD's
    /// smoothed columns are.
    pub noise_std: f64,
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
            seed: 1,
            minutes: 20.0,
            lanes_per_direction: 3,
            section_length: 420.0,
            flow_per_direction: 1500.0,
            truck_share: 0.15,
            noise_std: 0.0,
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
    /// Lane markings (upper, lower), top to bottom: e.g. `8.5;12.5;16.5;20.5` and
    /// `24;28;32;36` for 3 lanes of 4 m.
    pub fn lane_markings(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.lanes_per_direction;
        let upper: Vec<f64> = (0..=n)
            .map(|i| FIRST_MARKING_Y + i as f64 * self.lane_width)
            .collect();
        let lower_start = upper[n] + MEDIAN_WIDTH;
        let lower = (0..=n)
            .map(|i| lower_start + i as f64 * self.lane_width)
            .collect();
        (upper, lower)
    }

    fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, message: String| Err(DataError::Config { field, message });
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.minutes) || self.minutes > 24.0 * 60.0 {
            return bad("minutes", format!("{} is not in (0, 1440]", self.minutes));
        }
        if !(1..=5).contains(&self.lanes_per_direction) {
            return bad(
                "lanes_per_direction",
                format!("{} is not in 1..=5", self.lanes_per_direction),
            );
        }
        if !(self.section_length.is_finite() && (50.0..=10_000.0).contains(&self.section_length)) {
            return bad(
                "section_length",
                format!("{} m is not in [50, 10000]", self.section_length),
            );
        }
        if !positive(self.flow_per_direction) || self.flow_per_direction > 10_000.0 {
            return bad(
                "flow_per_direction",
                format!("{} veh/h is not in (0, 10000]", self.flow_per_direction),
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
            // Side by side in adjacent lanes, boxes must not touch even with a lateral offset.
            if p.width.1 + 2.0 * traffic::MAX_LANE_OFFSET + 0.5 > self.lane_width {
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

/// Simulates and writes the recording in highD format into `dir` as `<name>_*.csv`.
pub fn write_synthetic(
    dir: impl AsRef<Path>,
    name: &str,
    config: &SimulationConfig,
) -> Result<(SyntheticRecording, HighdPaths)> {
    let synthetic = simulate(config, name)?;
    let paths = write_highd(dir, &synthetic.recording, &synthetic.meta)?;
    Ok((synthetic, paths))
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
