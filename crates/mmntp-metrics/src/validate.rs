//! Input checks run before any metric, so metrics can assume clean data and bad input is a
//! typed error naming the sample, mode and step, never a panic or a silent NaN.

use crate::error::{Location, MetricsError, Result};
use crate::types::{Covariance, GroundTruth, Position, Prediction, RoadBounds, VehicleSize};

/// How far mode probabilities may sum from 1 (softmax outputs in f32 drift by ~1e-7 per mode).
pub const PROBABILITY_SUM_TOLERANCE: f64 = 1e-3;

/// Which optional inputs every sample provides, hence which metrics can be computed. An input
/// given for some samples but not others is an error, not a reason to skip samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Available {
    pub position_covariances: bool,
    pub predicted_manoeuvres: bool,
    pub true_manoeuvres: bool,
    pub surrounding: bool,
    pub road: bool,
}

impl Available {
    pub fn mean_nll(&self) -> bool {
        self.position_covariances
    }
    pub fn max_acc(&self) -> bool {
        self.predicted_manoeuvres && self.true_manoeuvres
    }
    pub fn collision(&self) -> bool {
        self.surrounding
    }
    pub fn offroad(&self) -> bool {
        self.road
    }
}

/// Tracks "given everywhere or nowhere" for one optional field.
struct Presence {
    field: &'static str,
    first: Option<bool>,
}

impl Presence {
    fn new(field: &'static str) -> Self {
        Self { field, first: None }
    }

    fn see(&mut self, present: bool, at: Location) -> Result<()> {
        match self.first {
            None => {
                self.first = Some(present);
                Ok(())
            }
            Some(p) if p == present => Ok(()),
            Some(_) => Err(MetricsError::PartiallyGiven {
                at,
                field: self.field,
            }),
        }
    }

    fn all(&self) -> bool {
        self.first.unwrap_or(false)
    }
}

fn finite(value: f64, field: &'static str, at: Location) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(MetricsError::NotFinite { at, field, value })
    }
}

fn positive(value: f64, field: &'static str, at: Location) -> Result<()> {
    finite(value, field, at)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(MetricsError::OutOfRange {
            at,
            field,
            value,
            requirement: "must be > 0",
        })
    }
}

fn step_count(found: usize, expected: usize, what: &'static str, at: Location) -> Result<()> {
    if found == expected {
        Ok(())
    } else {
        Err(MetricsError::StepCountMismatch {
            at,
            what,
            found,
            expected,
        })
    }
}

fn positions(ps: &[Position], lat: &'static str, long: &'static str, at: Location) -> Result<()> {
    for (t, p) in ps.iter().enumerate() {
        finite(p.lat, lat, at.with_step(t))?;
        finite(p.long, long, at.with_step(t))?;
    }
    Ok(())
}

fn covariances(cs: &[Covariance], at: Location) -> Result<()> {
    for (t, c) in cs.iter().enumerate() {
        let at = at.with_step(t);
        positive(c.sigma_lat, "sigma_lat", at)?;
        positive(c.sigma_long, "sigma_long", at)?;
        finite(c.rho, "rho", at)?;
        if c.rho.abs() >= 1.0 {
            return Err(MetricsError::OutOfRange {
                at,
                field: "rho",
                value: c.rho,
                requirement: "must lie strictly between -1 and 1",
            });
        }
    }
    Ok(())
}

fn vehicle_size(size: &VehicleSize, at: Location) -> Result<()> {
    positive(size.length, "length", at)?;
    positive(size.width, "width", at)
}

