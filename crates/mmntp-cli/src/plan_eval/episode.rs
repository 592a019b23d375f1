//! One closed-loop episode on the synthetic highway (PLANNER.md section 5.1, S1; protocol P2):
//! the ego replaces the episode's vehicle from its start; every 0.2 s the target is predicted
//! from the simulated world (the ego's own simulated states included), the planner plans, and
//! its shared first input drives the ego's triple integrator for 0.2 s while IDM and MOBIL
//! move the others, who see the ego.

use mmntp_data::at_frame::windows_at;
use mmntp_data::synthetic::{Episode, ExternalState, LiveSimulation, LiveVehicle};
use mmntp_data::{DrivingDirection, Recording, RecordingIndex, WindowConfig};
use mmntp_nn::Checkpoint;
use mmntp_plan::model::{step, State};
use mmntp_plan::{
    plan_with, Ego, Mode, Params, Plan, PlanOptions, PlannerKind, Road, Scene, Target, Vehicle,
};

use mmntp_cli::glue;

/// The predictor of the target, as `mmntp predict` runs it.
pub struct Predictor<'a> {
    pub checkpoint: &'a Checkpoint,
    pub forecaster: glue::Forecaster,
    pub window: WindowConfig,
}

impl Predictor<'_> {
    /// The target's modes in the planner's road frame (`origin` is the ego's centre `s`), or
    /// `None` when it has too little history at `frame`.
    pub fn modes(
        &self,
        rec: &Recording,
        frame: i64,
        target: u32,
        now: &Vehicle,
    ) -> Result<Option<Vec<Mode>>, String> {
        let index = RecordingIndex::new(rec, self.window.step_rate).map_err(|e| e.to_string())?;
        let windows = windows_at(&index, &self.window, frame, Some(target));
        if windows.is_empty() {
            return Ok(None);
        }
        let p = self
            .forecaster
            .predict_at_frame(&windows)
            .map_err(|e| format!("predicting vehicle {target} at frame {frame}: {e}"))?;
        let scored = glue::metrics_prediction(&p[0], &self.checkpoint.normalisation)?;
        let mut modes: Vec<Mode> = scored
            .modes
            .iter()
            .map(|g| {
                let covs = g.position_covariances.clone().unwrap_or_default();
                Mode {
                    probability: g.probability,
                    // Offsets from the target's centre, [lat, long] -> the planner's [s, d].
                    means: g
                        .positions
                        .iter()
                        .map(|q| [now.s + q.long, now.d + q.lat])
                        .collect(),
                    // `[[lat lat, lat long], ..]` to the planner's `[s, d]` order.
                    covariances: covs
                        .iter()
                        .map(|c| {
                            let m = c.matrix();
                            [[m[1][1], m[1][0]], [m[0][1], m[0][0]]]
                        })
                        .collect(),
                }
            })
            .collect();
        let total: f64 = modes.iter().map(|m| m.probability).sum();
        if total > 0.0 {
            for m in &mut modes {
                m.probability /= total;
            }
        }
        Ok(Some(modes))
    }
}

/// What one episode measured for one planner.
#[derive(Debug, Clone, Default)]
pub struct EpisodeOutcome {
    pub collision: bool,
    pub at_fault: bool,
    pub collided_with_target: bool,
    /// Smallest time to collision with a vehicle ahead (s; infinite if never closing).
    pub min_ttc: f64,
    /// Smallest bumper gap to the target, m.
    pub min_target_gap: f64,
    pub success: bool,
    /// From the start to the first step in the target lane, s.
    pub time_to_merge: Option<f64>,
    /// Distance travelled along the road, m, and the human's in the same time.
    pub progress: f64,
    pub human_progress: Option<f64>,
    pub max_abs_accel: f64,
    pub max_abs_lat_accel: f64,
    pub max_abs_jerk: f64,
    /// Share of plan steps inside nuPlan's comfort thresholds.
    pub comfortable_share: f64,
    /// Mean change of the executed input between consecutive plans, m/s^3.
    pub input_change: f64,
    pub solve_ms: Vec<f64>,
    /// Per plan: the target's prediction and the plan together, ms (the 5 Hz loop's work).
    pub loop_ms: Vec<f64>,
    pub fallbacks: usize,
    pub plans: usize,
    pub seconds: f64,
}

/// nuPlan's `ego_is_comfortable` thresholds (PLANNER.md section 4).
const LON_ACCEL: (f64, f64) = (-4.05, 2.40);
const LAT_ACCEL: f64 = 4.89;
const LON_JERK: f64 = 4.13;

