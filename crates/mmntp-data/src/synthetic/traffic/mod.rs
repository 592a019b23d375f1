//! The simulation loop: arrivals, IDM, MOBIL, lateral motion, recording.
//!
//! Longitudinal positions are `s`, the front bumper along the direction of travel, with the
//! recorded section at `0..section_length`; lanes are counted from the right (`0` = the
//! rightmost, slow lane) because MOBIL's keep-right rule is stated that way. Both are mapped
//! to image coordinates only when a frame is recorded. One vehicle may be driven from outside
//! ([`LiveSimulation`]): it is skipped by IDM, MOBIL and the safety net, and occupies the
//! lanes its box overlaps.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Exp1, StandardNormal};

use super::{DriverPopulation, SideLane, SideLaneEnd, SimulationConfig, SimulationStats};
use crate::recording::{DrivingDirection, Recording, VehicleClass};
use noise::add_measurement_noise;

mod live;
mod mobil;
mod noise;
mod record;

pub use live::{ExternalState, LiveSimulation, LiveVehicle, DEFAULT_HISTORY_SECONDS};

/// Largest lateral offset of a driver's line from the lane centre, m.
pub(super) const MAX_LANE_OFFSET: f64 = 0.2;
/// Longest integration step, s: each frame is split into as many equal sub-steps as keep
/// the step at most this long (25 Hz: one step of 0.04 s; 10 Hz: two of 0.05 s).
const MAX_DT: f64 = 0.05;
/// Ramp vehicles enter the acceleration lane at this fraction of their desired speed.
const RAMP_ENTRY_SPEED_FACTOR: f64 = 0.7;
/// A driver in a lane that ends changes out of it whatever the incentive once the end is
/// closer than this (drawn per driver), m; before, MOBIL decides (the lane end slows them).
const MERGE_LOOKAHEAD: (f64, f64) = (60.0, 220.0);
/// Drivers reconsider their lane this often, s (with a random phase per driver).
const DECISION_INTERVAL: f64 = 1.0;
/// After a lane change a driver waits this long (uniform range, s) before the next one,
/// which keeps MOBIL from flickering between two lanes.
const LANE_CHANGE_COOLDOWN: (f64, f64) = (3.0, 6.0);
/// Arrivals queued at a blocked entry beyond this many are dropped (and counted).
const MAX_PENDING_ARRIVALS: usize = 30;
/// An inserted vehicle may need at most this much braking, m/s².
const INSERTION_DECELERATION: f64 = 0.5;
/// Smallest bumper gap the integrator tolerates before it intervenes, m.
const MIN_GAP: f64 = 0.05;

const DIRECTIONS: [DrivingDirection; 2] = [DrivingDirection::Upper, DrivingDirection::Lower];

/// One driver-vehicle unit's fixed parameters.
#[derive(Debug, Clone)]
struct Driver {
    desired_speed: f64,
    time_gap: f64,
    max_acceleration: f64,
    comfortable_deceleration: f64,
    jam_distance: f64,
    politeness: f64,
    keep_right_bias: f64,
    lane_change_threshold: f64,
    lane_change_duration: f64,
    /// Leftwards offset of the driver's line from the lane centre, m.
    lane_offset: f64,
    /// Heads for the off-ramp (a side lane that diverges).
    exits: bool,
    /// Distance before a lane end at which the merge becomes mandatory, m.
    merge_lookahead: f64,
}

/// Multipliers of the IDM time gap and desired speed at a place on the road.
#[derive(Debug, Clone, Copy)]
struct Zone {
    time_gap: f64,
    desired_speed: f64,
}

const OPEN_ROAD: Zone = Zone {
    time_gap: 1.0,
    desired_speed: 1.0,
};

impl Driver {
    /// IDM acceleration at speed `v` behind `leader = (bumper gap, leader speed)`.
    fn idm(&self, v: f64, leader: Option<(f64, f64)>) -> f64 {
        self.idm_in(OPEN_ROAD, v, leader)
    }

    /// [`Driver::idm`] with the zone's multipliers applied.
    fn idm_in(&self, zone: Zone, v: f64, leader: Option<(f64, f64)>) -> f64 {
        let free = 1.0 - (v / (self.desired_speed * zone.desired_speed)).powi(4);
        let interaction = leader.map_or(0.0, |(gap, leader_speed)| {
            let dynamic = v * self.time_gap * zone.time_gap
                + v * (v - leader_speed)
                    / (2.0 * (self.max_acceleration * self.comfortable_deceleration).sqrt());
            let desired_gap = self.jam_distance + dynamic.max(0.0);
            (desired_gap / gap.max(0.01)).powi(2)
        });
        self.max_acceleration * (free - interaction)
    }
}

