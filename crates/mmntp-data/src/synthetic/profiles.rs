//! Traffic profiles: the regimes of real highways as data. A profile is a table of ranges
//! ([`ProfileSpec`]); [`Profile::config`] draws one recording's [`SimulationConfig`] from it
//! with the seed. The simulation itself never asks which profile it runs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Bottleneck, DriverPopulation, SideLane, SideLaneEnd, SimulationConfig};

/// A traffic regime of real highways.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    /// A German motorway without a speed limit, 2-3 lanes, free flow (highD).
    Motorway,
    /// A US freeway: 65 mph limit, 4-6 lanes of 3.3-3.8 m (US-101 in CommonRoad measures 3.3-3.8 m), heavy demand against a bottleneck
    /// downstream of the section, so traffic breaks down into stop-and-go waves (NGSIM US-101).
    UsFreeway,
    /// An on-ramp whose vehicles enter on an acceleration lane and must merge before it ends.
    OnRamp,
    /// An off-ramp: an auxiliary lane opens beside the outer lane and diverges further on;
    /// some vehicles move into it and leave.
    OffRamp,
    /// The outer lane ends inside the section; its vehicles must merge.
    LaneDrop,
}

/// Every profile, in the order `mixed` cycles through them (the US regimes first: they are
/// what the real test data has).
pub const PROFILES: [Profile; 5] = [
    Profile::UsFreeway,
    Profile::OnRamp,
    Profile::OffRamp,
    Profile::LaneDrop,
    Profile::Motorway,
];

/// 65 mph in m/s.
const MPH_65: f64 = 29.0576;

/// One profile's parameters: each recording draws uniformly from the ranges.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileSpec {
    /// Main lanes per carriageway, inclusive range.
    pub lanes: (usize, usize),
    pub lane_width: (f64, f64),
    /// Arrivals per hour per main lane (the carriageway's flow is this times the lanes).
    pub flow_per_lane: (f64, f64),
    pub truck_share: f64,
    pub speed_limit: Option<f64>,
    /// Output frame rates, one drawn per recording.
    pub frame_rates: &'static [f64],
    pub cars: DriverPopulation,
    pub trucks: DriverPopulation,
    pub side_lane: Option<SideLaneSpec>,
    pub bottleneck: Option<BottleneckSpec>,
    pub warm_up_seconds: f64,
    pub exit_length: f64,
    /// Position jitter std (m), its correlation time (s) and the relative box-size noise.
    pub position_noise: (f64, f64),
    /// Acceleration noise std (m/s^2), see [`SimulationConfig::acceleration_noise_std`].
    pub acceleration_noise: (f64, f64),
    pub noise_correlation_time: (f64, f64),
    pub box_noise: f64,
    /// Driver noise std (m/s^2) and correlation time (s) ranges, see
    /// [`SimulationConfig::driver_noise`].
    pub driver_noise: (f64, f64),
    pub driver_noise_time: (f64, f64),
}

/// Ranges of a [`SideLane`]; `None` start = from the road's entry.
#[derive(Debug, Clone, PartialEq)]
pub struct SideLaneSpec {
    pub start: Option<(f64, f64)>,
    pub end: (f64, f64),
    pub end_kind: SideLaneEnd,
    pub ramp_flow: (f64, f64),
    pub through_traffic: bool,
    pub exit_share: (f64, f64),
}

/// Ranges of a [`Bottleneck`] placed `offset` beyond the section's downstream edge.
#[derive(Debug, Clone, PartialEq)]
pub struct BottleneckSpec {
    pub offset: (f64, f64),
    pub length: (f64, f64),
    pub time_gap_factor: (f64, f64),
    pub desired_speed_factor: (f64, f64),
}

/// US drivers: desired speeds around the limit, no keep-right rule (a tiny bias only
/// breaks ties), passing on both sides, a wider spread of time gaps and accelerations.
fn us_cars() -> DriverPopulation {
    DriverPopulation {
        length: (3.8, 5.4),
        width: (1.7, 2.1),
        desired_speed_mean: 30.5,
        desired_speed_std: 3.0,
        desired_speed_range: (22.0, 38.0),
        time_gap: (1.0, 1.9),
        max_acceleration: (0.8, 1.6),
        comfortable_deceleration: (1.5, 2.5),
        jam_distance: (1.5, 2.5),
        politeness: (0.0, 0.6),
        keep_right_bias: 0.05,
        lane_change_threshold: 0.2,
    }
}