/// The state of the ego as the planner sees it: `[s, v, a, d, vd, ad]`, `s` of its centre.
fn planner_state(e: &ExternalState, length: f64) -> State {
    [
        e.s - length / 2.0,
        e.v,
        e.a,
        e.lateral,
        e.lateral_velocity,
        e.lateral_acceleration,
    ]
}

fn road_vehicle(v: &LiveVehicle, origin: f64) -> Vehicle {
    Vehicle {
        s: v.s - v.length / 2.0 - origin,
        d: v.lateral,
        vs: v.v,
        vd: v.lateral_velocity,
        length: v.length,
        width: v.width,
    }
}

/// Centres closer than half the summed extents on both axes: the boxes overlap.
fn overlap(a: &LiveVehicle, b: &LiveVehicle) -> bool {
    let (ca, cb) = (a.s - a.length / 2.0, b.s - b.length / 2.0);
    (ca - cb).abs() < 0.5 * (a.length + b.length)
        && (a.lateral - b.lateral).abs() < 0.5 * (a.width + b.width)
}

/// The road band and lane centres of `direction`, in the common lateral frame (left positive).
pub fn road_of(rec: &Recording, direction: DrivingDirection) -> Road {
    let sign = mmntp_data::features::direction_sign(direction);
    let mut marks: Vec<f64> = rec.markings(direction).iter().map(|y| sign * y).collect();
    marks.sort_by(f64::total_cmp);
    Road {
        d_min: marks.first().copied().unwrap_or(-2.0),
        d_max: marks.last().copied().unwrap_or(2.0),
        lane_centres: marks.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect(),
    }
}