#[derive(Debug, Clone, Copy)]
struct LaneChange {
    from: usize,
    to: usize,
    start: f64,
    duration: f64,
}

#[derive(Debug, Clone)]
struct Vehicle {
    direction: usize,
    class: VehicleClass,
    length: f64,
    width: f64,
    driver: Driver,
    /// Front bumper along the direction of travel, m.
    s: f64,
    v: f64,
    a: f64,
    /// Lane from the right; during a change, the lane being left.
    lane: usize,
    change: Option<LaneChange>,
    next_decision: f64,
    /// The vehicle's track id once it has entered the recorded section.
    track: Option<u32>,
    /// The driver noise's current value, m/s^2 (see [`SimulationConfig::driver_noise`]).
    noise: f64,
    /// Lateral motion of the one vehicle driven from outside ([`LiveSimulation::take_over`]);
    /// `None` for every simulated driver.
    driven: Option<live::Driven>,
}

impl Vehicle {
    /// Progress of the current lane change, 0-1 (`None` when not changing).
    fn change_progress(&self, t: f64) -> Option<f64> {
        self.change
            .map(|c| ((t - c.start) / c.duration).clamp(0.0, 1.0))
    }

    fn occupies(&self, lane: usize) -> bool {
        match self.change {
            Some(c) => c.from == lane || c.to == lane,
            None => self.lane == lane,
        }
    }
}

/// A vehicle waiting at the entry for a safe gap.
#[derive(Debug, Clone)]
struct Arrival {
    class: VehicleClass,
    length: f64,
    width: f64,
    driver: Driver,
    /// Lanes to try, most preferred first.
    lanes: Vec<usize>,
}

#[derive(Debug, Clone)]
struct Simulation {
    config: SimulationConfig,
    rng: ChaCha8Rng,
    /// Draws the driver noise only.
    driver_rng: ChaCha8Rng,
    vehicles: Vec<Vehicle>,
    /// `occupancy[direction][lane]`: vehicles occupying the lane, by increasing `s`.
    occupancy: [Vec<Vec<usize>>; 2],
    pending: [VecDeque<Arrival>; 2],
    next_arrival: [f64; 2],
    /// On-ramp arrivals, entering the side lane.
    pending_ramp: [VecDeque<Arrival>; 2],
    next_ramp_arrival: [f64; 2],
    /// Integration step, s.
    dt: f64,
    stats: SimulationStats,
    all_markings: Vec<f64>,
    upper_markings: Vec<f64>,
    lower_markings: Vec<f64>,
    /// `lane_edges[direction]`: the lateral positions (common frame, positive to the left,
    /// see [`crate::features::to_common`]) of the lane boundaries, ascending, so lane `r`
    /// (from the right) lies between entries `r` and `r + 1`.
    lane_edges: [Vec<f64>; 2],
    recorder: record::Recorder,
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

/// The whole simulation in one batch: [`LiveSimulation`] stepped to the configured end with
/// no external vehicle, then the neighbours and the measurement noise.
pub(super) fn run(config: &SimulationConfig, name: &str) -> (Recording, SimulationStats) {
    let mut live = LiveSimulation::start(config, None);
    while live.frame() < live.final_frame() {
        live.step_frame();
    }
    let (mut recording, stats) = live.into_recording(name);
    add_measurement_noise(config, &mut recording.tracks);
    (recording, stats)
}

impl Simulation {
    /// The empty road at time 0 with the first arrivals drawn; `keep` is the recorder's
    /// history in frames (`None`: everything).
    fn new(config: &SimulationConfig, keep: Option<usize>) -> Simulation {
        let (upper, lower) = config.lane_markings();
        let frame_dt = 1.0 / config.frame_rate;
        let substeps = substeps_per_frame(config);
        let n = config.total_lanes();
        let lane_edges = [
            // Upper carriageway: lateral = image y, the rightmost lane at the top.
            upper.clone(),
            // Lower: lateral = -y, the rightmost lane at the bottom.
            lower.iter().rev().map(|y| -y).collect(),
        ];
        debug_assert!(lane_edges.iter().all(|e| e.len() == n + 1));
        let mut sim = Simulation {
            config: config.clone(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            driver_rng: {
                // Its own stream, so the arrivals and lane changes draw the same numbers with
                // and without driver noise.
                let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
                rng.set_stream(5);
                rng
            },
            vehicles: Vec::new(),
            occupancy: [vec![Vec::new(); n], vec![Vec::new(); n]],
            pending: [VecDeque::new(), VecDeque::new()],
            next_arrival: [0.0; 2],
            pending_ramp: [VecDeque::new(), VecDeque::new()],
            next_ramp_arrival: [f64::INFINITY; 2],
            dt: frame_dt / substeps as f64,
            stats: SimulationStats::default(),
            all_markings: upper.iter().chain(&lower).copied().collect(),
            upper_markings: upper,
            lower_markings: lower,
            lane_edges,
            recorder: record::Recorder::new(keep),
        };
        for d in 0..2 {
            sim.next_arrival[d] = sim.arrival_interval();
        }
        if let Some(rate) = sim.ramp_rate() {
            for d in 0..2 {
                sim.next_ramp_arrival[d] = sim.rng.sample::<f64, _>(Exp1) / rate;
            }
        }
        sim
    }
}

/// Integration sub-steps per output frame: as many equal ones as keep each at most
/// [`MAX_DT`].
fn substeps_per_frame(config: &SimulationConfig) -> i64 {
    let frame_dt = 1.0 / config.frame_rate;
    (frame_dt / MAX_DT - 1e-9).ceil().max(1.0) as i64
}

impl Simulation {
    /// Lanes per carriageway, the side lane included.
    fn lanes(&self) -> usize {
        self.config.total_lanes()
    }

