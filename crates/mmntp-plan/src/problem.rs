//! One convex QP of the SCP loop: the plan tree's variables, cost and linear constraints,
//! assembled as sparse matrices for Clarabel (`min 1/2 z'Pz + q'z  s.t.  Az + s = b`,
//! `s` in the zero cone for the dynamics and the non-negative cone for the rest).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use serde::Serialize;

use crate::collision::half_plane;
use crate::model::{axis_a, axis_b, ix, Input, State};
use crate::Params;

/// A predicted obstacle in one branch: per-step means and covariances and the keep-out ellipse.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    pub means: Vec<[f64; 2]>,
    pub covs: Vec<[[f64; 2]; 2]>,
    pub alpha: [f64; 2],
}

/// One branch of the tree: its probability and the obstacles it must avoid.
#[derive(Debug, Clone)]
pub(crate) struct BranchSpec {
    pub weight: f64,
    pub tracks: Vec<Track>,
    pub mode: Option<usize>,
}

/// Everything fixed within one plan call.
#[derive(Debug)]
pub(crate) struct ProblemData<'a> {
    pub params: &'a Params,
    pub x0: State,
    pub branches: &'a [BranchSpec],
    pub v_ref: f64,
    pub d_ref: f64,
    /// Lateral bounds on the ego's centre.
    pub d_lo: f64,
    pub d_hi: f64,
}

/// Variable layout of the tree.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub h: usize,
    pub kb: usize,
    pub offsets: Vec<usize>,
    /// Per branch, per `t * H + (k - 1)`: the slack column of a collision row that is kept.
    pub slacks: Vec<Vec<Option<usize>>>,
    pub n: usize,
}

impl Layout {
    fn new(h: usize, kb: usize, active: &[Vec<bool>]) -> Layout {
        let mut offsets = Vec::with_capacity(active.len());
        let mut slacks = Vec::with_capacity(active.len());
        let mut n = 2 * kb;
        for act in active {
            offsets.push(n);
            n += 2 * (h - kb) + 6 * h;
            slacks.push(
                act.iter()
                    .map(|&a| {
                        a.then(|| {
                            n += 1;
                            n - 1
                        })
                    })
                    .collect(),
            );
        }
        Layout {
            h,
            kb,
            offsets,
            slacks,
            n,
        }
    }
    /// Column of input component `j` at step `k` (0-based) of branch `i`.
    pub fn input(&self, i: usize, k: usize, j: usize) -> usize {
        if k < self.kb {
            2 * k + j
        } else {
            self.offsets[i] + 2 * (k - self.kb) + j
        }
    }
    /// Column of state component `c` of `x_k`, `k` in 1..=H.
    pub fn state(&self, i: usize, k: usize, c: usize) -> usize {
        self.offsets[i] + 2 * (self.h - self.kb) + 6 * (k - 1) + c
    }
    /// Column of the slack of track `t` at step `k` in 1..=H, if that row is kept.
    pub fn slack(&self, i: usize, t: usize, k: usize) -> Option<usize> {
        self.slacks[i][t * self.h + (k - 1)]
    }
}

/// Collision rows whose linearisation point lies this many ellipse radii (in the ellipse's
/// own scaling) from the obstacle are left out: one SCP step cannot get there. The final
/// answer is checked against the left-out rows by the SCP loop's next iteration.
pub(crate) const SCREEN_RADII: f64 = 3.0;

/// The assembled QP, also the form exported for the OSQP peer.
#[derive(Debug, Clone, Serialize)]
pub struct QpData {
    pub n: usize,
    /// Rows `0..n_eq` are equalities `A z = b`, the rest `A z <= b`.
    pub n_eq: usize,
    pub n_ineq: usize,
    /// Upper triangle of `P` as (row, col, value) triplets.
    pub p_triplets: Vec<(usize, usize, f64)>,
    pub q: Vec<f64>,
    pub a_triplets: Vec<(usize, usize, f64)>,
    pub b: Vec<f64>,
    /// The constant that makes `1/2 z'Pz + q'z + constant` the plan's cost.
    pub constant: f64,
}

struct Rows {
    trip: Vec<(usize, usize, f64)>,
    b: Vec<f64>,
}

impl Rows {
    fn row(&mut self, entries: &[(usize, f64)], rhs: f64) {
        let r = self.b.len();
        for &(c, v) in entries {
            if v != 0.0 {
                self.trip.push((r, c, v));
            }
        }
        self.b.push(rhs);
    }
}

