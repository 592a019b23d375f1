//! One convex QP of the SCP loop: the plan tree's stages, their cost and rows as a
//! [`TreeQp`], solved by the tree's interior-point method ([`crate::tree_qp::solve`]) or, as
//! the reference, by Clarabel on its general sparse form (`min 1/2 z'Pz + q'z  s.t.
//! Az + s = b`, `s` in the zero cone for the dynamics and the non-negative cone for the rest).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};

use crate::collision::half_plane;
use crate::model::{ix, Input, State};
use crate::params::QpSolver;
use crate::tree_qp::{self, IpmSettings, Node, QpData, Row, TreeQp, TreeSolution};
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

/// Collision rows whose linearisation point lies this many ellipse radii (in the ellipse's
/// own scaling) from the obstacle are left out: one SCP step cannot get there. The final
/// answer is checked against the left-out rows by the SCP loop's next iteration.
pub(crate) const SCREEN_RADII: f64 = 3.0;

/// The plan tree's QP and where each branch lives in it.
#[derive(Debug, Clone)]
pub(crate) struct PlanQp {
    pub tree: TreeQp,
    /// Per branch: its node at each step `1..=H` (the shared prefix's nodes are everyone's).
    pub paths: Vec<Vec<usize>>,
    /// Per node, per slack: the branch whose collision row it softens.
    pub slack_branch: Vec<Vec<usize>>,
}

/// `1/2 q x^2 + l x + c` for the cost term `weight * (x - target)^2`.
fn add_quadratic(q: &mut f64, l: &mut f64, constant: &mut f64, weight: f64, target: f64) {
    *q += 2.0 * weight;
    *l += -2.0 * weight * target;
    *constant += weight * target * target;
}

/// The QP of one SCP iteration, linearised at `p_bar` (per branch, per step `[s, d]`), the
/// collision half-planes on the `side` of the topology start.
pub(crate) fn build(data: &ProblemData, p_bar: &[Vec<[f64; 2]>], side: f64) -> PlanQp {
    let prm = data.params;
    let h = prm.horizon;
    let kb = prm.shared_prefix;
    let nb = data.branches.len();
    let w = &prm.weights;
    let bd = &prm.bounds;
    let col = &prm.collision;
    let tan = bd.heading_max.tan();
    let mut constant = 0.0;
    let mut nodes: Vec<Node> = Vec::with_capacity(kb + nb * (h - kb));
    let mut slack_branch: Vec<Vec<usize>> = Vec::with_capacity(nodes.capacity());
    let mut paths: Vec<Vec<usize>> = vec![Vec::with_capacity(h); nb];
    // The node of step k for the branches `owners`, child of `parent`.
    let mut add_node = |k: usize, parent: Option<usize>, owners: &[usize]| -> usize {
        let mut node = Node {
            parent,
            qx: [0.0; 6],
            lx: [0.0; 6],
            ru: [0.0; 2],
            lu: [0.0; 2],
            slack_cost: Vec::new(),
            rows: Vec::new(),
        };
        let mut owner_of_slack = Vec::new();
        let tf = if k == h { 1.0 + w.terminal_factor } else { 1.0 };
        for &i in owners {
            let p = data.branches[i].weight;
            let (qx, lx) = (&mut node.qx, &mut node.lx);
            add_quadratic(
                &mut qx[ix::V],
                &mut lx[ix::V],
                &mut constant,
                p * w.speed * tf,
                data.v_ref,
            );
            add_quadratic(
                &mut qx[ix::D],
                &mut lx[ix::D],
                &mut constant,
                p * w.lateral * tf,
                data.d_ref,
            );
            add_quadratic(
                &mut qx[ix::VD],
                &mut lx[ix::VD],
                &mut constant,
                p * w.lateral_speed * tf,
                0.0,
            );
            add_quadratic(
                &mut qx[ix::A],
                &mut lx[ix::A],
                &mut constant,
                p * w.accel,
                0.0,
            );
            add_quadratic(
                &mut qx[ix::AD],
                &mut lx[ix::AD],
                &mut constant,
                p * w.lateral_accel,
                0.0,
            );
            add_quadratic(
                &mut node.ru[0],
                &mut node.lu[0],
                &mut constant,
                p * w.jerk_lon,
                0.0,
            );
            add_quadratic(
                &mut node.ru[1],
                &mut node.lu[1],
                &mut constant,
                p * w.jerk_lat,
                0.0,
            );
        }
        let rows = &mut node.rows;
        rows.push(Row::input([1.0, 0.0], bd.jerk_lon_max));
        rows.push(Row::input([-1.0, 0.0], bd.jerk_lon_max));
        rows.push(Row::input([0.0, 1.0], bd.jerk_lat_max));
        rows.push(Row::input([0.0, -1.0], bd.jerk_lat_max));
        let unit = |c: usize, v: f64| {
            let mut x = [0.0; 6];
            x[c] = v;
            x
        };
        for (c, hi, lo) in [
            (ix::V, bd.speed_max, 0.0),
            (ix::A, bd.accel_max, bd.accel_min),
            (ix::AD, bd.lateral_accel_max, -bd.lateral_accel_max),
            (ix::D, data.d_hi, data.d_lo),
        ] {
            rows.push(Row::state(unit(c, 1.0), None, hi));
            rows.push(Row::state(unit(c, -1.0), None, -lo));
        }
        // |vd| <= tan(heading_max) v.
        for sign in [1.0, -1.0] {
            let mut x = [0.0; 6];
            x[ix::VD] = sign;
            x[ix::V] = -tan;
            rows.push(Row::state(x, None, 0.0));
        }
        for &i in owners {
            let br = &data.branches[i];
            for tr in &br.tracks {
                let pb = p_bar[i][k - 1];
                if crate::collision::ellipse_value(pb, tr.means[k - 1], tr.alpha)
                    > SCREEN_RADII * SCREEN_RADII
                {
                    continue;
                }
                let hp = half_plane(
                    pb,
                    tr.means[k - 1],
                    &tr.covs[k - 1],
                    tr.alpha,
                    col.eps,
                    col.tightening_cap,
                    side,
                );
                let sl = node.slack_cost.len();
                node.slack_cost.push(br.weight * w.slack);
                owner_of_slack.push(i);
                node.rows.push(Row::state([0.0; 6], Some((sl, -1.0)), 0.0));
                let mut x = [0.0; 6];
                x[ix::S] = -hp.normal[0];
                x[ix::D] = -hp.normal[1];
                node.rows.push(Row::state(x, Some((sl, -1.0)), -hp.offset));
            }
        }
        nodes.push(node);
        slack_branch.push(owner_of_slack);
        nodes.len() - 1
    };
    let everyone: Vec<usize> = (0..nb).collect();
    let mut parent = None;
    for k in 1..=kb {
        let j = add_node(k, parent, &everyone);
        for path in paths.iter_mut() {
            path.push(j);
        }
        parent = Some(j);
    }
    for (i, path) in paths.iter_mut().enumerate() {
        let mut parent_i = parent;
        for k in kb + 1..=h {
            let j = add_node(k, parent_i, &[i]);
            path.push(j);
            parent_i = Some(j);
        }
    }
    PlanQp {
        tree: TreeQp {
            step_s: prm.step_s,
            x0: data.x0,
            nodes,
            constant,
        },
        paths,
        slack_branch,
    }
}

