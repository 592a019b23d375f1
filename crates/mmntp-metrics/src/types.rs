//! The plain data model every predictor is scored on.
//!
//! All lengths are metres and all times seconds. Positions are in the common frame of
//! reference of the target vehicle (TV): `long` along its direction of travel, `lat` towards
//! its left, both relative to the TV's **last observed** position. Step `t` (0-based) of a
//! prediction is the position at time `(t + 1) * step_s` after that last observation.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};

/// A point in the TV's frame: metres, `lat` towards the left, `long` along travel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Position {
    pub lat: f64,
    pub long: f64,
}

impl Position {
    pub const ORIGIN: Position = Position {
        lat: 0.0,
        long: 0.0,
    };

    pub const fn new(lat: f64, long: f64) -> Self {
        Self { lat, long }
    }

    pub fn distance_sq(self, other: Position) -> f64 {
        let d_lat = self.lat - other.lat;
        let d_long = self.long - other.long;
        d_lat * d_lat + d_long * d_long
    }

    pub fn distance(self, other: Position) -> f64 {
        self.distance_sq(other).sqrt()
    }
}

/// A velocity in the TV's frame, metres per second.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Velocity {
    pub lat: f64,
    pub long: f64,
}

impl Velocity {
    /// The velocity that covers `displacement` in `step_s` seconds, e.g. the last observed
    /// step of a track (position at the last observed frame minus the one before).
    pub fn from_displacement(displacement: Position, step_s: f64) -> Self {
        Self {
            lat: displacement.lat / step_s,
            long: displacement.long / step_s,
        }
    }
}

/// The three manoeuvre classes, one definition for every crate (`mmntp-vocab`).
pub use mmntp_vocab::Manoeuvre;

/// The spread of one bivariate Gaussian: standard deviations in metres and the correlation
/// coefficient between `lat` and `long`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Covariance {
    pub sigma_lat: f64,
    pub sigma_long: f64,
    pub rho: f64,
}

impl Covariance {
    pub const fn new(sigma_lat: f64, sigma_long: f64, rho: f64) -> Self {
        Self {
            sigma_lat,
            sigma_long,
            rho,
        }
    }

    /// The covariance matrix `[[lat lat, lat long], [long lat, long long]]`, m^2.
    pub fn matrix(&self) -> [[f64; 2]; 2] {
        let c = self.rho * self.sigma_lat * self.sigma_long;
        [
            [self.sigma_lat * self.sigma_lat, c],
            [c, self.sigma_long * self.sigma_long],
        ]
    }

    /// The squared Mahalanobis distance of `x` from `mean`: `z / (1 - rho^2)` with `z` as in
    /// [`Covariance::log_density`]. For a calibrated Gaussian it is chi-squared with 2
    /// degrees of freedom, so `P(d^2 <= r^2) = 1 - exp(-r^2 / 2)`.
    pub fn mahalanobis_sq(&self, mean: Position, x: Position) -> f64 {
        let dx = (x.lat - mean.lat) / self.sigma_lat;
        let dy = (x.long - mean.long) / self.sigma_long;
        (dx * dx + dy * dy - 2.0 * self.rho * dx * dy) / (1.0 - self.rho * self.rho)
    }

    /// Natural log of the bivariate normal density at `x` for a Gaussian centred at `mean`:
    /// `-log(2 pi sx sy sqrt(1 - rho^2)) - z / (2 (1 - rho^2))` with
    /// `z = dx^2/sx^2 + dy^2/sy^2 - 2 rho dx dy / (sx sy)`.
    pub fn log_density(&self, mean: Position, x: Position) -> f64 {
        let dx = (x.lat - mean.lat) / self.sigma_lat;
        let dy = (x.long - mean.long) / self.sigma_long;
        let one_minus_rho_sq = 1.0 - self.rho * self.rho;
        let z = dx * dx + dy * dy - 2.0 * self.rho * dx * dy;
        -(2.0 * std::f64::consts::PI * self.sigma_lat * self.sigma_long * one_minus_rho_sq.sqrt())
            .ln()
            - z / (2.0 * one_minus_rho_sq)
    }
}

