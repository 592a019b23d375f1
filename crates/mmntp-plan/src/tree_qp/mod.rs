//! A convex QP over a tree of stages and its interior-point solver.
//!
//! The plan tree is a chain of shared stages that splits into one chain per branch. Each stage
//! (node) `j` has an input `u_j` (2), the state it leads to, `x_j = A x_parent + B u_j` (6; the
//! root's parent state is the measured `x0`), and a few slack variables `sigma_j` that appear
//! only in its own rows. The cost is separable and diagonal,
//! `1/2 x' diag(qx) x + lx' x + 1/2 u' diag(ru) u + lu' u + slack_cost' sigma`, and every
//! inequality row touches either the node's input or its state and slacks, never both.
//!
//! [`solve`] is a primal-dual interior-point method (Mehrotra's predictor-corrector). The
//! dynamics are kept exactly (the start is a rollout and every step obeys them), the slacks are
//! eliminated per node, and each Newton step is a Riccati recursion backwards over the tree and
//! a rollout forwards: work linear in the number of nodes, where a general sparse solver
//! factors the whole KKT matrix. `TreeQp::to_sparse` gives the same problem as a general QP
//! for Clarabel and for the OSQP peer, which is how the tests check this solver.

// Small dense matrices indexed by row and column read best as index loops.
#![allow(clippy::needless_range_loop)]

use serde::Serialize;

use crate::model::{axis_a, axis_b};

mod ipm;
pub use ipm::{solve, IpmSettings};

/// A 6x6 matrix, row-major.
pub(crate) type M6 = [[f64; 6]; 6];

/// One inequality row `x . x_j + u . u_j + coef * sigma_j[slack] <= rhs` of a node.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub x: [f64; 6],
    pub u: [f64; 2],
    /// The slack this row involves and its coefficient.
    pub slack: Option<(usize, f64)>,
    pub rhs: f64,
}

impl Row {
    /// A row on the input only.
    pub fn input(u: [f64; 2], rhs: f64) -> Row {
        Row {
            x: [0.0; 6],
            u,
            slack: None,
            rhs,
        }
    }
    /// A row on the state (and optionally one slack).
    pub fn state(x: [f64; 6], slack: Option<(usize, f64)>, rhs: f64) -> Row {
        Row {
            x,
            u: [0.0; 2],
            slack,
            rhs,
        }
    }
}

/// One stage of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// The node whose state this one's dynamics start from; `None`: the measured `x0`.
    pub parent: Option<usize>,
    pub qx: [f64; 6],
    pub lx: [f64; 6],
    pub ru: [f64; 2],
    pub lu: [f64; 2],
    /// The linear cost of each slack of this node (its only cost).
    pub slack_cost: Vec<f64>,
    pub rows: Vec<Row>,
}

/// Per node: inputs, states and slacks.
pub type NodeValues = (Vec<[f64; 2]>, Vec<[f64; 6]>, Vec<Vec<f64>>);

/// The whole QP. Nodes are ordered parents before children.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeQp {
    pub step_s: f64,
    pub x0: [f64; 6],
    pub nodes: Vec<Node>,
    /// Added to the objective (the cost's constant terms).
    pub constant: f64,
}

/// A solution: per node its input, state and slacks.
#[derive(Debug, Clone)]
pub struct TreeSolution {
    pub u: Vec<[f64; 2]>,
    pub x: Vec<[f64; 6]>,
    pub slack: Vec<Vec<f64>>,
    pub objective: f64,
    pub iterations: u32,
    pub ok: bool,
    pub status: String,
}

/// The general form of a QP, also the form exported for the OSQP peer:
/// `min 1/2 z'Pz + q'z + constant` s.t. rows `0..n_eq` of `A z = b`, the rest `A z <= b`.
#[derive(Debug, Clone, Serialize)]
pub struct QpData {
    pub n: usize,
    pub n_eq: usize,
    pub n_ineq: usize,
    /// Upper triangle of `P` as (row, col, value) triplets.
    pub p_triplets: Vec<(usize, usize, f64)>,
    pub q: Vec<f64>,
    pub a_triplets: Vec<(usize, usize, f64)>,
    pub b: Vec<f64>,
    pub constant: f64,
}

/// The dynamics of one step: `A = blkdiag(A1, A1)`, `B = blkdiag(B1, B1)`.
pub(crate) fn dynamics(h: f64) -> (M6, [[f64; 2]; 6]) {
    let a1 = axis_a(h);
    let b1 = axis_b(h);
    let mut a = [[0.0; 6]; 6];
    let mut b = [[0.0; 2]; 6];
    for axis in 0..2 {
        let o = 3 * axis;
        for r in 0..3 {
            for c in 0..3 {
                a[o + r][o + c] = a1[r][c];
            }
            b[o + r][axis] = b1[r];
        }
    }
    (a, b)
}