fn us_trucks() -> DriverPopulation {
    DriverPopulation {
        desired_speed_mean: 26.0,
        desired_speed_std: 1.5,
        desired_speed_range: (22.0, 29.0),
        keep_right_bias: 0.3,
        ..DriverPopulation::trucks()
    }
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

impl Profile {
    /// The name used on the command line and in the meta file.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Motorway => "motorway",
            Profile::UsFreeway => "us-freeway",
            Profile::OnRamp => "on-ramp",
            Profile::OffRamp => "off-ramp",
            Profile::LaneDrop => "lane-drop",
        }
    }

    pub fn parse(name: &str) -> Option<Profile> {
        PROFILES.into_iter().find(|p| p.name() == name)
    }

    /// The profile's ranges.
    pub fn spec(self) -> ProfileSpec {
        let us = ProfileSpec {
            lanes: (4, 6),
            lane_width: (3.3, 3.8),
            flow_per_lane: (1000.0, 1500.0),
            truck_share: 0.06,
            speed_limit: Some(MPH_65),
            frame_rates: &[10.0, 25.0],
            cars: us_cars(),
            trucks: us_trucks(),
            side_lane: None,
            bottleneck: None,
            warm_up_seconds: 60.0,
            exit_length: 100.0,
            position_noise: (0.05, 0.25),
            acceleration_noise: (0.3, 1.5),
            noise_correlation_time: (0.2, 1.0),
            box_noise: 0.04,
            driver_noise: (0.5, 1.0),
            driver_noise_time: (0.5, 2.0),
        };
        match self {
            Profile::Motorway => ProfileSpec {
                lanes: (2, 3),
                lane_width: (3.5, 4.0),
                flow_per_lane: (400.0, 800.0),
                truck_share: 0.15,
                speed_limit: None,
                frame_rates: &[25.0],
                cars: DriverPopulation::cars(),
                trucks: DriverPopulation::trucks(),
                position_noise: (0.0, 0.08),
                acceleration_noise: (0.0, 0.5),
                noise_correlation_time: (0.1, 0.5),
                box_noise: 0.02,
                driver_noise: (0.1, 0.3),
                ..us
            },
            Profile::UsFreeway => ProfileSpec {
                // Sluggish acceleration, as in IDM's string-unstable regime.
                cars: DriverPopulation {
                    max_acceleration: (0.4, 0.9),
                    ..us_cars()
                },
                flow_per_lane: (1800.0, 2200.0),
                bottleneck: Some(BottleneckSpec {
                    offset: (60.0, 120.0),
                    length: (200.0, 300.0),
                    time_gap_factor: (1.1, 1.35),
                    desired_speed_factor: (0.75, 0.9),
                }),
                warm_up_seconds: 240.0,
                exit_length: 450.0,
                ..us
            },
            Profile::OnRamp => ProfileSpec {
                lanes: (2, 4),
                flow_per_lane: (800.0, 1300.0),
                side_lane: Some(SideLaneSpec {
                    start: None,
                    end: (180.0, 300.0),
                    end_kind: SideLaneEnd::Merge,
                    ramp_flow: (300.0, 700.0),
                    through_traffic: false,
                    exit_share: (0.0, 0.0),
                }),
                ..us
            },
            Profile::OffRamp => ProfileSpec {
                lanes: (3, 5),
                flow_per_lane: (900.0, 1500.0),
                side_lane: Some(SideLaneSpec {
                    start: Some((40.0, 120.0)),
                    end: (300.0, 390.0),
                    end_kind: SideLaneEnd::Diverge,
                    ramp_flow: (0.0, 0.0),
                    through_traffic: false,
                    exit_share: (0.15, 0.3),
                }),
                ..us
            },
            Profile::LaneDrop => ProfileSpec {
                lanes: (2, 4),
                flow_per_lane: (600.0, 1000.0),
                side_lane: Some(SideLaneSpec {
                    start: None,
                    end: (200.0, 320.0),
                    end_kind: SideLaneEnd::Merge,
                    ramp_flow: (0.0, 0.0),
                    through_traffic: true,
                    exit_share: (0.0, 0.0),
                }),
                ..us
            },
        }
    }

    /// One recording's configuration drawn from the profile's ranges with `seed` (its own
    /// random stream, so `seed` also drives the traffic as in any config).
    pub fn config(self, seed: u64, minutes: f64) -> SimulationConfig {
        self.spec().draw(self, seed, minutes)
    }
}

impl ProfileSpec {
    fn draw(&self, profile: Profile, seed: u64, minutes: f64) -> SimulationConfig {
        let base = SimulationConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(2);
        let lanes = rng.gen_range(self.lanes.0..=self.lanes.1);
        // Widths on a centimetre grid, as highD's markings are written.
        let lane_width = (uniform(&mut rng, self.lane_width) * 100.0).round() / 100.0;
        let flow_lanes =
            lanes + usize::from(self.side_lane.as_ref().is_some_and(|s| s.through_traffic));
        let flow_per_direction = uniform(&mut rng, self.flow_per_lane) * flow_lanes as f64;
        let frame_rate = self.frame_rates[rng.gen_range(0..self.frame_rates.len())];
        let side_lane = self.side_lane.as_ref().map(|s| SideLane {
            start: s
                .start
                .map_or(-base.entry_length, |range| uniform(&mut rng, range).round()),
            end: uniform(&mut rng, s.end).round(),
            end_kind: s.end_kind,
            ramp_flow: uniform(&mut rng, s.ramp_flow),
            through_traffic: s.through_traffic,
            exit_share: uniform(&mut rng, s.exit_share),
        });
        let bottlenecks = self
            .bottleneck
            .iter()
            .map(|b| {
                let start = base.section_length + uniform(&mut rng, b.offset);
                Bottleneck {
                    start,
                    end: start + uniform(&mut rng, b.length),
                    time_gap_factor: uniform(&mut rng, b.time_gap_factor),
                    desired_speed_factor: uniform(&mut rng, b.desired_speed_factor),
                }
            })
            .collect();
        let noise_std = uniform(&mut rng, self.position_noise);
        let noise_correlation_time = uniform(&mut rng, self.noise_correlation_time);
        let acceleration_noise_std = uniform(&mut rng, self.acceleration_noise);
        let driver_noise = (
            uniform(&mut rng, self.driver_noise),
            uniform(&mut rng, self.driver_noise_time),
        );
        SimulationConfig {
            profile,
            seed,
            minutes,
            lanes_per_direction: lanes,
            frame_rate,
            side_lane,
            bottlenecks,
            flow_per_direction,
            truck_share: self.truck_share,
            noise_std,
            acceleration_noise_std,
            noise_correlation_time,
            box_noise_std: self.box_noise,
            driver_noise,
            lane_width,
            speed_limit: self.speed_limit,
            warm_up_seconds: self.warm_up_seconds,
            exit_length: self.exit_length,
            cars: self.cars.clone(),
            trucks: self.trucks.clone(),
            ..base
        }
    }
}
