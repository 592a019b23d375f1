//! The interior-point method of [`TreeQp`]: Mehrotra's predictor-corrector, each Newton step a
//! Riccati recursion backwards over the tree and a rollout forwards.
//!
//! Newton system, with `W = diag(lambda / s)` and `r_p = G y + s - g`, `r_c = s lambda - (centring)`:
//! `(H + G'WG) dy + E' nu = -[grad f + G'(lambda + (lambda r_p - r_c) / s)]` under the dynamics
//! `E dy = 0` (the iterate obeys them exactly, so every step does too), then
//! `ds = -r_p - G dy` and `dlambda = (-r_c - lambda ds) / s`. Per node the slacks are eliminated
//! first (their Hessian block is diagonal), leaving a 6x6 state and a 2x2 input block; the
//! dynamics `A = blkdiag(A1, A1)` (upper triangular `A1`) and `B` are applied through their
//! few non-zeros.

// Small dense matrices indexed by row and column read best as index loops.
#![allow(clippy::needless_range_loop)]

use super::{dot6, Node, TreeQp, TreeSolution, M6};
use crate::model::{axis_a, axis_b};

/// Settings of [`solve`].
#[derive(Debug, Clone, Copy)]
pub struct IpmSettings {
    pub max_iterations: u32,
    /// Relative tolerance on the primal residual and the complementarity gap.
    pub tolerance: f64,
    /// Relative tolerance on the dual (stationarity) residual. Looser: near the end the row
    /// weights `lambda / s` of active rows reach 1e15 and more, and the Riccati recursion's
    /// Schur complements lose digits to cancellation, so the stationarity of the iterates
    /// stops improving long after the primal point and the objective have converged.
    pub dual_tolerance: f64,
}

impl Default for IpmSettings {
    fn default() -> Self {
        IpmSettings {
            max_iterations: 60,
            tolerance: 1e-8,
            dual_tolerance: 1e-5,
        }
    }
}

/// The one-axis dynamics' non-zeros: `A1 = [[1, h, h2], [0, 1, h], [0, 0, 1]]`, `B1 = b`.
#[derive(Clone, Copy)]
struct Axis {
    h: f64,
    h2: f64,
    b: [f64; 3],
}

impl Axis {
    fn new(step: f64) -> Axis {
        let a = axis_a(step);
        Axis {
            h: a[0][1],
            h2: a[0][2],
            b: axis_b(step),
        }
    }
    /// `A x + B u`.
    fn next(&self, x: &[f64; 6], u: &[f64; 2]) -> [f64; 6] {
        let mut y = [0.0; 6];
        for (axis, &ua) in u.iter().enumerate() {
            let o = 3 * axis;
            y[o] = x[o] + self.h * x[o + 1] + self.h2 * x[o + 2] + self.b[0] * ua;
            y[o + 1] = x[o + 1] + self.h * x[o + 2] + self.b[1] * ua;
            y[o + 2] = x[o + 2] + self.b[2] * ua;
        }
        y
    }
    /// `A' v`.
    fn at(&self, v: &[f64; 6]) -> [f64; 6] {
        let mut y = [0.0; 6];
        for o in [0, 3] {
            y[o] = v[o];
            y[o + 1] = self.h * v[o] + v[o + 1];
            y[o + 2] = self.h2 * v[o] + self.h * v[o + 1] + v[o + 2];
        }
        y
    }
    /// `B' v`.
    fn bt(&self, v: &[f64; 6]) -> [f64; 2] {
        let b = &self.b;
        [
            b[0] * v[0] + b[1] * v[1] + b[2] * v[2],
            b[0] * v[3] + b[1] * v[4] + b[2] * v[5],
        ]
    }
}

/// One row with its state non-zeros listed.
#[derive(Clone, Copy)]
struct SparseRow {
    u: [f64; 2],
    on_input: bool,
    nx: usize,
    xi: [usize; 6],
    xv: [f64; 6],
    /// Global slack index and coefficient.
    slack: Option<(usize, f64)>,
    rhs: f64,
}