/// A solved QP, per branch.
#[derive(Debug, Clone)]
pub(crate) struct QpSolution {
    /// Per branch: inputs `u_0..u_{H-1}` and the sum of its (non-negative) slacks.
    pub branches: Vec<(Vec<Input>, f64)>,
    pub objective: f64,
    pub iterations: u32,
    pub ok: bool,
    pub status: String,
}

/// The interior-point method's tolerances inside the SCP loop: 1e-6 relative on the gap
/// (the plan's cost to a millionth; its positions move by far less than the loop's 0.05 m
/// convergence test), 1e-4 on the stationarity residual.
fn plan_settings() -> IpmSettings {
    IpmSettings {
        tolerance: 1e-6,
        dual_tolerance: 1e-4,
        ..IpmSettings::default()
    }
}

/// Solves with the configured solver.
pub(crate) fn solve(qp: &PlanQp, solver: QpSolver) -> QpSolution {
    let sol = match solver {
        QpSolver::Riccati => tree_qp::solve(&qp.tree, &plan_settings()),
        QpSolver::Clarabel => solve_clarabel(&qp.tree),
    };
    let branches = qp
        .paths
        .iter()
        .enumerate()
        .map(|(i, path)| {
            let inputs: Vec<Input> = path.iter().map(|&j| sol.u[j]).collect();
            let slack = path
                .iter()
                .flat_map(|&j| {
                    qp.slack_branch[j]
                        .iter()
                        .zip(&sol.slack[j])
                        .filter(move |(b, _)| **b == i)
                        .map(|(_, s)| s.max(0.0))
                })
                .sum();
            (inputs, slack)
        })
        .collect();
    QpSolution {
        branches,
        objective: sol.objective,
        iterations: sol.iterations,
        ok: sol.ok,
        status: sol.status,
    }
}

/// The tree QP solved by Clarabel on its general form (the reference solver), with Clarabel's
/// default tolerances (1e-8).
pub fn solve_clarabel(tree: &TreeQp) -> TreeSolution {
    solve_clarabel_to(tree, 1e-8)
}

/// [`solve_clarabel`] with the gap and feasibility tolerances `tol`.
pub fn solve_clarabel_to(tree: &TreeQp, tol: f64) -> TreeSolution {
    let qp = tree.to_sparse();
    let (z, objective, iterations, ok, status) = solve_sparse(&qp, tol);
    let (u, x, slack) = tree.from_sparse_solution(&z);
    TreeSolution {
        u,
        x,
        slack,
        objective,
        iterations,
        ok,
        status,
    }
}

/// Clarabel on a general QP to tolerance `tol`: solution, objective (the constant included),
/// iterations, status.
pub fn solve_sparse(qp: &QpData, tol: f64) -> (Vec<f64>, f64, u32, bool, String) {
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
        tol_gap_abs: tol,
        tol_gap_rel: tol,
        tol_feas: tol,
        ..Default::default()
    };
    let mut solver = match DefaultSolver::new(&p, &qp.q, &a, &qp.b, &cones, settings) {
        Ok(s) => s,
        Err(e) => return (vec![0.0; qp.n], f64::NAN, 0, false, format!("{e}")),
    };
    solver.solve();
    let s = &solver.solution;
    let ok = matches!(s.status, SolverStatus::Solved | SolverStatus::AlmostSolved);
    (
        s.x.clone(),
        s.obj_val + qp.constant,
        s.iterations,
        ok,
        format!("{:?}", s.status),
    )
}

fn split(t: &[(usize, usize, f64)]) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    (
        t.iter().map(|x| x.0).collect(),
        t.iter().map(|x| x.1).collect(),
        t.iter().map(|x| x.2).collect(),
    )
}