pub(crate) fn build(data: &ProblemData, p_bar: &[Vec<[f64; 2]>], side: f64) -> (Layout, QpData) {
    let prm = data.params;
    let h = prm.horizon;
    let kb = prm.shared_prefix;
    let step = prm.step_s;
    let active: Vec<Vec<bool>> = data
        .branches
        .iter()
        .enumerate()
        .map(|(i, br)| {
            br.tracks
                .iter()
                .flat_map(|tr| {
                    (1..=h).map(move |k| {
                        crate::collision::ellipse_value(p_bar[i][k - 1], tr.means[k - 1], tr.alpha)
                            <= SCREEN_RADII * SCREEN_RADII
                    })
                })
                .collect()
        })
        .collect();
    let lay = Layout::new(h, kb, &active);
    let w = &prm.weights;
    let bd = &prm.bounds;
    let a1 = axis_a(step);
    let b1 = axis_b(step);

    // Cost: diagonal P, linear q, constant so the objective equals the plan cost.
    let mut pd = vec![0.0; lay.n];
    let mut q = vec![0.0; lay.n];
    let mut constant = 0.0;
    let mut quad = |pd: &mut Vec<f64>, q: &mut Vec<f64>, col: usize, weight: f64, target: f64| {
        pd[col] += 2.0 * weight;
        q[col] += -2.0 * weight * target;
        constant += weight * target * target;
    };
    for (i, br) in data.branches.iter().enumerate() {
        let p = br.weight;
        for k in 1..=h {
            let tf = if k == h { 1.0 + w.terminal_factor } else { 1.0 };
            quad(
                &mut pd,
                &mut q,
                lay.state(i, k, ix::V),
                p * w.speed * tf,
                data.v_ref,
            );
            quad(
                &mut pd,
                &mut q,
                lay.state(i, k, ix::D),
                p * w.lateral * tf,
                data.d_ref,
            );
            quad(
                &mut pd,
                &mut q,
                lay.state(i, k, ix::VD),
                p * w.lateral_speed * tf,
                0.0,
            );
            quad(&mut pd, &mut q, lay.state(i, k, ix::A), p * w.accel, 0.0);
            quad(
                &mut pd,
                &mut q,
                lay.state(i, k, ix::AD),
                p * w.lateral_accel,
                0.0,
            );
            let ks = k - 1;
            quad(&mut pd, &mut q, lay.input(i, ks, 0), p * w.jerk_lon, 0.0);
            quad(&mut pd, &mut q, lay.input(i, ks, 1), p * w.jerk_lat, 0.0);
            for t in 0..br.tracks.len() {
                if let Some(c) = lay.slack(i, t, k) {
                    q[c] += p * w.slack;
                }
            }
        }
    }
    let p_triplets: Vec<(usize, usize, f64)> = pd
        .iter()
        .enumerate()
        .filter(|(_, v)| **v != 0.0)
        .map(|(c, v)| (c, c, *v))
        .collect();

    // Dynamics: x_{k+1} - A x_k - B u_k = 0, with x_0 moved to the right-hand side.
    let mut eq = Rows {
        trip: Vec::new(),
        b: Vec::new(),
    };
    for i in 0..data.branches.len() {
        for k in 0..h {
            for axis in 0..2 {
                let o = 3 * axis;
                for r in 0..3 {
                    let mut entries = vec![
                        (lay.state(i, k + 1, o + r), 1.0),
                        (lay.input(i, k, axis), -b1[r]),
                    ];
                    let mut rhs = 0.0;
                    for (c, &arc) in a1[r].iter().enumerate() {
                        if arc == 0.0 {
                            continue;
                        }
                        if k == 0 {
                            rhs += arc * data.x0[o + c];
                        } else {
                            entries.push((lay.state(i, k, o + c), -arc));
                        }
                    }
                    eq.row(&entries, rhs);
                }
            }
        }
    }

    // Bounds and collision rows, all `row . z <= rhs`.
    let mut le = Rows {
        trip: Vec::new(),
        b: Vec::new(),
    };
    let tan = bd.heading_max.tan();
    let input_rows = |le: &mut Rows, col_s: usize, col_d: usize| {
        le.row(&[(col_s, 1.0)], bd.jerk_lon_max);
        le.row(&[(col_s, -1.0)], bd.jerk_lon_max);
        le.row(&[(col_d, 1.0)], bd.jerk_lat_max);
        le.row(&[(col_d, -1.0)], bd.jerk_lat_max);
    };
    for k in 0..kb {
        input_rows(&mut le, lay.input(0, k, 0), lay.input(0, k, 1));
    }
    let col = prm.collision.clone();
    for (i, br) in data.branches.iter().enumerate() {
        for k in kb..h {
            input_rows(&mut le, lay.input(i, k, 0), lay.input(i, k, 1));
        }
        for k in 1..=h {
            let c = |j| lay.state(i, k, j);
            le.row(&[(c(ix::V), 1.0)], bd.speed_max);
            le.row(&[(c(ix::V), -1.0)], 0.0);
            le.row(&[(c(ix::A), 1.0)], bd.accel_max);
            le.row(&[(c(ix::A), -1.0)], -bd.accel_min);
            le.row(&[(c(ix::AD), 1.0)], bd.lateral_accel_max);
            le.row(&[(c(ix::AD), -1.0)], bd.lateral_accel_max);
            le.row(&[(c(ix::D), 1.0)], data.d_hi);
            le.row(&[(c(ix::D), -1.0)], -data.d_lo);
            le.row(&[(c(ix::VD), 1.0), (c(ix::V), -tan)], 0.0);
            le.row(&[(c(ix::VD), -1.0), (c(ix::V), -tan)], 0.0);
            for (t, tr) in br.tracks.iter().enumerate() {
                let Some(sl) = lay.slack(i, t, k) else {
                    continue;
                };
                let hp = half_plane(
                    p_bar[i][k - 1],
                    tr.means[k - 1],
                    &tr.covs[k - 1],
                    tr.alpha,
                    col.eps,
                    col.tightening_cap,
                    side,
                );
                le.row(&[(sl, -1.0)], 0.0);
                le.row(
                    &[
                        (c(ix::S), -hp.normal[0]),
                        (c(ix::D), -hp.normal[1]),
                        (sl, -1.0),
                    ],
                    -hp.offset,
                );
            }
        }
    }
    let n_eq = eq.b.len();
    let n_ineq = le.b.len();
    let mut a_triplets = eq.trip;
    a_triplets.extend(le.trip.into_iter().map(|(r, c, v)| (r + n_eq, c, v)));
    let mut b = eq.b;
    b.extend(le.b);
    let n = lay.n;
    (
        lay,
        QpData {
            n,
            n_eq,
            n_ineq,
            p_triplets,
            q,
            a_triplets,
            b,
            constant,
        },
    )
}