pub(crate) fn mv(a: &M6, x: &[f64; 6]) -> [f64; 6] {
    let mut y = [0.0; 6];
    for r in 0..6 {
        y[r] = (0..6).map(|c| a[r][c] * x[c]).sum();
    }
    y
}

pub(crate) fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (0..6).map(|i| a[i] * b[i]).sum()
}

impl TreeQp {
    /// The cost of a point (the constant included).
    pub fn objective(&self, u: &[[f64; 2]], x: &[[f64; 6]], slack: &[Vec<f64>]) -> f64 {
        let mut f = self.constant;
        for (j, n) in self.nodes.iter().enumerate() {
            for c in 0..6 {
                f += 0.5 * n.qx[c] * x[j][c] * x[j][c] + n.lx[c] * x[j][c];
            }
            for c in 0..2 {
                f += 0.5 * n.ru[c] * u[j][c] * u[j][c] + n.lu[c] * u[j][c];
            }
            f += n
                .slack_cost
                .iter()
                .zip(&slack[j])
                .map(|(c, s)| c * s)
                .sum::<f64>();
        }
        f
    }

    /// Column offsets of each node's `[u (2), x (6), sigma]` in the general form.
    fn columns(&self) -> (Vec<usize>, usize) {
        let mut offsets = Vec::with_capacity(self.nodes.len());
        let mut n = 0;
        for node in &self.nodes {
            offsets.push(n);
            n += 8 + node.slack_cost.len();
        }
        (offsets, n)
    }

    /// The same problem as a general sparse QP: per node the columns `[u, x, sigma]`; the
    /// dynamics as equalities (six per node), then every row.
    pub fn to_sparse(&self) -> QpData {
        let (off, n) = self.columns();
        let (a, b) = dynamics(self.step_s);
        let mut p_triplets = Vec::new();
        let mut q = vec![0.0; n];
        for (j, node) in self.nodes.iter().enumerate() {
            let o = off[j];
            for c in 0..2 {
                if node.ru[c] != 0.0 {
                    p_triplets.push((o + c, o + c, node.ru[c]));
                }
                q[o + c] = node.lu[c];
            }
            for c in 0..6 {
                if node.qx[c] != 0.0 {
                    p_triplets.push((o + 2 + c, o + 2 + c, node.qx[c]));
                }
                q[o + 2 + c] = node.lx[c];
            }
            for (k, &c) in node.slack_cost.iter().enumerate() {
                q[o + 8 + k] = c;
            }
        }
        let mut a_triplets = Vec::new();
        let mut rhs = Vec::new();
        // x_j - A x_parent - B u_j = 0, with x0 on the right-hand side at the root.
        for (j, node) in self.nodes.iter().enumerate() {
            let o = off[j];
            let ax0 = mv(&a, &self.x0);
            for r in 0..6 {
                let row = rhs.len();
                a_triplets.push((row, o + 2 + r, 1.0));
                for c in 0..2 {
                    if b[r][c] != 0.0 {
                        a_triplets.push((row, o + c, -b[r][c]));
                    }
                }
                match node.parent {
                    Some(p) => {
                        for c in 0..6 {
                            if a[r][c] != 0.0 {
                                a_triplets.push((row, off[p] + 2 + c, -a[r][c]));
                            }
                        }
                        rhs.push(0.0);
                    }
                    None => rhs.push(ax0[r]),
                }
            }
        }
        let n_eq = rhs.len();
        for (j, node) in self.nodes.iter().enumerate() {
            let o = off[j];
            for r in &node.rows {
                let row = rhs.len();
                for c in 0..2 {
                    if r.u[c] != 0.0 {
                        a_triplets.push((row, o + c, r.u[c]));
                    }
                }
                for c in 0..6 {
                    if r.x[c] != 0.0 {
                        a_triplets.push((row, o + 2 + c, r.x[c]));
                    }
                }
                if let Some((k, coef)) = r.slack {
                    a_triplets.push((row, o + 8 + k, coef));
                }
                rhs.push(r.rhs);
            }
        }
        QpData {
            n,
            n_eq,
            n_ineq: rhs.len() - n_eq,
            p_triplets,
            q,
            a_triplets,
            b: rhs,
            constant: self.constant,
        }
    }

    /// Splits a general-form solution vector back into nodes.
    pub fn from_sparse_solution(&self, z: &[f64]) -> NodeValues {
        let (off, _) = self.columns();
        let mut u = Vec::with_capacity(self.nodes.len());
        let mut x = Vec::with_capacity(self.nodes.len());
        let mut s = Vec::with_capacity(self.nodes.len());
        for (j, node) in self.nodes.iter().enumerate() {
            let o = off[j];
            u.push([z[o], z[o + 1]]);
            let mut xs = [0.0; 6];
            xs.copy_from_slice(&z[o + 2..o + 8]);
            x.push(xs);
            s.push(z[o + 8..o + 8 + node.slack_cost.len()].to_vec());
        }
        (u, x, s)
    }
}