/// Runs `kind` on `episode` from `start` (a simulation at the episode's first planning frame).
/// `human_progress` is the logged ego's distance over the same time, if known.
#[allow(clippy::too_many_arguments)]
pub fn run(
    start: &LiveSimulation,
    episode: &Episode,
    kind: PlannerKind,
    predictor: Option<&Predictor<'_>>,
    params: &Params,
    seconds: f64,
    human_progress: Option<f64>,
    road: &Road,
) -> Result<EpisodeOutcome, String> {
    let mut sim = start.clone();
    sim.take_over(episode.ego)
        .map_err(|e| format!("episode of vehicle {}: {e}", episode.ego))?;
    let frame_rate = sim.config().frame_rate;
    let dec = (frame_rate * params.step_s).round().max(1.0) as usize;
    let frame_dt = 1.0 / frame_rate;
    let steps = (seconds / params.step_s).round() as usize;
    let history_frames = predictor.map_or(1, |p| (p.window.observed + 1) * dec + 1);
    let ego_now = |sim: &LiveSimulation| -> Result<LiveVehicle, String> {
        sim.vehicles()
            .into_iter()
            .find(|v| v.external)
            .ok_or_else(|| "the ego left the road".to_string())
    };
    let first = ego_now(&sim)?;
    let (length, width) = (first.length, first.width);
    let s_start = first.s;
    let v_ref = first.v;
    let d_target = road
        .lane_centres
        .get(episode.target_lane)
        .copied()
        .unwrap_or(first.lateral);
    let mut out = EpisodeOutcome {
        min_ttc: f64::INFINITY,
        min_target_gap: f64::INFINITY,
        human_progress,
        ..EpisodeOutcome::default()
    };
    let mut previous: Option<Plan> = None;
    let mut comfortable = 0usize;
    let mut input_changes = Vec::new();
    let mut t = 0.0;
    'episode: for k in 0..steps {
        let started = std::time::Instant::now();
        let vehicles = sim.vehicles();
        let x = planner_state(&sim.external_state().ok_or("no external state")?, length);
        let origin = x[0];
        let same_way = |v: &&LiveVehicle| v.direction == episode.direction && !v.external;
        let tv = vehicles
            .iter()
            .filter(same_way)
            .find(|v| v.track == Some(episode.target))
            .copied();
        let others: Vec<Vehicle> = vehicles
            .iter()
            .filter(same_way)
            .filter(|v| v.track != Some(episode.target))
            .map(|v| road_vehicle(v, origin))
            .collect();
        let target = match tv {
            None => None,
            Some(tv) => {
                let now = road_vehicle(&tv, origin);
                let modes = match (kind, predictor) {
                    (PlannerKind::Cv, _) | (_, None) => None,
                    (_, Some(p)) => {
                        let rec = sim.recent_recording(history_frames);
                        p.modes(&rec, sim.frame(), episode.target, &now)?
                    }
                };
                // Without a prediction (too little history) the target is kept at constant velocity.
                let modes = modes.unwrap_or_else(|| {
                    vec![Mode {
                        probability: 1.0,
                        means: (1..=params.horizon)
                            .map(|i| now.at(i as f64 * params.step_s))
                            .collect(),
                        covariances: vec![[[0.0; 2]; 2]; params.horizon],
                    }]
                });
                Some(Target {
                    now,
                    modes,
                    truth: None,
                })
            }
        };
        let scene = Scene {
            ego: Ego {
                state: [0.0, x[1], x[2], x[3], x[4], x[5]],
                length,
                width,
            },
            target,
            others,
            road: road.clone(),
            v_ref,
            d_ref: d_target,
            human: None,
        };
        let opts = PlanOptions {
            no_timing: false,
            warm_start: previous.clone(),
        };
        let plan = plan_with(&scene, params, kind, &opts)
            .map_err(|e| format!("episode of vehicle {}, step {k}: {e}", episode.ego))?;
        out.loop_ms.push(started.elapsed().as_secs_f64() * 1e3);
        out.plans += 1;
        out.fallbacks += usize::from(plan.fallback);
        out.solve_ms.push(plan.solve_time_ms.unwrap_or(f64::NAN));
        let u = plan.executed_input;
        if let Some(p) = &previous {
            input_changes.push(
                ((u[0] - p.executed_input[0]).powi(2) + (u[1] - p.executed_input[1]).powi(2))
                    .sqrt(),
            );
        }
        previous = Some(plan);
        // The plant: the triple integrator under `u` for one planning step, frame by frame.
        for f in 0..dec {
            let xf = step(&x, &u, f as f64 * frame_dt);
            sim.set_external(ExternalState {
                s: xf[0] + length / 2.0,
                v: xf[1].max(0.0),
                a: xf[2],
                lateral: xf[3],
                lateral_velocity: xf[4],
                lateral_acceleration: xf[5],
            })
            .map_err(|e| format!("episode of vehicle {}: {e}", episode.ego))?;
            sim.step_frame();
            t += frame_dt;
            let vehicles = sim.vehicles();
            let ego = *vehicles
                .iter()
                .find(|v| v.external)
                .ok_or("the ego left the road")?;
            for v in vehicles.iter().filter(same_way) {
                if overlap(&ego, v) {
                    out.collision = true;
                    out.collided_with_target |= v.track == Some(episode.target);
                    // nuPlan's rule: not at fault when hit from behind while keeping a lane.
                    let behind = v.s < ego.s;
                    out.at_fault |= !(behind && ego.lateral_velocity.abs() < 0.2);
                    break 'episode;
                }
                let lateral = (v.lateral - ego.lateral).abs() < 0.5 * (v.width + ego.width);
                if lateral && v.s > ego.s {
                    let gap = v.s - v.length - ego.s;
                    let closing = ego.v - v.v;
                    if closing > 0.0 {
                        out.min_ttc = out.min_ttc.min(gap / closing);
                    }
                }
                if v.track == Some(episode.target) {
                    let gap = if v.s > ego.s {
                        v.s - v.length - ego.s
                    } else {
                        ego.s - ego.length - v.s
                    };
                    out.min_target_gap = out.min_target_gap.min(gap.max(0.0));
                }
            }
        }
        out.max_abs_accel = out.max_abs_accel.max(x[2].abs());
        out.max_abs_lat_accel = out.max_abs_lat_accel.max(x[5].abs());
        out.max_abs_jerk = out.max_abs_jerk.max(u[0].abs().max(u[1].abs()));
        let comfy = (LON_ACCEL.0..=LON_ACCEL.1).contains(&x[2])
            && x[5].abs() <= LAT_ACCEL
            && u[0].abs() <= LON_JERK;
        comfortable += usize::from(comfy);
        let now = ego_now(&sim)?;
        if out.time_to_merge.is_none() && (now.lateral - d_target).abs() < 0.5 {
            out.time_to_merge = Some(t);
            out.success = true;
        }
    }
    let last = ego_now(&sim)?;
    out.progress = last.s - s_start;
    out.seconds = t;
    out.comfortable_share = comfortable as f64 / out.plans.max(1) as f64;
    out.input_change = if input_changes.is_empty() {
        0.0
    } else {
        input_changes.iter().sum::<f64>() / input_changes.len() as f64
    };
    Ok(out)
}