impl SparseRow {
    fn value(&self, u: &[f64; 2], x: &[f64; 6], sig: &[f64]) -> f64 {
        let mut v = if self.on_input {
            self.u[0] * u[0] + self.u[1] * u[1]
        } else {
            0.0
        };
        for k in 0..self.nx {
            v += self.xv[k] * x[self.xi[k]];
        }
        if let Some((a, c)) = self.slack {
            v += c * sig[a];
        }
        v
    }
}

/// The problem in the solver's flat layout, and its workspaces.
struct Solver<'a> {
    nodes: &'a [Node],
    x0: [f64; 6],
    ax: Axis,
    rows: Vec<SparseRow>,
    /// First row and first slack of each node.
    row0: Vec<usize>,
    sl0: Vec<usize>,
    slack_cost: Vec<f64>,
    // Factorisation, per node and per slack.
    quu_inv: Vec<[[f64; 2]; 2]>,
    qux: Vec<[[f64; 6]; 2]>,
    acc: Vec<M6>,
    hxs: Vec<[f64; 6]>,
    hss: Vec<f64>,
    // Linear passes.
    lacc: Vec<[f64; 6]>,
    kff: Vec<[f64; 2]>,
    hsig: Vec<f64>,
}

/// A point or a direction: per node `u`, `x`; per slack `sig`; per row `s`, `lam`.
#[derive(Clone)]
struct Point {
    u: Vec<[f64; 2]>,
    x: Vec<[f64; 6]>,
    sig: Vec<f64>,
    s: Vec<f64>,
    lam: Vec<f64>,
}