/// One step of a Gaussian trajectory output: a mean and its spread.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepGaussian {
    pub mean: Position,
    pub covariance: Covariance,
}

/// One predicted future: a probability, the mean position at every step, and optionally the
/// position uncertainty (needed for meanNLL) and a manoeuvre label per step (needed for
/// maxACC).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    pub probability: f64,
    /// Mean position at each future step, relative to the last observed position.
    pub positions: Vec<Position>,
    /// The spread of the **position** (not displacement) Gaussian at each step.
    pub position_covariances: Option<Vec<Covariance>>,
    /// The predicted manoeuvre while moving into each step.
    pub manoeuvres: Option<Vec<Manoeuvre>>,
}

impl Mode {
    /// A mode with mean positions only (no uncertainty, no manoeuvres).
    pub fn from_positions(probability: f64, positions: Vec<Position>) -> Self {
        Self {
            probability,
            positions,
            position_covariances: None,
            manoeuvres: None,
        }
    }

    /// A mode from per-step **position** Gaussians.
    pub fn from_position_gaussians(probability: f64, steps: &[StepGaussian]) -> Self {
        Self {
            probability,
            positions: steps.iter().map(|g| g.mean).collect(),
            position_covariances: Some(steps.iter().map(|g| g.covariance).collect()),
            manoeuvres: None,
        }
    }

    /// A mode from per-step **displacement** Gaussians, the form the MMnTP decoder outputs
    /// (SPEC 1.2.5, 4). Steps are treated as independent, so position means and variances
    /// are running sums and the position correlation is
    /// `rho_pos = sum(rho sx sy) / (sx_pos sy_pos)`.
    pub fn from_displacement_gaussians(probability: f64, steps: &[StepGaussian]) -> Self {
        let mut positions = Vec::with_capacity(steps.len());
        let mut covariances = Vec::with_capacity(steps.len());
        let (mut lat, mut long) = (0.0, 0.0);
        let (mut var_lat, mut var_long, mut cov) = (0.0, 0.0, 0.0);
        for g in steps {
            let c = g.covariance;
            lat += g.mean.lat;
            long += g.mean.long;
            var_lat += c.sigma_lat * c.sigma_lat;
            var_long += c.sigma_long * c.sigma_long;
            cov += c.rho * c.sigma_lat * c.sigma_long;
            let (sigma_lat, sigma_long) = (var_lat.sqrt(), var_long.sqrt());
            // A zero spread is rejected later by validation; keep rho finite meanwhile so the
            // error names the sigma, not a derived NaN.
            let rho = if sigma_lat > 0.0 && sigma_long > 0.0 {
                cov / (sigma_lat * sigma_long)
            } else {
                0.0
            };
            positions.push(Position::new(lat, long));
            covariances.push(Covariance::new(sigma_lat, sigma_long, rho));
        }
        Self {
            probability,
            positions,
            position_covariances: Some(covariances),
            manoeuvres: None,
        }
    }

    pub fn with_manoeuvres(mut self, manoeuvres: Vec<Manoeuvre>) -> Self {
        self.manoeuvres = Some(manoeuvres);
        self
    }
}

/// What a predictor says about one sample: its modes, in any order (metrics rank them by
/// probability themselves).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub modes: Vec<Mode>,
}

impl Prediction {
    pub fn new(modes: Vec<Mode>) -> Self {
        Self { modes }
    }

    /// Mode indices from most to least probable. Ties keep the lower index first, so the
    /// "K most probable modes" are always well defined.
    pub fn modes_by_probability(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.modes.len()).collect();
        order.sort_by(|&a, &b| {
            self.modes[b]
                .probability
                .total_cmp(&self.modes[a].probability)
        });
        order
    }
}

