//! Recordings built in code for the pipeline tests and the `prepare` bench: hand-specified
//! vehicles (box centres per frame in image axes, neighbour ids set by hand) and a simple
//! seeded highway generator with constant speeds and cosine-shaped lane changes.
#![allow(dead_code)]

use mmntp_data::{DrivingDirection, Neighbour, Recording, SourceFormat, Track, VehicleClass};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// highD-like road with 4 m lanes: upper lanes ids 2, 3 (y 8.5..12.5..16.5), lower lanes ids
/// 5, 6 (y 21..25..29).
pub const UPPER_2: [f64; 3] = [8.5, 12.5, 16.5];
pub const LOWER_2: [f64; 3] = [21.0, 25.0, 29.0];

/// highD lane id of a centre `y`, as highD derives it (markings counted from the top from 2).
pub fn lane_id_of(upper: &[f64], lower: &[f64], y: f64) -> i32 {
    for (i, w) in upper.windows(2).enumerate() {
        if y >= w[0] && y < w[1] {
            return i as i32 + 2;
        }
    }
    for (i, w) in lower.windows(2).enumerate() {
        if y >= w[0] && y < w[1] {
            return (upper.len() + i) as i32 + 2;
        }
    }
    0
}

/// A vehicle given by its box centre per frame.
pub struct Vehicle {
    pub id: u32,
    pub direction: DrivingDirection,
    pub length: f64,
    pub width: f64,
    pub first_frame: i64,
    pub cx: Vec<f64>,
    pub cy: Vec<f64>,
    /// Per-frame velocities and accelerations; `None` = derived from the positions.
    pub velocity: Option<Vec<(f64, f64)>>,
    pub acceleration: Option<Vec<(f64, f64)>>,
    pub neighbours: Vec<[u32; 8]>,
}

impl Vehicle {
    pub fn new(
        id: u32,
        direction: DrivingDirection,
        first_frame: i64,
        centres: &[(f64, f64)],
    ) -> Self {
        Vehicle {
            id,
            direction,
            length: 5.0,
            width: 2.0,
            first_frame,
            cx: centres.iter().map(|c| c.0).collect(),
            cy: centres.iter().map(|c| c.1).collect(),
            velocity: None,
            acceleration: None,
            neighbours: vec![[0; 8]; centres.len()],
        }
    }

    /// Constant velocity `(vx, vy)` from centre `(x0, y0)` for `frames` frames.
    pub fn straight(
        id: u32,
        direction: DrivingDirection,
        first_frame: i64,
        frames: usize,
        frame_rate: f64,
        start: (f64, f64),
        velocity: (f64, f64),
    ) -> Self {
        let centres: Vec<(f64, f64)> = (0..frames)
            .map(|i| {
                let t = i as f64 / frame_rate;
                (start.0 + velocity.0 * t, start.1 + velocity.1 * t)
            })
            .collect();
        let mut v = Vehicle::new(id, direction, first_frame, &centres);
        v.velocity = Some(vec![velocity; frames]);
        v.acceleration = Some(vec![(0.0, 0.0); frames]);
        v
    }

    pub fn set_neighbour(&mut self, frame: i64, which: Neighbour, id: u32) {
        let i = (frame - self.first_frame) as usize;
        self.neighbours[i][which as usize] = id;
    }

    pub fn set_neighbour_all(&mut self, which: Neighbour, id: u32) {
        for n in &mut self.neighbours {
            n[which as usize] = id;
        }
    }

    pub fn into_track(self, upper: &[f64], lower: &[f64], frame_rate: f64) -> Track {
        let n = self.cx.len();
        let mut t = Track::new(
            self.id,
            self.length,
            self.width,
            VehicleClass::Car,
            self.direction,
        );
        let derived: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let j = if i + 1 < n { i + 1 } else { i };
                let k = if i + 1 < n { i } else { i.saturating_sub(1) };
                if j == k {
                    (0.0, 0.0)
                } else {
                    (
                        (self.cx[j] - self.cx[k]) * frame_rate,
                        (self.cy[j] - self.cy[k]) * frame_rate,
                    )
                }
            })
            .collect();
        let velocity = self.velocity.unwrap_or(derived);
        let acceleration = self.acceleration.unwrap_or(vec![(0.0, 0.0); n]);
        for i in 0..n {
            t.frame.push(self.first_frame + i as i64);
            t.x.push(self.cx[i] - self.length / 2.0);
            t.y.push(self.cy[i] - self.width / 2.0);
            t.x_velocity.push(velocity[i].0);
            t.y_velocity.push(velocity[i].1);
            t.x_acceleration.push(acceleration[i].0);
            t.y_acceleration.push(acceleration[i].1);
            t.lane_id.push(lane_id_of(upper, lower, self.cy[i]));
            t.neighbours.push(self.neighbours[i]);
        }
        t
    }
}