    fn side(&self) -> Option<&SideLane> {
        self.config.side_lane.as_ref()
    }

    /// Trucks may not use the leftmost lane of a road with three or more main lanes.
    fn highest_lane(&self, class: VehicleClass) -> usize {
        let n = self.lanes();
        if class == VehicleClass::Truck && self.config.lanes_per_direction >= 3 {
            n - 2
        } else {
            n - 1
        }
    }

    /// Where `lane` ends for vehicle `c` so that it must stop before: the end of a merging
    /// side lane, unless the vehicle's centre has already crossed into the next lane (at
    /// 60 % of the manoeuvre the quintic has covered 68 % of the lane width, more than half
    /// plus the largest lane offset).
    fn lane_end_for(&self, c: usize, lane: usize, t: f64) -> Option<f64> {
        let side = self.side()?;
        if lane != 0 || side.end_kind != SideLaneEnd::Merge {
            return None;
        }
        let v = &self.vehicles[c];
        match (v.change, v.change_progress(t)) {
            (Some(change), Some(progress)) if change.from == 0 && progress >= 0.6 => None,
            _ => Some(side.end),
        }
    }

    /// The IDM multipliers at front position `s` (the first bottleneck containing it).
    fn zone(&self, s: f64) -> Zone {
        self.config
            .bottlenecks
            .iter()
            .find(|b| b.start <= s && s < b.end)
            .map_or(OPEN_ROAD, |b| Zone {
                time_gap: b.time_gap_factor,
                desired_speed: b.desired_speed_factor,
            })
    }

    fn ramp_rate(&self) -> Option<f64> {
        let side = self.side()?;
        (side.ramp_flow > 0.0).then(|| side.ramp_flow / 3600.0)
    }

    fn arrival_interval(&mut self) -> f64 {
        let rate = self.config.flow_per_direction / 3600.0;
        self.rng.sample::<f64, _>(Exp1) / rate
    }

