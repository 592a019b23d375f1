//! The planners (one code path, different obstacle sets), the SCP loop with its two topology
//! starts, and the always-feasible fallback.

use serde::{Deserialize, Serialize};
use std::time::Instant;

use crate::collision::ellipse_axes;
use crate::model::{ix, rollout, step, Input, State};
use crate::params::QpSolver;
use crate::problem::{self, BranchSpec, ProblemData, Track};
use crate::scene::{Scene, Vehicle};
use crate::tree_qp::TreeQp;
use crate::{Params, PlanError};

/// Which planner: what the target's future is taken to be, and how many branches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    /// One branch; the target at constant velocity.
    Cv,
    /// One branch; the most probable mode only.
    Ml,
    /// One plan under the collision rows of every mode.
    Robust,
    /// One branch per mode, sharing the first `shared_prefix` inputs (the paper's planner).
    Contingency,
    /// One branch; the target's true future (log replay only).
    Oracle,
    /// The logged ego trajectory, not planned (reference for progress and comfort).
    Human,
}

impl PlannerKind {
    pub const ALL: [PlannerKind; 6] = [
        PlannerKind::Cv,
        PlannerKind::Ml,
        PlannerKind::Robust,
        PlannerKind::Contingency,
        PlannerKind::Oracle,
        PlannerKind::Human,
    ];
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Cv => "cv",
            PlannerKind::Ml => "ml",
            PlannerKind::Robust => "robust",
            PlannerKind::Contingency => "contingency",
            PlannerKind::Oracle => "oracle",
            PlannerKind::Human => "human",
        }
    }
}

impl std::str::FromStr for PlannerKind {
    type Err = PlanError;
    fn from_str(s: &str) -> Result<Self, PlanError> {
        PlannerKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                PlanError::Input(format!(
                    "unknown planner `{s}` (known: cv, ml, robust, contingency, oracle, human)"
                ))
            })
    }
}

/// One branch of the plan tree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Branch {
    pub probability: f64,
    /// Index of the target mode this branch answers (in the input's order), if any.
    pub mode: Option<usize>,
    pub cost: f64,
    pub slack_sum: f64,
    /// `u_0..u_{H-1}`, `[js, jd]`.
    pub inputs: Vec<Input>,
    /// `x_1..x_H`, `[s, v, a, d, vd, ad]`.
    pub states: Vec<State>,
}

/// One SCP candidate (topology start) as tried.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub topology: String,
    pub cost: f64,
    pub slack_sum: f64,
    pub scp_iterations: usize,
    pub solver_iterations: u32,
    pub status: String,
}

/// The planner's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub planner: PlannerKind,
    /// True when no candidate was collision-free without slack and the keep-lane brake was returned.
    pub fallback: bool,
    pub topology: String,
    pub step_s: f64,
    pub shared_prefix: usize,
    pub initial_state: State,
    /// The shared first input, the one that is executed.
    pub executed_input: Input,
    /// Probability-weighted cost of the tree.
    pub cost: f64,
    pub slack_sum: f64,
    pub scp_iterations: usize,
    pub solver_iterations: u32,
    /// Wall time of the whole plan call; `None` when timing is off (for byte-identical output).
    pub solve_time_ms: Option<f64>,
    pub candidates: Vec<Candidate>,
    pub branches: Vec<Branch>,
}

impl Plan {
    /// The plan as JSON (deterministic: same plan, same bytes).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a plan of finite numbers serialises")
    }
}

/// Options of one plan call.
#[derive(Debug, Clone, Default)]
pub struct PlanOptions {
    /// Leave `solve_time_ms` out, so that the same input gives the same bytes.
    pub no_timing: bool,
    /// A previous plan, shifted one step, as a third SCP start (receding horizon).
    pub warm_start: Option<Plan>,
}

/// Plans with default options.
pub fn plan(scene: &Scene, params: &Params, kind: PlannerKind) -> Result<Plan, PlanError> {
    plan_with(scene, params, kind, &PlanOptions::default())
}