pub fn recording(
    name: &str,
    frame_rate: f64,
    upper: &[f64],
    lower: &[f64],
    vehicles: Vec<Vehicle>,
) -> Recording {
    Recording {
        name: name.to_owned(),
        source: SourceFormat::Synthetic,
        frame_rate,
        upper_lane_markings: upper.to_vec(),
        lower_lane_markings: lower.to_vec(),
        lower_road_edges: None,
        tracks: vehicles
            .into_iter()
            .map(|v| v.into_track(upper, lower, frame_rate))
            .collect(),
    }
}

/// Ten vehicles driving straight in lane 5 for 60 steps at 5 Hz, 20 m apart at 30 m/s: no lane
/// change anywhere, so SPEC 1.2.10 balancing keeps no training window.
pub fn straight_traffic() -> Recording {
    let vehicles = (1..=10u32)
        .map(|id| {
            Vehicle::straight(
                id,
                DrivingDirection::Lower,
                0,
                60,
                5.0,
                (10.0 + 20.0 * f64::from(id), 23.0),
                (30.0, 0.0),
            )
        })
        .collect();
    recording("straight", 5.0, &UPPER_2, &LOWER_2, vehicles)
}

/// Three 3.75 m lanes per direction.
pub const HIGHWAY_UPPER: [f64; 4] = [8.0, 11.75, 15.5, 19.25];
pub const HIGHWAY_LOWER: [f64; 4] = [22.0, 25.75, 29.5, 33.25];
const ROAD_LENGTH: f64 = 420.0;

struct Plan {
    direction: DrivingDirection,
    entry: i64,
    frames: usize,
    speed: f64,
    lane: usize,
    /// (start frame offset, duration in frames, lane offset +1 = towards larger y).
    change: Option<(usize, usize, i32)>,
    length: f64,
    width: f64,
}

fn lane_centre(markings: &[f64], lane: usize) -> f64 {
    (markings[lane] + markings[lane + 1]) / 2.0
}

/// A highway recording: `vehicles` vehicles arriving uniformly over `seconds`, constant
/// speed, a third of them changing lane once (cosine profile over 4 s); neighbour ids are
/// computed per frame like highD's (same/adjacent lane, alongside = boxes overlap along the
/// road).
pub fn highway(name: &str, seed: u64, vehicles: usize, seconds: f64, frame_rate: f64) -> Recording {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let total_frames = (seconds * frame_rate) as i64;
    let mut plans: Vec<Plan> = (0..vehicles)
        .map(|_| {
            let direction = if rng.gen_bool(0.5) {
                DrivingDirection::Upper
            } else {
                DrivingDirection::Lower
            };
            let speed: f64 = rng.gen_range(22.0..36.0);
            let frames = ((ROAD_LENGTH - 10.0) / speed * frame_rate) as usize;
            let lane = rng.gen_range(0..3usize);
            let change = if rng.gen_bool(0.35) {
                let offset: i32 = if lane == 0 {
                    1
                } else if lane == 2 {
                    -1
                } else if rng.gen_bool(0.5) {
                    1
                } else {
                    -1
                };
                let duration = (4.0 * frame_rate) as usize;
                let start = rng.gen_range(frames / 5..frames - duration - 1);
                Some((start, duration, offset))
            } else {
                None
            };
            let truck = rng.gen_bool(0.15);
            Plan {
                direction,
                entry: rng.gen_range(0..total_frames.max(1)),
                frames,
                speed,
                lane,
                change,
                length: if truck { 15.0 } else { rng.gen_range(4.0..5.5) },
                width: if truck { 2.5 } else { rng.gen_range(1.7..2.1) },
            }
        })
        .collect();
    plans.sort_by_key(|p| p.entry);
    let mut cars: Vec<Vehicle> = plans
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let markings: &[f64] = match p.direction {
                DrivingDirection::Upper => &HIGHWAY_UPPER,
                DrivingDirection::Lower => &HIGHWAY_LOWER,
            };
            let sx = match p.direction {
                DrivingDirection::Upper => -1.0,
                DrivingDirection::Lower => 1.0,
            };
            let x0 = if sx < 0.0 { ROAD_LENGTH - 5.0 } else { 5.0 };
            let y0 = lane_centre(markings, p.lane);
            let mut centres = Vec::with_capacity(p.frames);
            let mut velocity = Vec::with_capacity(p.frames);
            let mut acceleration = Vec::with_capacity(p.frames);
            for f in 0..p.frames {
                let t = f as f64 / frame_rate;
                let (mut y, mut vy, mut ay) = (y0, 0.0, 0.0);
                if let Some((start, duration, offset)) = p.change {
                    let target = lane_centre(markings, (p.lane as i32 + offset) as usize);
                    let d = target - y0;
                    let big_t = duration as f64 / frame_rate;
                    let tau = (f as f64 - start as f64) / frame_rate;
                    if tau >= big_t {
                        y = target;
                    } else if tau > 0.0 {
                        let w = std::f64::consts::PI / big_t;
                        y = y0 + d * (1.0 - (w * tau).cos()) / 2.0;
                        vy = d * w * (w * tau).sin() / 2.0;
                        ay = d * w * w * (w * tau).cos() / 2.0;
                    }
                }
                centres.push((x0 + sx * p.speed * t, y));
                velocity.push((sx * p.speed, vy));
                acceleration.push((0.0, ay));
            }
            let mut v = Vehicle::new(i as u32 + 1, p.direction, p.entry, &centres);
            v.length = p.length;
            v.width = p.width;
            v.velocity = Some(velocity);
            v.acceleration = Some(acceleration);
            v
        })
        .collect();
    fill_neighbours(&mut cars);
    recording(name, frame_rate, &HIGHWAY_UPPER, &HIGHWAY_LOWER, cars)
}