    fn sample_arrival(&mut self) -> Arrival {
        let is_truck = self.rng.gen_bool(self.config.truck_share);
        let (class, population): (VehicleClass, &DriverPopulation) = if is_truck {
            (VehicleClass::Truck, &self.config.trucks)
        } else {
            (VehicleClass::Car, &self.config.cars)
        };
        let rng = &mut self.rng;
        let z: f64 = rng.sample(StandardNormal);
        let (vlo, vhi) = population.desired_speed_range;
        let mut desired_speed =
            (population.desired_speed_mean + population.desired_speed_std * z).clamp(vlo, vhi);
        if let Some(limit) = self.config.speed_limit {
            // Drivers respect a limit loosely: up to 10 % above it.
            desired_speed = desired_speed.min(limit * uniform(rng, (0.95, 1.1)));
        }
        let driver = Driver {
            desired_speed,
            time_gap: uniform(rng, population.time_gap),
            max_acceleration: uniform(rng, population.max_acceleration),
            comfortable_deceleration: uniform(rng, population.comfortable_deceleration),
            jam_distance: uniform(rng, population.jam_distance),
            politeness: uniform(rng, population.politeness),
            keep_right_bias: population.keep_right_bias,
            lane_change_threshold: population.lane_change_threshold,
            lane_change_duration: uniform(rng, self.config.lane_change_duration),
            lane_offset: uniform(rng, (-MAX_LANE_OFFSET, MAX_LANE_OFFSET)),
            exits: false,
            merge_lookahead: 0.0,
        };
        let length = uniform(rng, population.length);
        let width = uniform(rng, population.width);
        let mut driver = driver;
        // Drawn only on roads with a side lane, so a plain road's stream is unchanged.
        if let Some(side) = self.config.side_lane.as_ref() {
            driver.exits = side.exit_share > 0.0 && self.rng.gen_bool(side.exit_share);
            driver.merge_lookahead = uniform(&mut self.rng, MERGE_LOOKAHEAD);
        }
        let highest = self.highest_lane(class);
        let lowest = match self.side() {
            Some(side) if !side.through_traffic => 1,
            _ => 0,
        };
        // Trucks arrive in the right lane; cars in any lane, and then sort themselves out by
        // MOBIL (which is where many of the recorded lane changes come from).
        let preferred = lowest
            + if class == VehicleClass::Truck {
                usize::from(highest > lowest && self.rng.gen_bool(0.15))
            } else {
                self.rng.gen_range(0..=highest - lowest)
            };
        let mut lanes: Vec<usize> = (lowest..=highest).collect();
        lanes.sort_by_key(|&l| (l.abs_diff(preferred), l));
        Arrival {
            class,
            length,
            width,
            driver,
            lanes,
        }
    }

    fn step(&mut self, t: f64) {
        self.rebuild_occupancy();
        for d in 0..2 {
            while self.next_arrival[d] <= t {
                let arrival = self.sample_arrival();
                self.pending[d].push_back(arrival);
                if self.pending[d].len() > MAX_PENDING_ARRIVALS {
                    self.pending[d].pop_front();
                    self.stats.arrivals_dropped[d] += 1;
                }
                self.next_arrival[d] += self.arrival_interval();
            }
            while let Some(arrival) = self.pending[d].front().cloned() {
                if !self.insert(d, arrival, t, None) {
                    break;
                }
                self.pending[d].pop_front();
            }
            if let Some(rate) = self.ramp_rate() {
                while self.next_ramp_arrival[d] <= t {
                    let mut arrival = self.sample_arrival();
                    arrival.driver.exits = false;
                    arrival.lanes = vec![0];
                    self.pending_ramp[d].push_back(arrival);
                    if self.pending_ramp[d].len() > MAX_PENDING_ARRIVALS {
                        self.pending_ramp[d].pop_front();
                        self.stats.arrivals_dropped[d] += 1;
                    }
                    self.next_ramp_arrival[d] += self.rng.sample::<f64, _>(Exp1) / rate;
                }
                let start = self.side().map_or(0.0, |s| s.start);
                while let Some(arrival) = self.pending_ramp[d].front().cloned() {
                    if !self.insert(d, arrival, t, Some(start)) {
                        break;
                    }
                    self.pending_ramp[d].pop_front();
                }
            }
        }
        self.decide_lane_changes(t);
        self.accelerate(t);
        self.integrate(t);
    }

    fn rebuild_occupancy(&mut self) {
        for lanes in &mut self.occupancy {
            for lane in lanes.iter_mut() {
                lane.clear();
            }
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            let lanes = match &v.driven {
                None => 0..self.config.total_lanes(),
                Some(driven) => {
                    live::overlapped_lanes(&self.lane_edges[v.direction], driven.lateral, v.width)
                }
            };
            for lane in lanes {
                if v.driven.is_some() || v.occupies(lane) {
                    self.occupancy[v.direction][lane].push(i);
                }
            }
        }
        let vehicles = &self.vehicles;
        for lanes in &mut self.occupancy {
            for lane in lanes.iter_mut() {
                lane.sort_by(|&a, &b| vehicles[a].s.total_cmp(&vehicles[b].s).then(a.cmp(&b)));
            }
        }
    }

    fn add_to_lane(&mut self, d: usize, lane: usize, i: usize) {
        let s = self.vehicles[i].s;
        let list = &self.occupancy[d][lane];
        let at = list.partition_point(|&j| self.vehicles[j].s <= s);
        self.occupancy[d][lane].insert(at, i);
    }