/// The ego's measured state, clipped into the bounds the QP enforces (noisy logs may exceed them).
fn sanitised_x0(scene: &Scene, params: &Params) -> State {
    let b = &params.bounds;
    let mut x = scene.ego.state;
    x[ix::V] = x[ix::V].clamp(0.0, b.speed_max);
    x[ix::A] = x[ix::A].clamp(b.accel_min, b.accel_max);
    x[ix::AD] = x[ix::AD].clamp(-b.lateral_accel_max, b.lateral_accel_max);
    let vd_max = b.heading_max.tan() * x[ix::V];
    x[ix::VD] = x[ix::VD].clamp(-vd_max, vd_max);
    x
}

fn cv_track(v: &Vehicle, scene: &Scene, params: &Params) -> Track {
    let h = params.horizon;
    let c = &params.collision;
    Track {
        means: (1..=h).map(|k| v.at(k as f64 * params.step_s)).collect(),
        covs: vec![[[0.0; 2]; 2]; h],
        alpha: ellipse_axes(
            [scene.ego.length, scene.ego.width],
            [v.length, v.width],
            [c.margin_lon, c.margin_lat],
        ),
    }
}

/// The branches each planner solves.
fn branches(
    scene: &Scene,
    params: &Params,
    kind: PlannerKind,
) -> Result<Vec<BranchSpec>, PlanError> {
    let c = &params.collision;
    let ego_s = scene.ego.state[ix::S];
    let ego_d = scene.ego.state[ix::D];
    let others: Vec<Track> = scene
        .others
        .iter()
        .filter(|v| ((v.s - ego_s).powi(2) + (v.d - ego_d).powi(2)).sqrt() <= c.others_range)
        .map(|v| cv_track(v, scene, params))
        .collect();
    let one = |mut tracks: Vec<Track>, mode: Option<usize>| {
        tracks.extend(others.iter().cloned());
        vec![BranchSpec {
            weight: 1.0,
            tracks,
            mode,
        }]
    };
    let Some(t) = &scene.target else {
        return Ok(one(Vec::new(), None));
    };
    let alpha = ellipse_axes(
        [scene.ego.length, scene.ego.width],
        [t.now.length, t.now.width],
        [c.margin_lon, c.margin_lat],
    );
    let mode_track = |i: usize| Track {
        means: t.modes[i].means.clone(),
        covs: t.modes[i].covariances.clone(),
        alpha,
    };
    // Modes kept after pruning, with renormalised probabilities.
    let best = (0..t.modes.len())
        .max_by(|&a, &b| {
            t.modes[a]
                .probability
                .total_cmp(&t.modes[b].probability)
                .then(b.cmp(&a))
        })
        .expect("validated: at least one mode");
    let mut kept: Vec<usize> = (0..t.modes.len())
        .filter(|&i| t.modes[i].probability >= params.min_mode_probability)
        .collect();
    if kept.is_empty() {
        kept.push(best);
    }
    let total: f64 = kept.iter().map(|&i| t.modes[i].probability).sum();
    Ok(match kind {
        PlannerKind::Cv => one(vec![cv_track(&t.now, scene, params)], None),
        PlannerKind::Ml => one(vec![mode_track(best)], Some(best)),
        PlannerKind::Robust => one(kept.iter().map(|&i| mode_track(i)).collect(), None),
        PlannerKind::Oracle => {
            let truth = t.truth.as_ref().ok_or_else(|| {
                PlanError::Input(
                    "the oracle planner needs the target's true future (log replay only)".into(),
                )
            })?;
            one(
                vec![Track {
                    means: truth.clone(),
                    covs: vec![[[0.0; 2]; 2]; truth.len()],
                    alpha,
                }],
                None,
            )
        }
        PlannerKind::Contingency => kept
            .iter()
            .map(|&i| {
                let mut tracks = vec![mode_track(i)];
                tracks.extend(others.iter().cloned());
                BranchSpec {
                    weight: if total > 0.0 {
                        t.modes[i].probability / total
                    } else {
                        1.0 / kept.len() as f64
                    },
                    tracks,
                    mode: Some(i),
                }
            })
            .collect(),
        PlannerKind::Human => unreachable!("human is not planned"),
    })
}