/// Neighbour ids per frame from positions: lanes from the centre's y, "ahead" along each
/// vehicle's travel, left/right in the driver's sense.
fn fill_neighbours(cars: &mut [Vehicle]) {
    let last = cars
        .iter()
        .map(|c| c.first_frame + c.cx.len() as i64)
        .max()
        .unwrap_or(0);
    let mut active: Vec<usize> = Vec::new();
    let mut next = 0;
    for frame in 0..last {
        while next < cars.len() && cars[next].first_frame <= frame {
            active.push(next);
            next += 1;
        }
        active.retain(|&i| frame < cars[i].first_frame + cars[i].cx.len() as i64);
        // (car, row, along-travel position, lane from the right)
        let state: Vec<(usize, usize, f64, i32, DrivingDirection)> = active
            .iter()
            .map(|&i| {
                let c = &cars[i];
                let row = (frame - c.first_frame) as usize;
                let (s, markings): (f64, &[f64]) = match c.direction {
                    DrivingDirection::Upper => (1.0, &HIGHWAY_UPPER),
                    DrivingDirection::Lower => (-1.0, &HIGHWAY_LOWER),
                };
                let y = c.cy[row];
                let mut lane = markings[1..markings.len() - 1]
                    .iter()
                    .filter(|&&m| y >= m)
                    .count() as i32;
                if s < 0.0 {
                    lane = (markings.len() as i32 - 2) - lane;
                }
                (i, row, -s * c.cx[row], lane, c.direction)
            })
            .collect();
        for &(i, row, long, lane, dir) in &state {
            let half = cars[i].length / 2.0;
            let mut best = [(f64::INFINITY, 0u32); 8];
            for &(j, _, other, other_lane, other_dir) in &state {
                if i == j || dir != other_dir {
                    continue;
                }
                let gap = other - long;
                let reach = half + cars[j].length / 2.0;
                let side = other_lane - lane;
                let slot = match (side, gap) {
                    (0, g) if g > 0.0 => Neighbour::Preceding,
                    (0, _) => Neighbour::Following,
                    (1, g) if g.abs() < reach => Neighbour::LeftAlongside,
                    (1, g) if g > 0.0 => Neighbour::LeftPreceding,
                    (1, _) => Neighbour::LeftFollowing,
                    (-1, g) if g.abs() < reach => Neighbour::RightAlongside,
                    (-1, g) if g > 0.0 => Neighbour::RightPreceding,
                    (-1, _) => Neighbour::RightFollowing,
                    _ => continue,
                } as usize;
                if gap.abs() < best[slot].0 {
                    best[slot] = (gap.abs(), cars[j].id);
                }
            }
            cars[i].neighbours[row] = best.map(|b| b.1);
        }
    }
}
