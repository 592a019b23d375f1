//! Contingency planning on multimodal predictions (MMnTP paper, section V).
//!
//! Given the N predicted modes of one target vehicle (each a probability and per-step Gaussian
//! positions in the ego's road frame), plan N ego trajectories, one per mode, that share their
//! first input (or a prefix of `shared_prefix` inputs). The ego is a jerk-driven triple integrator
//! per road axis; the target is kept out by a linearised, chance-tightened ellipse; the problem
//! is solved as a short sequence of convex QPs with Clarabel from two topology starts (ahead of,
//! behind the target), with a keep-lane brake as the reported fallback.
//!
//! No dependency on any predictor: [`Scene`] is plain data.

pub mod collision;
pub mod model;
pub mod params;
pub mod planner;
pub mod problem;
pub mod scene;
pub mod tree_qp;

pub use params::{Params, QpSolver};
pub use planner::{
    branch_cost, export_first_qp, fallback_trajectory, first_qp, plan, plan_with, Branch,
    Candidate, Plan, PlanOptions, PlannerKind,
};
pub use scene::{Ego, Mode, Road, Scene, Target, Vehicle};
pub use tree_qp::{QpData, TreeQp};

/// Everything that can go wrong in a plan call.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The scene or prediction is malformed (the message names the part).
    #[error("bad planner input: {0}")]
    Input(String),
    /// The parameter file is malformed.
    #[error("bad planner parameters: {0}")]
    Params(String),
    /// The QP solver failed where no fallback applies.
    #[error("QP solver: {0}")]
    Solver(String),
}