/// A solved QP.
#[derive(Debug, Clone)]
pub(crate) struct QpSolution {
    pub z: Vec<f64>,
    pub objective: f64,
    pub iterations: u32,
    pub ok: bool,
    pub status: String,
}

pub(crate) fn solve(qp: &QpData) -> QpSolution {
    let m = qp.n_eq + qp.n_ineq;
    let (pi, pj, pv) = split(&qp.p_triplets);
    let (ai, aj, av) = split(&qp.a_triplets);
    let p = CscMatrix::new_from_triplets(qp.n, qp.n, pi, pj, pv);
    let a = CscMatrix::new_from_triplets(m, qp.n, ai, aj, av);
    let cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(qp.n_eq), NonnegativeConeT(qp.n_ineq)];
    let settings = DefaultSettings::<f64> {
        verbose: false,
        max_iter: 100,
        presolve_enable: false,
        // One thread: the planner runs inside a loop that owns the other core.
        max_threads: 1,
        ..Default::default()
    };
    let mut solver = match DefaultSolver::new(&p, &qp.q, &a, &qp.b, &cones, settings) {
        Ok(s) => s,
        Err(e) => {
            return QpSolution {
                z: vec![0.0; qp.n],
                objective: f64::NAN,
                iterations: 0,
                ok: false,
                status: format!("{e}"),
            }
        }
    };
    solver.solve();
    let s = &solver.solution;
    let ok = matches!(s.status, SolverStatus::Solved | SolverStatus::AlmostSolved);
    QpSolution {
        z: s.x.clone(),
        objective: s.obj_val + qp.constant,
        iterations: s.iterations,
        ok,
        status: format!("{:?}", s.status),
    }
}

fn split(t: &[(usize, usize, f64)]) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    (
        t.iter().map(|x| x.0).collect(),
        t.iter().map(|x| x.1).collect(),
        t.iter().map(|x| x.2).collect(),
    )
}

/// Per branch: inputs `u_0..u_{H-1}`, states `x_1..x_H` and the slacks.
pub(crate) fn extract(lay: &Layout, z: &[f64]) -> Vec<(Vec<Input>, Vec<State>, f64)> {
    (0..lay.offsets.len())
        .map(|i| {
            let inputs: Vec<Input> = (0..lay.h)
                .map(|k| [z[lay.input(i, k, 0)], z[lay.input(i, k, 1)]])
                .collect();
            let states: Vec<State> = (1..=lay.h)
                .map(|k| {
                    let mut x = [0.0; 6];
                    for (c, v) in x.iter_mut().enumerate() {
                        *v = z[lay.state(i, k, c)];
                    }
                    x
                })
                .collect();
            let slack = lay.slacks[i].iter().flatten().map(|&c| z[c].max(0.0)).sum();
            (inputs, states, slack)
        })
        .collect()
}