/// Checks that `predictions` and `truths` pair up, have `steps` steps everywhere, hold finite
/// numbers in range, and give each optional field everywhere or nowhere.
pub fn validate(
    predictions: &[Prediction],
    truths: &[GroundTruth],
    steps: usize,
) -> Result<Available> {
    if predictions.len() != truths.len() {
        return Err(MetricsError::SampleCountMismatch {
            predictions: predictions.len(),
            truths: truths.len(),
        });
    }
    if predictions.is_empty() {
        return Err(MetricsError::NoSamples);
    }
    let n_modes = predictions[0].modes.len();
    let mut cov = Presence::new("position_covariances");
    let mut man = Presence::new("predicted manoeuvres");
    let mut true_man = Presence::new("true manoeuvres");
    let mut surrounding = Presence::new("target_size and surrounding");
    let mut road = Presence::new("road");

    for (s, (prediction, truth)) in predictions.iter().zip(truths).enumerate() {
        let at = Location::sample(s);
        if prediction.modes.is_empty() {
            return Err(MetricsError::NoModes { at });
        }
        if prediction.modes.len() != n_modes {
            return Err(MetricsError::ModeCountMismatch {
                at,
                found: prediction.modes.len(),
                expected: n_modes,
            });
        }
        let mut sum = 0.0;
        for (m, mode) in prediction.modes.iter().enumerate() {
            let at = Location::mode(s, m);
            finite(mode.probability, "probability", at)?;
            if !(0.0..=1.0 + PROBABILITY_SUM_TOLERANCE).contains(&mode.probability) {
                return Err(MetricsError::OutOfRange {
                    at,
                    field: "probability",
                    value: mode.probability,
                    requirement: "must lie in [0, 1]",
                });
            }
            sum += mode.probability;
            step_count(mode.positions.len(), steps, "positions", at)?;
            positions(&mode.positions, "predicted lat", "predicted long", at)?;
            cov.see(mode.position_covariances.is_some(), at)?;
            if let Some(cs) = &mode.position_covariances {
                step_count(cs.len(), steps, "position_covariances", at)?;
                covariances(cs, at)?;
            }
            man.see(mode.manoeuvres.is_some(), at)?;
            if let Some(ms) = &mode.manoeuvres {
                step_count(ms.len(), steps, "predicted manoeuvres", at)?;
            }
        }
        if (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
            return Err(MetricsError::ProbabilitySum {
                at,
                sum,
                tolerance: PROBABILITY_SUM_TOLERANCE,
            });
        }

        step_count(truth.positions.len(), steps, "true positions", at)?;
        positions(&truth.positions, "true lat", "true long", at)?;
        true_man.see(truth.manoeuvres.is_some(), at)?;
        if let Some(ms) = &truth.manoeuvres {
            step_count(ms.len(), steps, "true manoeuvres", at)?;
        }
        let has_scene = match (&truth.target_size, &truth.surrounding) {
            (Some(size), Some(per_step)) => {
                vehicle_size(size, at)?;
                step_count(per_step.len(), steps, "surrounding", at)?;
                for (t, boxes) in per_step.iter().enumerate() {
                    for b in boxes {
                        let at = at.with_step(t);
                        finite(b.centre.lat, "surrounding box lat", at)?;
                        finite(b.centre.long, "surrounding box long", at)?;
                        vehicle_size(&b.size, at)?;
                    }
                }
                true
            }
            (None, None) => false,
            (None, Some(_)) => {
                return Err(MetricsError::Missing {
                    at,
                    field: "target_size (surrounding boxes are given)",
                })
            }
            (Some(_), None) => {
                return Err(MetricsError::Missing {
                    at,
                    field: "surrounding (target_size is given)",
                })
            }
        };
        surrounding.see(has_scene, at)?;
        road.see(truth.road.is_some(), at)?;
        if let Some(r) = &truth.road {
            let bounds: Vec<_> = match r {
                RoadBounds::Constant(b) => vec![(None, *b)],
                RoadBounds::PerStep(v) => {
                    step_count(v.len(), steps, "road bounds", at)?;
                    v.iter().enumerate().map(|(t, b)| (Some(t), *b)).collect()
                }
            };
            for (t, b) in bounds {
                let at = Location { step: t, ..at };
                finite(b.right, "road right bound", at)?;
                finite(b.left, "road left bound", at)?;
                if b.right > b.left {
                    return Err(MetricsError::OutOfRange {
                        at,
                        field: "road right bound",
                        value: b.right,
                        requirement: "must not exceed the left bound (lat grows to the left)",
                    });
                }
            }
        }
    }
    Ok(Available {
        position_covariances: cov.all(),
        predicted_manoeuvres: man.all(),
        true_manoeuvres: true_man.all(),
        surrounding: surrounding.all(),
        road: road.all(),
    })
}
