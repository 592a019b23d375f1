//! What the planner is given: the ego's state, the target's predicted modes, the other
//! vehicles and the road, all in the ego's road frame (`s` along, `d` to the left), metres.

use serde::{Deserialize, Serialize};

use crate::model::State;
use crate::{Params, PlanError};

/// The ego vehicle at the planning time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ego {
    /// `[s, v, a, d, vd, ad]`.
    pub state: State,
    pub length: f64,
    pub width: f64,
}

/// One predicted mode of the target: a probability and, per step, a mean position `[s, d]`
/// and its 2x2 covariance `[[ss, sd], [sd, dd]]` (m, m^2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    pub probability: f64,
    pub means: Vec<[f64; 2]>,
    pub covariances: Vec<[[f64; 2]; 2]>,
}

/// A vehicle's current state, extrapolated at constant velocity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Vehicle {
    pub s: f64,
    pub d: f64,
    pub vs: f64,
    pub vd: f64,
    pub length: f64,
    pub width: f64,
}

impl Vehicle {
    /// Position after `t` seconds at constant velocity.
    pub fn at(&self, t: f64) -> [f64; 2] {
        [self.s + self.vs * t, self.d + self.vd * t]
    }
}

/// The target vehicle (TV): its state now, its predicted modes and, in log replay, its true future.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    pub now: Vehicle,
    pub modes: Vec<Mode>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<Vec<[f64; 2]>>,
}

/// The drivable band across the road and its lane centres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Road {
    pub d_min: f64,
    pub d_max: f64,
    pub lane_centres: Vec<f64>,
}

/// One planning problem.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub ego: Ego,
    #[serde(default)]
    pub target: Option<Target>,
    #[serde(default)]
    pub others: Vec<Vehicle>,
    pub road: Road,
    /// Reference speed (m/s) and lateral position (m, usually the target lane's centre).
    pub v_ref: f64,
    pub d_ref: f64,
    /// The logged ego positions over the horizon, for the `human` planner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub human: Option<Vec<[f64; 2]>>,
}

fn finite(x: f64) -> bool {
    x.is_finite()
}

impl Scene {
    /// Checks every number the planner reads; the error names the part that is wrong.
    pub fn validate(&self, params: &Params) -> Result<(), PlanError> {
        let bad = |what: String| Err(PlanError::Input(what));
        if !self.ego.state.iter().all(|x| finite(*x)) {
            return bad(format!(
                "ego state {:?} has a non-finite value",
                self.ego.state
            ));
        }
        if !(self.ego.length > 0.0 && self.ego.width > 0.0) {
            return bad("ego length and width must be positive".into());
        }
        if !(finite(self.v_ref) && finite(self.d_ref)) {
            return bad("v_ref and d_ref must be finite".into());
        }
        if !(finite(self.road.d_min)
            && finite(self.road.d_max)
            && self.road.d_min < self.road.d_max)
        {
            return bad(format!(
                "road band [{}, {}] is not a finite interval",
                self.road.d_min, self.road.d_max
            ));
        }
        for (i, v) in self.others.iter().enumerate() {
            check_vehicle(v, &format!("other vehicle {i}"))?;
        }
        if let Some(t) = &self.target {
            check_vehicle(&t.now, "target")?;
            let h = params.horizon;
            if t.modes.is_empty() {
                return bad("target prediction has no modes (N = 0)".into());
            }
            let mut sum = 0.0;
            for (i, m) in t.modes.iter().enumerate() {
                if !(finite(m.probability) && m.probability >= 0.0) {
                    return bad(format!(
                        "mode {i}: probability {} is not a number in [0, 1]",
                        m.probability
                    ));
                }
                sum += m.probability;
                if m.means.len() != h || m.covariances.len() != h {
                    return bad(format!(
                        "mode {i}: {} means and {} covariances, the planner's horizon is {h} steps",
                        m.means.len(),
                        m.covariances.len()
                    ));
                }
                for (k, mu) in m.means.iter().enumerate() {
                    if !mu.iter().all(|x| finite(*x)) {
                        return bad(format!("mode {i} step {k}: mean {mu:?} is not finite"));
                    }
                }
                for (k, c) in m.covariances.iter().enumerate() {
                    let ok = c.iter().flatten().all(|x| finite(*x))
                        && c[0][0] >= 0.0
                        && c[1][1] >= 0.0
                        && (c[0][1] - c[1][0]).abs() <= 1e-9 * (1.0 + c[0][1].abs())
                        && c[0][0] * c[1][1] - c[0][1] * c[1][0]
                            >= -1e-9 * (1.0 + c[0][0] * c[1][1]);
                    if !ok {
                        return bad(format!(
                            "mode {i} step {k}: covariance {c:?} is not a finite symmetric positive semi-definite 2x2 matrix"
                        ));
                    }
                }
            }
            if (sum - 1.0).abs() > 1e-3 {
                return bad(format!("mode probabilities sum to {sum}, not 1"));
            }
            if let Some(truth) = &t.truth {
                if truth.len() != h || !truth.iter().flatten().all(|x| finite(*x)) {
                    return bad(format!(
                        "target truth must be {h} finite positions, got {}",
                        truth.len()
                    ));
                }
            }
        }
        if let Some(hu) = &self.human {
            if hu.len() != params.horizon || !hu.iter().flatten().all(|x| finite(*x)) {
                return bad(format!(
                    "human trajectory must be {} finite positions, got {}",
                    params.horizon,
                    hu.len()
                ));
            }
        }
        Ok(())
    }
}

fn check_vehicle(v: &Vehicle, what: &str) -> Result<(), PlanError> {
    if ![v.s, v.d, v.vs, v.vd, v.length, v.width]
        .iter()
        .all(|x| finite(*x))
        || v.length <= 0.0
        || v.width <= 0.0
    {
        return Err(PlanError::Input(format!(
            "{what}: {v:?} has a non-finite value or a non-positive size"
        )));
    }
    Ok(())
}