    /// The nearest vehicle strictly ahead of front position `s` in the lane.
    fn leader(&self, d: usize, lane: usize, s: f64, me: usize) -> Option<usize> {
        let list = &self.occupancy[d][lane];
        let at = list.partition_point(|&j| self.vehicles[j].s <= s);
        list[at..].iter().copied().find(|&j| j != me)
    }

    /// The nearest vehicle at or behind front position `s` in the lane, other than `me`.
    fn follower(&self, d: usize, lane: usize, s: f64, me: usize) -> Option<usize> {
        let list = &self.occupancy[d][lane];
        let at = list.partition_point(|&j| self.vehicles[j].s <= s);
        list[..at].iter().rev().copied().find(|&j| j != me)
    }

    /// Bumper gap from `follower`'s front to `leader`'s rear.
    fn gap(&self, follower: usize, leader: usize) -> f64 {
        let l = &self.vehicles[leader];
        l.s - l.length - self.vehicles[follower].s
    }

    /// `follower`'s IDM acceleration behind `leader` (free road if `None`).
    fn idm_behind(&self, follower: usize, leader: Option<usize>) -> f64 {
        let f = &self.vehicles[follower];
        f.driver.idm_in(
            self.zone(f.s),
            f.v,
            leader.map(|l| (self.gap(follower, l), self.vehicles[l].v)),
        )
    }

    /// [`Self::idm_behind`] in `lane`, also stopping before the lane's end if it has one.
    fn idm_in_lane(&self, c: usize, lane: usize, leader: Option<usize>, t: f64) -> f64 {
        let a = self.idm_behind(c, leader);
        match self.lane_end_for(c, lane, t) {
            Some(end) => {
                let v = &self.vehicles[c];
                a.min(v.driver.idm_in(self.zone(v.s), v.v, Some((end - v.s, 0.0))))
            }
            None => a,
        }
    }

    /// Puts an arrival at the entry of the first lane that has room, at the highest speed
    /// (up to its desired speed) that needs at most mild braking behind the lane's last
    /// vehicle. Returns whether a lane had room. `ramp_start` puts it at the start of the
    /// side lane instead, at a ramp's lower speed.
    fn insert(&mut self, d: usize, arrival: Arrival, t: f64, ramp_start: Option<f64>) -> bool {
        let s_entry = ramp_start.unwrap_or(-self.config.entry_length);
        let mut wanted_speed = arrival.driver.desired_speed * uniform(&mut self.rng, (0.9, 1.0));
        if ramp_start.is_some() {
            wanted_speed *= RAMP_ENTRY_SPEED_FACTOR;
        }
        for &lane in &arrival.lanes {
            let list = &self.occupancy[d][lane];
            let at = list.partition_point(|&j| self.vehicles[j].s < s_entry);
            let leader = list.get(at).copied();
            let speed = match leader {
                None => Some(wanted_speed),
                Some(l) => {
                    let lv = &self.vehicles[l];
                    let gap = lv.s - lv.length - s_entry;
                    // Largest speed on a 0.25 m/s grid that the driver's IDM accepts.
                    let mut v = wanted_speed;
                    loop {
                        let ok = gap
                            > arrival.driver.jam_distance + 0.5 * v * arrival.driver.time_gap
                            && arrival.driver.idm(v, Some((gap, lv.v))) >= -INSERTION_DECELERATION;
                        if ok {
                            break Some(v);
                        }
                        v -= 0.25;
                        if v < 0.5 * wanted_speed.min(lv.v.max(1.0)) {
                            break None;
                        }
                    }
                }
            };
            let Some(speed) = speed else { continue };
            let decision_delay = uniform(&mut self.rng, (0.3, DECISION_INTERVAL + 1.5));
            self.vehicles.push(Vehicle {
                direction: d,
                class: arrival.class,
                length: arrival.length,
                width: arrival.width,
                driver: arrival.driver,
                s: s_entry,
                v: speed,
                a: 0.0,
                lane,
                change: None,
                next_decision: t + decision_delay,
                track: None,
                noise: 0.0,
                driven: None,
            });
            let i = self.vehicles.len() - 1;
            self.add_to_lane(d, lane, i);
            self.stats.vehicles_inserted[d] += 1;
            return true;
        }
        false
    }