/// Length (along travel) and width (lateral) of a vehicle, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleSize {
    pub length: f64,
    pub width: f64,
}

impl VehicleSize {
    pub const fn new(length: f64, width: f64) -> Self {
        Self { length, width }
    }
}

/// An axis-aligned box in the road frame: centre and size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleBox {
    pub centre: Position,
    pub size: VehicleSize,
}

impl VehicleBox {
    pub const fn new(centre: Position, size: VehicleSize) -> Self {
        Self { centre, size }
    }

    /// Whether the two boxes share interior area. Boxes that only touch (an edge or a corner
    /// exactly on the other's edge) do **not** overlap.
    pub fn overlaps(&self, other: &VehicleBox) -> bool {
        let d_long = (self.centre.long - other.centre.long).abs();
        let d_lat = (self.centre.lat - other.centre.lat).abs();
        d_long < (self.size.length + other.size.length) / 2.0
            && d_lat < (self.size.width + other.size.width) / 2.0
    }
}

/// The lateral coordinates of the road's outermost lane markings at one step, in the TV
/// frame (`right < left`, since `lat` grows towards the left).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LateralBounds {
    pub right: f64,
    pub left: f64,
}

impl LateralBounds {
    pub const fn new(right: f64, left: f64) -> Self {
        Self { right, left }
    }

    /// A centre exactly on a marking is still on the road.
    pub fn contains(&self, lat: f64) -> bool {
        lat >= self.right && lat <= self.left
    }
}

/// The road's lateral extent over the prediction: constant (a straight highway in its own
/// frame) or given per future step (curved roads, a TV frame that is not the road's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RoadBounds {
    Constant(LateralBounds),
    PerStep(Vec<LateralBounds>),
}

impl RoadBounds {
    /// The bounds at `step`; `None` past the end of per-step bounds.
    pub fn at(&self, step: usize) -> Option<LateralBounds> {
        match self {
            RoadBounds::Constant(b) => Some(*b),
            RoadBounds::PerStep(v) => v.get(step).copied(),
        }
    }
}

/// What really happened after the observation of one sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// The TV's future positions, one per step, same frame as the prediction.
    pub positions: Vec<Position>,
    /// The true manoeuvre label at each future step (maxACC, per-manoeuvre breakdown,
    /// balancing).
    pub manoeuvres: Option<Vec<Manoeuvre>>,
    /// The TV's own box size (CollisionRate).
    pub target_size: Option<VehicleSize>,
    /// For each future step, the boxes of the surrounding vehicles present at that step; an
    /// SV absent at a step is simply not in that step's list (CollisionRate).
    pub surrounding: Option<Vec<Vec<VehicleBox>>>,
    /// The road's outermost lane markings (OffroadRate).
    pub road: Option<RoadBounds>,
}

impl GroundTruth {
    pub fn new(positions: Vec<Position>) -> Self {
        Self {
            positions,
            manoeuvres: None,
            target_size: None,
            surrounding: None,
            road: None,
        }
    }

    pub fn with_manoeuvres(mut self, manoeuvres: Vec<Manoeuvre>) -> Self {
        self.manoeuvres = Some(manoeuvres);
        self
    }

    pub fn with_surrounding(
        mut self,
        target_size: VehicleSize,
        surrounding: Vec<Vec<VehicleBox>>,
    ) -> Self {
        self.target_size = Some(target_size);
        self.surrounding = Some(surrounding);
        self
    }

    pub fn with_road(mut self, road: RoadBounds) -> Self {
        self.road = Some(road);
        self
    }

    /// See [`Manoeuvre::class_of`]; `None` without labels.
    pub fn manoeuvre_class(&self) -> Option<Manoeuvre> {
        self.manoeuvres.as_deref().map(Manoeuvre::class_of)
    }
}

/// The time axis of the prediction: `steps` future steps of `step_s` seconds each.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeGrid {
    pub step_s: f64,
    pub steps: usize,
}