/// Cost of one branch, evaluated on its trajectory (the same `J` the QP minimises).
pub fn branch_cost(
    params: &Params,
    states: &[State],
    inputs: &[Input],
    v_ref: f64,
    d_ref: f64,
    slack: f64,
) -> f64 {
    let w = &params.weights;
    let h = states.len();
    let mut j = 0.0;
    for (k, (x, u)) in states.iter().zip(inputs).enumerate() {
        let tf = if k + 1 == h {
            1.0 + w.terminal_factor
        } else {
            1.0
        };
        j += tf
            * (w.speed * (x[ix::V] - v_ref).powi(2)
                + w.lateral * (x[ix::D] - d_ref).powi(2)
                + w.lateral_speed * x[ix::VD].powi(2))
            + w.accel * x[ix::A].powi(2)
            + w.lateral_accel * x[ix::AD].powi(2)
            + w.jerk_lon * u[0].powi(2)
            + w.jerk_lat * u[1].powi(2);
    }
    j + w.slack * slack
}

fn initial_guess(x0: &State, params: &Params, accel: f64, d_ref: f64) -> Vec<[f64; 2]> {
    let h = params.step_s;
    let (mut s, mut v) = (x0[ix::S], x0[ix::V]);
    (1..=params.horizon)
        .map(|k| {
            let nv = (v + accel * h).clamp(0.0, params.bounds.speed_max);
            s += 0.5 * (v + nv) * h;
            v = nv;
            let t = k as f64 * h;
            let f = (t / 3.0).min(1.0);
            [s, x0[ix::D] + (d_ref - x0[ix::D]) * f * f * (3.0 - 2.0 * f)]
        })
        .collect()
}

/// Inputs, states and slack sum of one solved branch.
type BranchParts = (Vec<Input>, Vec<State>, f64);
/// A named SCP start: topology, side sign, per-branch linearisation points.
type Start = (String, f64, Vec<Vec<[f64; 2]>>);

struct Solved {
    cand: Candidate,
    branches: Vec<Branch>,
}

impl Solved {
    fn clean(&self, params: &Params) -> bool {
        !self.branches.is_empty() && self.cand.slack_sum <= params.scp.slack_tolerance
    }
}

/// One SCP start in progress (resumable, so that starts can be screened on one iteration).
struct Run {
    name: String,
    side: f64,
    p_bar: Vec<Vec<[f64; 2]>>,
    it: usize,
    solver_its: u32,
    last: Option<(Vec<BranchParts>, f64)>,
    status: String,
    /// Converged, failed, or at the iteration cap.
    done: bool,
}

impl Run {
    fn new(name: String, side: f64, start: Vec<Vec<[f64; 2]>>) -> Run {
        Run {
            name,
            side,
            p_bar: start,
            it: 0,
            solver_its: 0,
            last: None,
            status: String::new(),
            done: false,
        }
    }

    /// Runs SCP iterations until convergence, failure, or `until` iterations in total.
    fn advance(&mut self, data: &ProblemData, until: usize) {
        let prm = data.params;
        let until = until.min(prm.scp.max_iterations);
        while !self.done && self.it < until {
            self.it += 1;
            let qp = problem::build(data, &self.p_bar, self.side);
            let sol = problem::solve(&qp, prm.scp.solver);
            self.solver_its += sol.iterations;
            self.status = sol.status.clone();
            if !sol.ok {
                self.last = None;
                self.done = true;
                break;
            }
            // States re-derived from the inputs by the exact dynamics: shared inputs give
            // bit-identical shared states, and no solver residual reaches the output.
            let parts: Vec<_> = sol
                .branches
                .into_iter()
                .map(|(inputs, slack)| {
                    let states = rollout(&data.x0, &inputs, prm.step_s);
                    (inputs, states, slack)
                })
                .collect();
            let new_bar: Vec<Vec<[f64; 2]>> = parts
                .iter()
                .map(|(_, xs, _)| xs.iter().map(|x| [x[ix::S], x[ix::D]]).collect())
                .collect();
            let moved = new_bar
                .iter()
                .flatten()
                .zip(self.p_bar.iter().flatten())
                .map(|(a, b)| (a[0] - b[0]).abs().max((a[1] - b[1]).abs()))
                .fold(0.0, f64::max);
            self.p_bar = new_bar;
            self.last = Some((parts, sol.objective));
            if moved < prm.scp.tolerance {
                self.done = true;
            }
        }
        if self.it >= prm.scp.max_iterations {
            self.done = true;
        }
    }