    /// IDM in every lane a vehicle occupies; a changing vehicle respects both leaders, and
    /// a vehicle in a lane that ends stops before its end.
    fn accelerate(&mut self, t: f64) {
        let (noise_std, noise_time) = self.config.driver_noise;
        let rho = (-self.dt / noise_time).exp();
        let innovation = noise_std * (1.0 - rho * rho).sqrt();
        for c in 0..self.vehicles.len() {
            let me = &self.vehicles[c];
            if me.driven.is_some() {
                // Its acceleration is the caller's. Its noise is drawn all the same, so the
                // other drivers' noise does not depend on which vehicle is driven.
                if noise_std > 0.0 {
                    let _: f64 = self.driver_rng.sample(StandardNormal);
                }
                continue;
            }
            let lanes = match me.change {
                Some(change) => [change.from, change.to],
                None => [me.lane, me.lane],
            };
            let a = lanes
                .iter()
                .map(|&lane| self.idm_in_lane(c, lane, self.leader(me.direction, lane, me.s, c), t))
                .fold(f64::INFINITY, f64::min);
            let me = &mut self.vehicles[c];
            if noise_std > 0.0 {
                let z: f64 = self.driver_rng.sample(StandardNormal);
                me.noise = rho * me.noise + innovation * z.clamp(-3.0, 3.0);
            }
            // Braking harder than comfortable is IDM reacting to a hazard: no noise there,
            // and none that would start a stopped vehicle rolling early.
            let comfortable = me.driver.comfortable_deceleration;
            me.a = if a > -comfortable && (me.v > 0.5 || me.noise < 0.0) {
                (a + me.noise).max(-comfortable)
            } else {
                a
            };
        }
    }

    fn integrate(&mut self, t: f64) {
        let dt = self.dt;
        for v in &mut self.vehicles {
            let speed = v.v + v.a * dt;
            if speed < 0.0 {
                // Stop within the step instead of rolling backwards.
                v.s += v.v * v.v / (2.0 * -v.a);
                v.v = 0.0;
            } else {
                v.s += v.v * dt + 0.5 * v.a * dt * dt;
                v.v = speed;
            }
            if let Some(driven) = &mut v.driven {
                driven.advance(dt);
            }
        }
        // The safety net: with IDM and MOBIL's safety criterion it should never act. It
        // ignores the external vehicle (whose contacts are the caller's to see) and compares
        // the simulated vehicles around it with each other.
        for d in 0..2 {
            for lane in 0..self.lanes() {
                let mut follower_index: Option<usize> = None;
                for &l in &self.occupancy[d][lane] {
                    if self.vehicles[l].driven.is_some() {
                        continue;
                    }
                    let Some(f) = follower_index.replace(l) else {
                        continue;
                    };
                    let limit = self.vehicles[l].s - self.vehicles[l].length - MIN_GAP;
                    if self.vehicles[f].s > limit {
                        let leader_speed = self.vehicles[l].v;
                        let follower = &mut self.vehicles[f];
                        follower.s = limit;
                        follower.v = follower.v.min(leader_speed);
                        self.stats.emergency_stops += 1;
                    }
                }
            }
        }
        // The same at the end of a lane that ends.
        for c in 0..self.vehicles.len() {
            if self.vehicles[c].driven.is_some() {
                continue;
            }
            if let Some(end) = self.lane_end_for(c, 0, t) {
                let v = &mut self.vehicles[c];
                if v.occupies(0) && v.s > end {
                    v.s = end;
                    v.v = 0.0;
                    self.stats.emergency_stops += 1;
                }
            }
        }
        let next = t + dt;
        for v in &mut self.vehicles {
            if let Some(change) = v.change {
                if next >= change.start + change.duration {
                    v.lane = change.to;
                    v.change = None;
                    v.next_decision = next + uniform(&mut self.rng, LANE_CHANGE_COOLDOWN);
                }
            }
        }
        let end = self.config.section_length + self.config.exit_length;
        let diverge = self
            .side()
            .and_then(|s| (s.end_kind == SideLaneEnd::Diverge).then_some(s.end));
        let mut exited = 0;
        self.vehicles.retain(|v| {
            // The external vehicle stays until the caller is done with it.
            if v.driven.is_some() {
                return true;
            }
            let left_by_ramp =
                diverge.is_some_and(|e| v.lane == 0 && v.change.is_none() && v.s >= e);
            exited += usize::from(left_by_ramp);
            v.s - v.length <= end && !left_by_ramp
        });
        self.stats.vehicles_exited += exited;
    }
}