impl Default for TimeGrid {
    /// The paper's grid: 5 Hz, 25 steps = 5 s.
    fn default() -> Self {
        Self {
            step_s: mmntp_vocab::STEP_S,
            steps: 25,
        }
    }
}

impl TimeGrid {
    pub fn duration_s(&self) -> f64 {
        self.step_s * self.steps as f64
    }

    /// How many steps a horizon of `horizon_s` seconds covers: the horizon must be a whole
    /// number of steps (within 1e-6 of one) between 1 and `steps`. Step `n - 1` (0-based)
    /// is the position exactly at the horizon.
    pub fn horizon_steps(&self, horizon_s: f64) -> Result<usize> {
        if !(self.step_s.is_finite() && self.step_s > 0.0) || self.steps == 0 {
            return Err(MetricsError::InvalidConfig(format!(
                "time grid needs step_s > 0 and steps > 0, got step_s = {}, steps = {}",
                self.step_s, self.steps
            )));
        }
        if !horizon_s.is_finite() || horizon_s <= 0.0 {
            return Err(MetricsError::InvalidHorizon {
                horizon_s,
                reason: "a horizon must be a positive number of seconds".into(),
            });
        }
        let exact = horizon_s / self.step_s;
        let n = exact.round();
        if (exact - n).abs() > 1e-6 {
            return Err(MetricsError::InvalidHorizon {
                horizon_s,
                reason: format!(
                    "not a whole number of {} s steps ({exact} steps)",
                    self.step_s
                ),
            });
        }
        let n = n as usize;
        if n > self.steps {
            return Err(MetricsError::InvalidHorizon {
                horizon_s,
                reason: format!(
                    "beyond the {} s ({} steps) the predictions cover",
                    self.duration_s(),
                    self.steps
                ),
            });
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_covariance_matrix_inverts_to_the_mahalanobis_distance() {
        let c = Covariance::new(0.7, 2.5, -0.4);
        let m = c.matrix();
        assert_eq!(m[0][1], m[1][0]);
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        // x' M^-1 x by the 2x2 inverse, against the closed form.
        let (dx, dy) = (0.3, -1.9);
        let d2 = (m[1][1] * dx * dx - 2.0 * m[0][1] * dx * dy + m[0][0] * dy * dy) / det;
        let direct = c.mahalanobis_sq(Position::new(0.0, 0.0), Position::new(dx, dy));
        assert!((d2 - direct).abs() < 1e-12, "{d2} vs {direct}");
    }

    #[test]
    fn horizons_map_to_step_counts() {
        let grid = TimeGrid::default();
        // 0.2 s steps: 1 s = 5 steps (last index 4), 5 s = 25 steps; 0.2 * 5 is not exactly
        // 1.0 in f64, hence the tolerance.
        let steps: Vec<_> = [1.0, 2.0, 3.0, 4.0, 5.0]
            .iter()
            .map(|&h| grid.horizon_steps(h).unwrap())
            .collect();
        assert_eq!(steps, vec![5, 10, 15, 20, 25]);
        assert_eq!(grid.horizon_steps(0.2).unwrap(), 1);
        assert!(grid.horizon_steps(0.3).is_err());
        assert!(grid.horizon_steps(5.2).is_err());
        assert!(TimeGrid {
            step_s: 0.0,
            steps: 25
        }
        .horizon_steps(1.0)
        .is_err());
    }

    #[test]
    fn sample_class_is_the_first_lane_change() {
        use Manoeuvre::*;
        assert_eq!(Manoeuvre::class_of(&[LaneKeep, LaneKeep]), LaneKeep);
        assert_eq!(
            Manoeuvre::class_of(&[LaneKeep, RightLaneChange, LeftLaneChange]),
            RightLaneChange
        );
        assert_eq!(
            Manoeuvre::class_of(&[LeftLaneChange, LaneKeep]),
            LeftLaneChange
        );
        assert_eq!(Manoeuvre::class_of(&[]), LaneKeep);
    }
}