    /// The objective of the latest QP, `+inf` when it failed.
    fn objective(&self) -> f64 {
        self.last.as_ref().map_or(f64::INFINITY, |l| l.1)
    }

    fn finish(&self, data: &ProblemData) -> Solved {
        let prm = data.params;
        let (it, solver_its, status) = (self.it, self.solver_its, self.status.clone());
        let topology = self.name.as_str();
        match self.last.clone() {
            Some((parts, _obj)) => {
                let branches: Vec<Branch> = parts
                    .into_iter()
                    .zip(data.branches)
                    .map(|((inputs, states, slack), spec)| {
                        // Rows left out by screening, or a linearisation that ended inside an
                        // ellipse: count the depth of any mean overlap as slack.
                        let overlap: f64 = spec
                            .tracks
                            .iter()
                            .flat_map(|tr| {
                                states.iter().zip(&tr.means).map(|(x, mu)| {
                                    (1.0 - crate::collision::ellipse_value(
                                        [x[ix::S], x[ix::D]],
                                        *mu,
                                        tr.alpha,
                                    ))
                                    .max(0.0)
                                })
                            })
                            .sum();
                        (inputs, states, slack + overlap, spec)
                    })
                    .map(|(inputs, states, slack, spec)| Branch {
                        probability: spec.weight,
                        mode: spec.mode,
                        cost: branch_cost(prm, &states, &inputs, data.v_ref, data.d_ref, slack),
                        slack_sum: slack,
                        inputs,
                        states,
                    })
                    .collect();
                let cost = branches.iter().map(|b| b.probability * b.cost).sum();
                let slack_sum = branches.iter().map(|b| b.slack_sum).sum();
                Solved {
                    cand: Candidate {
                        topology: topology.into(),
                        cost,
                        slack_sum,
                        scp_iterations: it,
                        solver_iterations: solver_its,
                        status,
                    },
                    branches,
                }
            }
            None => Solved {
                cand: Candidate {
                    topology: topology.into(),
                    cost: f64::INFINITY,
                    slack_sum: f64::INFINITY,
                    scp_iterations: it,
                    solver_iterations: solver_its,
                    status,
                },
                branches: Vec::new(),
            },
        }
    }
}

/// Keep the lane (track the nearest lane centre) and brake behind whatever is ahead in it,
/// at up to the emergency deceleration, within the jerk bounds: feasible by construction.
pub fn fallback_trajectory(scene: &Scene, params: &Params, x0: &State) -> (Vec<Input>, Vec<State>) {
    let h = params.step_s;
    let b = &params.bounds;
    let d0 = x0[ix::D];
    let lane = scene
        .road
        .lane_centres
        .iter()
        .copied()
        .min_by(|a, c| (a - d0).abs().total_cmp(&(c - d0).abs()))
        .unwrap_or(d0);
    // Required deceleration to stay behind the nearest vehicle ahead in the lane (others and target now).
    let mut ahead: Vec<Vehicle> = scene.others.clone();
    if let Some(t) = &scene.target {
        ahead.push(t.now);
    }
    let mut a_target: f64 = 0.0;
    for v in ahead
        .iter()
        .filter(|v| (v.d - lane).abs() < 0.5 * (v.width + scene.ego.width) + 0.5 && v.s > x0[ix::S])
    {
        let gap = v.s - x0[ix::S] - 0.5 * (v.length + scene.ego.length) - 2.0;
        let dv = x0[ix::V] - v.vs.max(0.0);
        if dv > 0.0 {
            let need = if gap > 0.1 {
                -(dv * dv) / (2.0 * gap)
            } else {
                params.fallback.emergency_accel
            };
            a_target = a_target.min(need);
        }
    }
    a_target = a_target
        .max(params.fallback.emergency_accel)
        .max(b.accel_min);
    let mut x = *x0;
    let mut inputs = Vec::with_capacity(params.horizon);
    let mut states = Vec::with_capacity(params.horizon);
    for _ in 0..params.horizon {
        // Stop braking as the speed reaches zero.
        let want_a = if x[ix::V] + a_target * h <= 0.0 {
            -x[ix::V] / h
        } else {
            a_target
        };
        let js = ((want_a - x[ix::A]) / h).clamp(-b.jerk_lon_max, b.jerk_lon_max);
        let want_ad =
            (-(x[ix::D] - lane) - 1.8 * x[ix::VD]).clamp(-b.lateral_accel_max, b.lateral_accel_max);
        let jd = ((want_ad - x[ix::AD]) / h).clamp(-b.jerk_lat_max, b.jerk_lat_max);
        let u = [js, jd];
        x = step(&x, &u, h);
        if x[ix::V] < 0.0 {
            x[ix::V] = 0.0;
        }
        inputs.push(u);
        states.push(x);
    }
    (inputs, states)
}

