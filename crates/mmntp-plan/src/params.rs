//! Planner parameters: one TOML file, every key with the PLANNER.md section 4 default.

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::PlanError;

/// The defaults shipped with the crate (`config/plan.default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../config/plan.default.toml");

/// Every setting of the planner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Step of the time grid, seconds.
    pub step_s: f64,
    /// Number of planned steps; every prediction must have this many.
    pub horizon: usize,
    /// Steps of input shared by all branches (K_b >= 1).
    pub shared_prefix: usize,
    /// Modes below this probability are dropped and the rest renormalised.
    pub min_mode_probability: f64,
    pub weights: Weights,
    pub bounds: Bounds,
    pub collision: CollisionParams,
    pub scp: ScpParams,
    pub fallback: FallbackParams,
}

/// Cost weights of `J` (PLANNER.md 3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    pub speed: f64,
    pub lateral: f64,
    pub accel: f64,
    pub lateral_accel: f64,
    pub lateral_speed: f64,
    pub jerk_lon: f64,
    pub jerk_lat: f64,
    /// Extra weight on the last step's speed, lateral position and lateral speed, as a multiple of the stage weight.
    pub terminal_factor: f64,
    /// Linear cost per metre of collision slack.
    pub slack: f64,
}

/// Hard bounds on the ego's states and inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Bounds {
    pub speed_max: f64,
    pub accel_min: f64,
    pub accel_max: f64,
    pub lateral_accel_max: f64,
    pub jerk_lon_max: f64,
    pub jerk_lat_max: f64,
    pub heading_max: f64,
}

/// Collision model: ellipse margins, chance level, which other vehicles count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollisionParams {
    pub eps: f64,
    pub margin_lon: f64,
    pub margin_lat: f64,
    pub tightening_cap: f64,
    pub others_range: f64,
    pub default_length: f64,
    pub default_width: f64,
}

/// Sequential convex programming loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScpParams {
    pub max_iterations: usize,
    pub tolerance: f64,
    pub slack_tolerance: f64,
    /// The QP solver of each iteration.
    pub solver: QpSolver,
}

/// Which solver runs each QP of the SCP loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QpSolver {
    /// The plan tree's own interior-point method: Riccati recursions over the tree.
    Riccati,
    /// Clarabel on the general sparse form (the reference the tests check the other against).
    Clarabel,
}

/// The always-feasible fallback.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackParams {
    pub emergency_accel: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            step_s: mmntp_vocab::STEP_S,
            horizon: 25,
            shared_prefix: 1,
            min_mode_probability: 0.02,
            weights: Weights::default(),
            bounds: Bounds::default(),
            collision: CollisionParams::default(),
            scp: ScpParams::default(),
            fallback: FallbackParams::default(),
        }
    }
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            speed: 1.0,
            lateral: 5.0,
            accel: 5.0,
            lateral_accel: 20.0,
            lateral_speed: 1.0,
            jerk_lon: 1.0,
            jerk_lat: 1.0,
            terminal_factor: 10.0,
            slack: 1.0e6,
        }
    }
}

impl Default for Bounds {
    fn default() -> Self {
        Bounds {
            speed_max: 40.0,
            accel_min: -8.0,
            accel_max: 3.0,
            lateral_accel_max: 4.0,
            jerk_lon_max: 15.0,
            jerk_lat_max: 15.0,
            heading_max: 0.15,
        }
    }
}

impl Default for CollisionParams {
    fn default() -> Self {
        CollisionParams {
            eps: 0.05,
            margin_lon: 1.0,
            margin_lat: 0.3,
            tightening_cap: 2.0,
            others_range: 60.0,
            default_length: 5.0,
            default_width: 2.0,
        }
    }
}

impl Default for ScpParams {
    fn default() -> Self {
        ScpParams {
            max_iterations: 5,
            tolerance: 0.05,
            slack_tolerance: 1.0e-3,
            solver: QpSolver::Riccati,
        }
    }
}

impl Default for FallbackParams {
    fn default() -> Self {
        FallbackParams {
            emergency_accel: -6.0,
        }
    }
}

impl Params {
    /// Parses a TOML document; keys left out keep their defaults.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Params, PlanError> {
        let p: Params =
            toml::from_str(text).map_err(|e| PlanError::Params(format!("{origin}: {e}")))?;
        p.validate()
            .map_err(|e| PlanError::Params(format!("{origin}: {e}")))?;
        Ok(p)
    }

    /// Reads and parses a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Params, PlanError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| PlanError::Params(format!("{}: {e}", path.display())))?;
        Params::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks the values the planner relies on.
    pub fn validate(&self) -> Result<(), String> {
        let finite_pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a positive number, got {v}"))
            }
        };
        finite_pos("step_s", self.step_s)?;
        if self.horizon == 0 {
            return Err("horizon must be at least 1".into());
        }
        if self.shared_prefix == 0 || self.shared_prefix > self.horizon {
            return Err(format!(
                "shared_prefix must be in 1..={}, got {}",
                self.horizon, self.shared_prefix
            ));
        }
        if !(0.0..1.0).contains(&self.min_mode_probability) {
            return Err("min_mode_probability must be in [0, 1)".into());
        }
        if !(self.collision.eps > 0.0 && self.collision.eps <= 0.5) {
            return Err(format!(
                "collision.eps must be in (0, 0.5], got {}",
                self.collision.eps
            ));
        }
        let w = &self.weights;
        for (n, v) in [
            ("weights.speed", w.speed),
            ("weights.lateral", w.lateral),
            ("weights.accel", w.accel),
            ("weights.lateral_accel", w.lateral_accel),
            ("weights.lateral_speed", w.lateral_speed),
            ("weights.terminal_factor", w.terminal_factor),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{n} must be >= 0, got {v}"));
            }
        }
        finite_pos("weights.jerk_lon", w.jerk_lon)?;
        finite_pos("weights.jerk_lat", w.jerk_lat)?;
        finite_pos("weights.slack", w.slack)?;
        let b = &self.bounds;
        finite_pos("bounds.speed_max", b.speed_max)?;
        finite_pos("bounds.accel_max", b.accel_max)?;
        finite_pos("bounds.lateral_accel_max", b.lateral_accel_max)?;
        finite_pos("bounds.jerk_lon_max", b.jerk_lon_max)?;
        finite_pos("bounds.jerk_lat_max", b.jerk_lat_max)?;
        finite_pos("bounds.heading_max", b.heading_max)?;
        if !(b.accel_min.is_finite() && b.accel_min < 0.0) {
            return Err("bounds.accel_min must be negative".into());
        }
        if self.fallback.emergency_accel.is_nan() || self.fallback.emergency_accel >= 0.0 {
            return Err("fallback.emergency_accel must be negative".into());
        }
        if self.scp.max_iterations == 0 {
            return Err("scp.max_iterations must be at least 1".into());
        }
        Ok(())
    }
}
