//! Per-sample building blocks: each function scores one prediction against one ground truth.
//!
//! [`evaluate`](crate::evaluate) pools these over a test set; they are public so a user can
//! inspect a single sample (e.g. to plot why a mode collides). They do not validate: on
//! unvalidated input (mismatched step counts, NaN) they return `None` or a meaningless number
//! rather than panic; [`evaluate`](crate::evaluate) validates first.

use serde::{Deserialize, Serialize};

use crate::types::{GroundTruth, Mode, Position, Prediction, RoadBounds, VehicleBox};

/// Two modes' positions "overlap" for div_K when they are closer than both thresholds
/// (strictly): `|d_lat| < lat_m` and `|d_long| < long_m`. Paper: 2 m and 5 m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OverlapThresholds {
    pub lat_m: f64,
    pub long_m: f64,
}

impl Default for OverlapThresholds {
    fn default() -> Self {
        Self {
            lat_m: 2.0,
            long_m: 5.0,
        }
    }
}

impl OverlapThresholds {
    pub fn overlap(&self, a: Position, b: Position) -> bool {
        (a.lat - b.lat).abs() < self.lat_m && (a.long - b.long).abs() < self.long_m
    }
}

/// `div` of a set of at least two positions (one per mode):
/// `1 - (number of ordered pairs i != j that overlap) / (k (k - 1))`.
pub fn diversity_of(positions: &[Position], thresholds: &OverlapThresholds) -> f64 {
    let k = positions.len();
    let mut unordered = 0usize;
    for i in 0..k {
        for j in i + 1..k {
            unordered += thresholds.overlap(positions[i], positions[j]) as usize;
        }
    }
    // overlap is symmetric: each unordered pair counts as two ordered pairs.
    1.0 - (2 * unordered) as f64 / (k * (k - 1)) as f64
}

/// `div` among the `k` most probable modes at step `step` (0-based); `None` for `k < 2`
/// (a single mode has no pairs) or `k` above the number of modes.
pub fn diversity(
    prediction: &Prediction,
    k: usize,
    step: usize,
    thresholds: &OverlapThresholds,
) -> Option<f64> {
    if k < 2 || k > prediction.modes.len() {
        return None;
    }
    let ends: Option<Vec<Position>> = prediction.modes_by_probability()[..k]
        .iter()
        .map(|&m| prediction.modes[m].positions.get(step).copied())
        .collect();
    Some(diversity_of(&ends?, thresholds))
}

/// Fraction of the steps at which the mode's predicted manoeuvre equals the true one; `None`
/// when either side has no labels.
pub fn manoeuvre_accuracy(mode: &Mode, truth: &GroundTruth) -> Option<f64> {
    let predicted = mode.manoeuvres.as_ref()?;
    let actual = truth.manoeuvres.as_ref()?;
    let hits = predicted.iter().zip(actual).filter(|(p, a)| p == a).count();
    Some(hits as f64 / actual.len() as f64)
}

/// The first step at which the TV, with its true size centred at the mode's predicted
/// position, overlaps (shares interior area with, see [`VehicleBox::overlaps`]) the true box
/// of any surrounding vehicle present at that step. `None` if it never does or the ground
/// truth has no scene.
pub fn first_collision_step(mode: &Mode, truth: &GroundTruth) -> Option<usize> {
    let size = truth.target_size?;
    let per_step = truth.surrounding.as_ref()?;
    mode.positions
        .iter()
        .zip(per_step)
        .position(|(&centre, boxes)| {
            let tv = VehicleBox::new(centre, size);
            boxes.iter().any(|sv| tv.overlaps(sv))
        })
}

/// The first step at which the mode's predicted centre is strictly outside the road's
/// outermost lane markings (on a marking is on the road).
pub fn first_offroad_step(mode: &Mode, road: &RoadBounds) -> Option<usize> {
    mode.positions
        .iter()
        .enumerate()
        .position(|(t, p)| road.at(t).is_some_and(|b| !b.contains(p.lat)))
}

/// `log(sum exp(x))` without overflow or underflow: factor out the largest term.
pub(crate) fn log_sum_exp(terms: &[f64]) -> f64 {
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    max + terms.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
}

/// The negative log-likelihood of the true position at every step under the mixture of all
/// modes' **position** Gaussians weighted by their probabilities:
/// `nll_t = -log sum_m p_m N(y_t; mu_m,t, Sigma_m,t)`, computed by log-sum-exp so a mode far
/// from the truth (density underflowing to 0 in f64) does not turn it into `inf`.
/// Probabilities are renormalised to sum to exactly 1. `None` if a mode lacks covariances.
pub fn mixture_nll_per_step(prediction: &Prediction, truth: &GroundTruth) -> Option<Vec<f64>> {
    let covs: Vec<_> = prediction
        .modes
        .iter()
        .map(|m| m.position_covariances.as_ref())
        .collect::<Option<_>>()?;
    let steps = truth.positions.len();
    let consistent = prediction
        .modes
        .iter()
        .zip(&covs)
        .all(|(m, c)| m.positions.len() == steps && c.len() == steps);
    if !consistent {
        return None;
    }
    let total: f64 = prediction.modes.iter().map(|m| m.probability).sum();
    let log_weights: Vec<f64> = prediction
        .modes
        .iter()
        .map(|m| (m.probability / total).ln())
        .collect();
    let mut terms = vec![0.0; prediction.modes.len()];
    let nll = truth
        .positions
        .iter()
        .enumerate()
        .map(|(t, &y)| {
            for (((term, mode), cov), log_w) in terms
                .iter_mut()
                .zip(&prediction.modes)
                .zip(&covs)
                .zip(&log_weights)
            {
                *term = log_w + cov[t].log_density(mode.positions[t], y);
            }
            -log_sum_exp(&terms)
        })
        .collect();
    Some(nll)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_sum_exp_survives_terms_that_underflow() {
        // ln(e^-1000 + e^-1000) = -1000 + ln 2; the naive sum of exps is 0 -> -inf.
        let v = log_sum_exp(&[-1000.0, -1000.0]);
        assert!((v - (-1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY, 0.0]), 0.0);
        assert_eq!(log_sum_exp(&[]), f64::NEG_INFINITY);
    }
}