fn human_plan(scene: &Scene, params: &Params) -> Result<Plan, PlanError> {
    let pos = scene.human.as_ref().ok_or_else(|| {
        PlanError::Input("the human planner needs the logged ego trajectory".into())
    })?;
    let h = params.step_s;
    let x0 = scene.ego.state;
    let mut prev = x0;
    let mut states = Vec::new();
    let mut inputs = Vec::new();
    for p in pos {
        let mut x = [0.0; 6];
        x[ix::S] = p[0];
        x[ix::D] = p[1];
        x[ix::V] = (p[0] - prev[ix::S]) / h;
        x[ix::VD] = (p[1] - prev[ix::D]) / h;
        x[ix::A] = (x[ix::V] - prev[ix::V]) / h;
        x[ix::AD] = (x[ix::VD] - prev[ix::VD]) / h;
        inputs.push([(x[ix::A] - prev[ix::A]) / h, (x[ix::AD] - prev[ix::AD]) / h]);
        states.push(x);
        prev = x;
    }
    let cost = branch_cost(params, &states, &inputs, scene.v_ref, scene.d_ref, 0.0);
    Ok(Plan {
        planner: PlannerKind::Human,
        fallback: false,
        topology: "human".into(),
        step_s: h,
        shared_prefix: params.shared_prefix,
        initial_state: x0,
        executed_input: inputs[0],
        cost,
        slack_sum: 0.0,
        scp_iterations: 0,
        solver_iterations: 0,
        solve_time_ms: None,
        candidates: Vec::new(),
        branches: vec![Branch {
            probability: 1.0,
            mode: None,
            cost,
            slack_sum: 0.0,
            inputs,
            states,
        }],
    })
}

/// Plans one scene.
pub fn plan_with(
    scene: &Scene,
    params: &Params,
    kind: PlannerKind,
    opts: &PlanOptions,
) -> Result<Plan, PlanError> {
    params.validate().map_err(PlanError::Params)?;
    scene.validate(params)?;
    if kind == PlannerKind::Human {
        return human_plan(scene, params);
    }
    let t0 = Instant::now();
    let x0 = sanitised_x0(scene, params);
    let specs = branches(scene, params, kind)?;
    let data = problem_data(scene, params, x0, &specs);
    let nb = specs.len();
    let mut starts: Vec<Start> = vec![
        (
            "ahead".into(),
            1.0,
            vec![initial_guess(&x0, params, 1.0, data.d_ref); nb],
        ),
        (
            "behind".into(),
            -1.0,
            vec![initial_guess(&x0, params, -2.0, data.d_ref); nb],
        ),
    ];
    if let Some(w) = &opts.warm_start {
        if !w.fallback && !w.branches.is_empty() {
            let shifted = |b: &Branch| -> Vec<[f64; 2]> {
                let mut v: Vec<[f64; 2]> = b
                    .states
                    .iter()
                    .skip(1)
                    .map(|x| [x[ix::S], x[ix::D]])
                    .collect();
                let last = *b.states.last().expect("non-empty");
                let next = step(&last, &[0.0, 0.0], params.step_s);
                v.push([next[ix::S], next[ix::D]]);
                v
            };
            let guess = (0..nb)
                .map(|i| shifted(&w.branches[i % w.branches.len()]))
                .collect();
            starts.push(("warm".into(), 1.0, guess));
        }
    }
    // Screen every start on one SCP iteration, then run the starts to convergence in order of
    // that first objective, stopping at the first whose plan is free of slack.
    let mut runs: Vec<Run> = starts
        .into_iter()
        .map(|(name, side, g)| {
            let mut r = Run::new(name, side, g);
            r.advance(&data, 1);
            r
        })
        .collect();
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by(|&a, &b| runs[a].objective().total_cmp(&runs[b].objective()));
    for &i in &order {
        runs[i].advance(&data, usize::MAX);
        if runs[i].finish(&data).clean(params) {
            break;
        }
    }
    // A start left after its screening iteration is listed, not chosen.
    let solved: Vec<(bool, Solved)> = runs.iter().map(|r| (r.done, r.finish(&data))).collect();
    let candidates: Vec<Candidate> = solved.iter().map(|s| s.1.cand.clone()).collect();
    let scp_iterations = candidates.iter().map(|c| c.scp_iterations).sum();
    let solver_iterations = candidates.iter().map(|c| c.solver_iterations).sum();
    let best = solved
        .into_iter()
        .filter(|(done, s)| *done && s.clean(params))
        .map(|(_, s)| s)
        .min_by(|a, b| a.cand.cost.total_cmp(&b.cand.cost));
    let (fallback, topology, branches) = match best {
        Some(s) => (false, s.cand.topology.clone(), s.branches),
        None => {
            let (inputs, states) = fallback_trajectory(scene, params, &x0);
            let cost = branch_cost(params, &states, &inputs, data.v_ref, data.d_ref, 0.0);
            (
                true,
                "fallback".to_string(),
                vec![Branch {
                    probability: 1.0,
                    mode: None,
                    cost,
                    slack_sum: 0.0,
                    inputs,
                    states,
                }],
            )
        }
    };
    let cost = branches.iter().map(|b| b.probability * b.cost).sum();
    let slack_sum = branches.iter().map(|b| b.slack_sum).sum();
    let elapsed = t0.elapsed().as_secs_f64() * 1e3;
    Ok(Plan {
        planner: kind,
        fallback,
        topology,
        step_s: params.step_s,
        shared_prefix: params.shared_prefix,
        initial_state: x0,
        executed_input: branches[0].inputs[0],
        cost,
        slack_sum,
        scp_iterations,
        solver_iterations,
        solve_time_ms: if opts.no_timing { None } else { Some(elapsed) },
        candidates,
        branches,
    })
}