impl<'a> Solver<'a> {
    fn new(qp: &'a TreeQp) -> Solver<'a> {
        let n = qp.nodes.len();
        let mut rows = Vec::new();
        let mut row0 = Vec::with_capacity(n);
        let mut sl0 = Vec::with_capacity(n);
        let mut slack_cost = Vec::new();
        for node in &qp.nodes {
            row0.push(rows.len());
            sl0.push(slack_cost.len());
            let base = slack_cost.len();
            for r in &node.rows {
                let mut sr = SparseRow {
                    u: r.u,
                    on_input: r.u.iter().any(|&v| v != 0.0),
                    nx: 0,
                    xi: [0; 6],
                    xv: [0.0; 6],
                    slack: r.slack.map(|(k, c)| (base + k, c)),
                    rhs: r.rhs,
                };
                for (i, &v) in r.x.iter().enumerate() {
                    if v != 0.0 {
                        sr.xi[sr.nx] = i;
                        sr.xv[sr.nx] = v;
                        sr.nx += 1;
                    }
                }
                rows.push(sr);
            }
            slack_cost.extend_from_slice(&node.slack_cost);
        }
        let ns = slack_cost.len();
        Solver {
            nodes: &qp.nodes,
            x0: qp.x0,
            ax: Axis::new(qp.step_s),
            rows,
            row0,
            sl0,
            slack_cost,
            quu_inv: vec![[[0.0; 2]; 2]; n],
            qux: vec![[[0.0; 6]; 2]; n],
            acc: vec![[[0.0; 6]; 6]; n],
            hxs: vec![[0.0; 6]; ns],
            hss: vec![0.0; ns],
            lacc: vec![[0.0; 6]; n],
            kff: vec![[0.0; 2]; n],
            hsig: vec![0.0; ns],
        }
    }

    fn node_rows(&self, j: usize) -> std::ops::Range<usize> {
        let end = self.row0.get(j + 1).copied().unwrap_or(self.rows.len());
        self.row0[j]..end
    }

    fn node_slacks(&self, j: usize) -> std::ops::Range<usize> {
        let end = self
            .sl0
            .get(j + 1)
            .copied()
            .unwrap_or(self.slack_cost.len());
        self.sl0[j]..end
    }

    /// `G y` of every row into `out`.
    fn row_values(&self, p: &Point, out: &mut [f64]) {
        for j in 0..self.nodes.len() {
            for i in self.node_rows(j) {
                out[i] = self.rows[i].value(&p.u[j], &p.x[j], &p.sig);
            }
        }
    }

    /// States of the inputs `p.u` from `x0`.
    fn rollout(&self, p: &mut Point) {
        for j in 0..self.nodes.len() {
            let xp = self.nodes[j].parent.map_or(self.x0, |q| p.x[q]);
            p.x[j] = self.ax.next(&xp, &p.u[j]);
        }
    }

    /// The cost of the point (the constant is added by the caller).
    fn cost(&self, p: &Point) -> f64 {
        let mut f = 0.0;
        for (j, node) in self.nodes.iter().enumerate() {
            for c in 0..6 {
                f += (0.5 * node.qx[c] * p.x[j][c] + node.lx[c]) * p.x[j][c];
            }
            for c in 0..2 {
                f += (0.5 * node.ru[c] * p.u[j][c] + node.lu[c]) * p.u[j][c];
            }
        }
        f + self
            .slack_cost
            .iter()
            .zip(&p.sig)
            .map(|(c, s)| c * s)
            .sum::<f64>()
    }

    /// The largest stationarity residual (of the inputs and slacks; the states' equations
    /// define the dynamics' multipliers, computed backwards) and its scale.
    fn dual_residual(&self, p: &Point, scratch: &mut [[f64; 6]], gs: &mut [f64]) -> (f64, f64) {
        let n = self.nodes.len();
        scratch[..n].fill([0.0; 6]);
        gs.copy_from_slice(&self.slack_cost);
        let (mut res, mut scale) = (0.0f64, 1.0f64);
        for j in (0..n).rev() {
            let node = &self.nodes[j];
            let mut gx = [0.0; 6];
            let mut gu = [0.0; 2];
            for c in 0..6 {
                gx[c] = node.qx[c] * p.x[j][c] + node.lx[c];
            }
            for c in 0..2 {
                gu[c] = node.ru[c] * p.u[j][c] + node.lu[c];
            }
            for i in self.node_rows(j) {
                let r = &self.rows[i];
                let l = p.lam[i];
                if r.on_input {
                    gu[0] += l * r.u[0];
                    gu[1] += l * r.u[1];
                }
                for k in 0..r.nx {
                    gx[r.xi[k]] += l * r.xv[k];
                }
                if let Some((a, c)) = r.slack {
                    gs[a] += l * c;
                    scale = scale.max((l * c).abs());
                }
            }
            let mut nu = scratch[j];
            for c in 0..6 {
                nu[c] -= gx[c];
                scale = scale.max(gx[c].abs());
            }
            if let Some(q) = node.parent {
                let t = self.ax.at(&nu);
                for c in 0..6 {
                    scratch[q][c] += t[c];
                }
            }
            let btnu = self.ax.bt(&nu);
            for c in 0..2 {
                res = res.max((gu[c] - btnu[c]).abs());
                scale = scale.max(gu[c].abs());
            }
        }
        for (g, c) in gs.iter().zip(&self.slack_cost) {
            res = res.max(g.abs());
            scale = scale.max(c.abs());
        }
        (res, scale)
    }

    /// Factorises the Newton matrix for the row weights `w`.
    fn factor(&mut self, w: &[f64]) {
        let n = self.nodes.len();
        let ax = self.ax;
        let b = ax.b;
        self.acc.fill([[0.0; 6]; 6]);
        for j in (0..n).rev() {
            let node = &self.nodes[j];
            let mut p = self.acc[j];
            for c in 0..6 {
                p[c][c] += node.qx[c];
            }
            let mut ruu = [[node.ru[0], 0.0], [0.0, node.ru[1]]];
            let slacks = self.node_slacks(j);
            for a in slacks.clone() {
                self.hxs[a] = [0.0; 6];
                self.hss[a] = 0.0;
            }
            for i in self.node_rows(j) {
                let r = &self.rows[i];
                let wk = w[i];
                if r.on_input {
                    for c in 0..2 {
                        for e in 0..2 {
                            ruu[c][e] += wk * r.u[c] * r.u[e];
                        }
                    }
                    continue;
                }
                for k in 0..r.nx {
                    let wi = wk * r.xv[k];
                    for l in 0..r.nx {
                        p[r.xi[k]][r.xi[l]] += wi * r.xv[l];
                    }
                }
                if let Some((a, c)) = r.slack {
                    self.hss[a] += wk * c * c;
                    for k in 0..r.nx {
                        self.hxs[a][r.xi[k]] += wk * c * r.xv[k];
                    }
                }
            }
            for a in slacks {
                let d = self.hss[a].max(1e-300);
                let hx = self.hxs[a];
                for i in 0..6 {
                    if hx[i] == 0.0 {
                        continue;
                    }
                    let f = hx[i] / d;
                    for l in 0..6 {
                        p[i][l] -= f * hx[l];
                    }
                }
            }
            // M = P A, Qux = B'M, Quu = Ruu + B'PB.
            let mut m = [[0.0; 6]; 6];
            for i in 0..6 {
                for o in [0, 3] {
                    m[i][o] = p[i][o];
                    m[i][o + 1] = ax.h * p[i][o] + p[i][o + 1];
                    m[i][o + 2] = ax.h2 * p[i][o] + ax.h * p[i][o + 1] + p[i][o + 2];
                }
            }
            let mut qux = [[0.0; 6]; 2];
            let mut pb = [[0.0; 2]; 6];
            for col in 0..6 {
                for c in 0..2 {
                    let o = 3 * c;
                    qux[c][col] = b[0] * m[o][col] + b[1] * m[o + 1][col] + b[2] * m[o + 2][col];
                    pb[col][c] = b[0] * p[col][o] + b[1] * p[col][o + 1] + b[2] * p[col][o + 2];
                }
            }
            let mut quu = ruu;
            for c in 0..2 {
                let o = 3 * c;
                for e in 0..2 {
                    quu[c][e] += b[0] * pb[o][e] + b[1] * pb[o + 1][e] + b[2] * pb[o + 2][e];
                }
            }
            let det = quu[0][0] * quu[1][1] - quu[0][1] * quu[1][0];
            let inv = [
                [quu[1][1] / det, -quu[0][1] / det],
                [-quu[1][0] / det, quu[0][0] / det],
            ];
            if let Some(q) = node.parent {
                // A'PA - Qux' Quu^-1 Qux into the parent; A'M through A's non-zeros.
                let mut kq = [[0.0; 6]; 2];
                for c in 0..2 {
                    for col in 0..6 {
                        kq[c][col] = inv[c][0] * qux[0][col] + inv[c][1] * qux[1][col];
                    }
                }
                let tgt = &mut self.acc[q];
                for col in 0..6 {
                    for o in [0, 3] {
                        let (m0, m1, m2) = (m[o][col], m[o + 1][col], m[o + 2][col]);
                        tgt[o][col] += m0;
                        tgt[o + 1][col] += ax.h * m0 + m1;
                        tgt[o + 2][col] += ax.h2 * m0 + ax.h * m1 + m2;
                    }
                    for i in 0..6 {
                        tgt[i][col] -= qux[0][i] * kq[0][col] + qux[1][i] * kq[1][col];
                    }
                }
            }
            self.quu_inv[j] = inv;
            self.qux[j] = qux;
        }
    }

    /// The Newton direction into `d` for the residuals `rp` and the complementarity target
    /// `rc`, with the current factorisation.
    fn direction(&mut self, it: &Point, inv_s: &[f64], rp: &[f64], rc: &[f64], d: &mut Point) {
        let n = self.nodes.len();
        let ax = self.ax;
        self.lacc.fill([0.0; 6]);
        self.hsig.copy_from_slice(&self.slack_cost);
        for j in (0..n).rev() {
            let node = &self.nodes[j];
            let mut hx = [0.0; 6];
            let mut hu = [0.0; 2];
            for c in 0..6 {
                hx[c] = node.qx[c] * it.x[j][c] + node.lx[c] + self.lacc[j][c];
            }
            for c in 0..2 {
                hu[c] = node.ru[c] * it.u[j][c] + node.lu[c];
            }
            for i in self.node_rows(j) {
                let r = &self.rows[i];
                let coef = it.lam[i] + (it.lam[i] * rp[i] - rc[i]) * inv_s[i];
                if r.on_input {
                    hu[0] += coef * r.u[0];
                    hu[1] += coef * r.u[1];
                }
                for k in 0..r.nx {
                    hx[r.xi[k]] += coef * r.xv[k];
                }
                if let Some((a, c)) = r.slack {
                    self.hsig[a] += coef * c;
                }
            }
            for a in self.node_slacks(j) {
                let f = self.hsig[a] / self.hss[a].max(1e-300);
                for c in 0..6 {
                    hx[c] -= self.hxs[a][c] * f;
                }
            }
            let btp = ax.bt(&hx);
            let qu = [hu[0] + btp[0], hu[1] + btp[1]];
            let inv = &self.quu_inv[j];
            let k = [
                -(inv[0][0] * qu[0] + inv[0][1] * qu[1]),
                -(inv[1][0] * qu[0] + inv[1][1] * qu[1]),
            ];
            self.kff[j] = k;
            if let Some(q) = node.parent {
                let ap = ax.at(&hx);
                let qux = &self.qux[j];
                for c in 0..6 {
                    self.lacc[q][c] += ap[c] + qux[0][c] * k[0] + qux[1][c] * k[1];
                }
            }
        }
        for j in 0..n {
            let dxp = self.nodes[j].parent.map_or([0.0; 6], |q| d.x[q]);
            let qux = &self.qux[j];
            let inv = &self.quu_inv[j];
            let qd = [dot6(&qux[0], &dxp), dot6(&qux[1], &dxp)];
            let u = [
                self.kff[j][0] - (inv[0][0] * qd[0] + inv[0][1] * qd[1]),
                self.kff[j][1] - (inv[1][0] * qd[0] + inv[1][1] * qd[1]),
            ];
            d.u[j] = u;
            d.x[j] = ax.next(&dxp, &u);
            for a in self.node_slacks(j) {
                d.sig[a] = -(self.hsig[a] + dot6(&self.hxs[a], &d.x[j])) / self.hss[a].max(1e-300);
            }
        }
        for j in 0..n {
            for i in self.node_rows(j) {
                let g = self.rows[i].value(&d.u[j], &d.x[j], &d.sig);
                d.s[i] = -rp[i] - g;
                d.lam[i] = (-rc[i] - it.lam[i] * d.s[i]) * inv_s[i];
            }
        }
    }
}

/// The largest `alpha` in `(0, 1]` keeping `v + alpha dv >= 0`.
fn max_step(v: &[f64], dv: &[f64]) -> f64 {
    v.iter()
        .zip(dv)
        .filter(|(_, d)| **d < 0.0)
        .map(|(x, d)| -x / d)
        .fold(1.0, f64::min)
}

/// Solves the tree QP (see the module's documentation).
pub fn solve(qp: &TreeQp, settings: &IpmSettings) -> TreeSolution {
    let mut sv = Solver::new(qp);
    let n = qp.nodes.len();
    let m = sv.rows.len();
    let ns = sv.slack_cost.len();
    let mut it = Point {
        u: vec![[0.0; 2]; n],
        x: vec![[0.0; 6]; n],
        sig: vec![0.0; ns],
        s: vec![0.0; m],
        lam: vec![1.0; m],
    };
    sv.rollout(&mut it);
    // Slacks large enough that their rows hold at the start, and on each slack's own row
    // `-sigma <= 0` a multiplier that balances its cost (linear and large: starting it at 1
    // makes the first Newton steps huge and the steps to the boundary tiny); the rows that
    // also act on the state start at 1, so the states' stationarity starts small too.
    for j in 0..n {
        for i in sv.node_rows(j) {
            let r = &sv.rows[i];
            if let Some((a, c)) = r.slack {
                if c < 0.0 {
                    let mut rest = *r;
                    rest.slack = None;
                    let v = rest.value(&it.u[j], &it.x[j], &it.sig);
                    it.sig[a] = it.sig[a].max((v - r.rhs) / -c);
                }
            }
        }
    }
    for v in &mut it.sig {
        *v += 1.0;
    }
    for i in 0..m {
        let r = &sv.rows[i];
        if let (Some((a, c)), 0) = (r.slack, r.nx) {
            it.lam[i] = (sv.slack_cost[a].abs() / c.abs().max(1e-12)).max(1.0);
        }
    }
    let rhs: Vec<f64> = sv.rows.iter().map(|r| r.rhs).collect();
    let rhs_scale = rhs.iter().fold(1.0f64, |a, b| a.max(b.abs()));
    let mut gy = vec![0.0; m];
    sv.row_values(&it, &mut gy);
    for i in 0..m {
        it.s[i] = (rhs[i] - gy[i]).max(1.0);
    }
    let mut aff = it.clone();
    let mut d = it.clone();
    let mut rp = vec![0.0; m];
    let mut rc = vec![0.0; m];
    let mut w = vec![0.0; m];
    let mut inv_s = vec![0.0; m];
    let mut scratch = vec![[0.0; 6]; n];
    let mut slack_gradient = vec![0.0; ns];
    let mut status = "MaxIterations".to_string();
    let mut ok = false;
    let mut iterations = 0;
    let trace = std::env::var_os("MMNTP_IPM_TRACE").is_some();
    for iter in 0..=settings.max_iterations {
        sv.row_values(&it, &mut gy);
        let mut rp_max = 0.0f64;
        let mut gy_scale = rhs_scale;
        for i in 0..m {
            rp[i] = gy[i] + it.s[i] - rhs[i];
            rp_max = rp_max.max(rp[i].abs());
            gy_scale = gy_scale.max(gy[i].abs());
        }
        let (rd_max, rd_scale) = sv.dual_residual(&it, &mut scratch, &mut slack_gradient);
        let gap: f64 = it.s.iter().zip(&it.lam).map(|(s, l)| s * l).sum();
        let f = sv.cost(&it) + qp.constant;
        let tol = settings.tolerance;
        if trace {
            eprintln!("ipm {iter}: f {f:.9e} rp {rp_max:.2e}/{gy_scale:.1e} rd {rd_max:.2e}/{rd_scale:.1e} gap {gap:.2e}");
        }
        if !(f.is_finite() && gap.is_finite()) {
            status = "NumericalError".into();
            break;
        }
        let within = |t: f64, td: f64| {
            rp_max <= t * gy_scale && rd_max <= td * rd_scale && gap <= t * f.abs().max(1.0)
        };
        if within(tol, settings.dual_tolerance) {
            status = "Solved".into();
            ok = true;
            break;
        }
        if iter == settings.max_iterations {
            // Close enough to be used, as Clarabel's "AlmostSolved".
            if within(tol.sqrt(), settings.dual_tolerance.sqrt()) {
                status = "AlmostSolved".into();
                ok = true;
            }
            break;
        }
        iterations += 1;
        for i in 0..m {
            inv_s[i] = 1.0 / it.s[i];
            w[i] = it.lam[i] * inv_s[i];
        }
        sv.factor(&w);
        let mu = gap / m.max(1) as f64;
        // Predictor (affine scaling).
        for i in 0..m {
            rc[i] = it.s[i] * it.lam[i];
        }
        sv.direction(&it, &inv_s, &rp, &rc, &mut aff);
        let alpha_aff = max_step(&it.s, &aff.s).min(max_step(&it.lam, &aff.lam));
        let mu_aff: f64 = (0..m)
            .map(|i| (it.s[i] + alpha_aff * aff.s[i]) * (it.lam[i] + alpha_aff * aff.lam[i]))
            .sum::<f64>()
            / m.max(1) as f64;
        let centring = if mu > 0.0 {
            (mu_aff / mu).powi(3).min(1.0)
        } else {
            0.0
        };
        // Corrector.
        for i in 0..m {
            rc[i] = it.s[i] * it.lam[i] + aff.s[i] * aff.lam[i] - centring * mu;
        }
        sv.direction(&it, &inv_s, &rp, &rc, &mut d);
        let alpha = (0.99 * max_step(&it.s, &d.s).min(max_step(&it.lam, &d.lam))).min(1.0);
        for j in 0..n {
            for c in 0..2 {
                it.u[j][c] += alpha * d.u[j][c];
            }
        }
        for a in 0..ns {
            it.sig[a] += alpha * d.sig[a];
        }
        for i in 0..m {
            it.s[i] += alpha * d.s[i];
            it.lam[i] += alpha * d.lam[i];
        }
        // The step obeys the dynamics; the rollout keeps rounding from accumulating.
        sv.rollout(&mut it);
    }
    let objective = sv.cost(&it) + qp.constant;
    let slack = (0..n).map(|j| it.sig[sv.node_slacks(j)].to_vec()).collect();
    TreeSolution {
        u: it.u,
        x: it.x,
        slack,
        objective,
        iterations,
        ok,
        status,
    }
}