/// The first QP of the planner's "ahead" start as a tree (for solver comparisons).
pub fn first_qp(scene: &Scene, params: &Params, kind: PlannerKind) -> Result<TreeQp, PlanError> {
    params.validate().map_err(PlanError::Params)?;
    scene.validate(params)?;
    if kind == PlannerKind::Human {
        return Err(PlanError::Input("the human planner has no QP".into()));
    }
    let x0 = sanitised_x0(scene, params);
    let specs = branches(scene, params, kind)?;
    let data = problem_data(scene, params, x0, &specs);
    let guess = vec![initial_guess(&x0, params, 1.0, data.d_ref); specs.len()];
    Ok(problem::build(&data, &guess, 1.0).tree)
}

/// [`first_qp`] in the general form, as exported for an outside solver (the OSQP peer), with
/// the objective of the configured solver.
pub fn export_first_qp(
    scene: &Scene,
    params: &Params,
    kind: PlannerKind,
) -> Result<(crate::QpData, f64), PlanError> {
    let tree = first_qp(scene, params, kind)?;
    let sol = match params.scp.solver {
        QpSolver::Riccati => crate::tree_qp::solve(&tree, &Default::default()),
        QpSolver::Clarabel => problem::solve_clarabel(&tree),
    };
    if !sol.ok {
        return Err(PlanError::Solver(sol.status));
    }
    Ok((tree.to_sparse(), sol.objective))
}

/// What every QP of one plan call shares.
fn problem_data<'a>(
    scene: &Scene,
    params: &'a Params,
    x0: State,
    specs: &'a [BranchSpec],
) -> ProblemData<'a> {
    let half_w = scene.ego.width / 2.0;
    let d0 = x0[ix::D];
    ProblemData {
        params,
        x0,
        branches: specs,
        v_ref: scene.v_ref.clamp(0.0, params.bounds.speed_max),
        d_ref: scene.d_ref,
        d_lo: (scene.road.d_min + half_w).min(d0 - 0.25),
        d_hi: (scene.road.d_max - half_w).max(d0 + 0.25),
    }
}

/// Open-loop rollout helper for callers: states from `x0` under `inputs`.
pub fn simulate(x0: &State, inputs: &[Input], params: &Params) -> Vec<State> {
    rollout(x0, inputs, params.step_s)
}
