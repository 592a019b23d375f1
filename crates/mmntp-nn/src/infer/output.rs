//! What inference returns: one [`Prediction`] per target, its modes with normalised Gaussians
//! and their positions in metres, the trajectory head's channel order and the finiteness check.

use serde::{Deserialize, Serialize};

use crate::config::{TrajNll, HEAD_OUTPUTS};
use crate::manoeuvre::ManoeuvreVector;
use crate::sample::Normalisation;
use crate::NnError;

/// One bivariate Gaussian per step, normalised units:
/// `[mu_lat, mu_long, sigma_lat, sigma_long, rho]`.
pub type StepGaussian = [f32; 5];

/// One mode of one target's prediction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModePrediction {
    /// Index of the mode in the model's output (before sorting).
    pub mode: usize,
    /// Softmax probability.
    pub probability: f32,
    /// The decoded manoeuvre vector (`argmax` types, normalised change times).
    pub manoeuvre: ManoeuvreVector,
    /// The manoeuvre of every predicted step (selects the trajectory head).
    pub step_manoeuvres: Vec<u8>,
    /// Per-step displacement Gaussians in normalised units.
    pub gaussians: Vec<StepGaussian>,
    /// Positions `[lat, long]` in metres relative to the last observed position (road frame):
    /// the cumulative sum of the de-normalised mean displacements.
    pub positions_m: Vec<[f32; 2]>,
    /// Per-step sigmas `[lat, long]` in metres (normalised sigma times the range): of the
    /// step's displacement in the `paper` form, of the position in the `position` form.
    pub sigmas_m: Vec<[f32; 2]>,
    /// The position Gaussian's spread at every step in metres, `[sigma_lat, sigma_long, rho]`:
    /// the `position` form's own sigmas, or in the `paper` form the running sums of the step
    /// Gaussians as if independent (SPEC 5: variances and covariances add).
    #[serde(default)]
    pub position_covariances_m: Vec<[f32; 3]>,
}

/// A non-finite output (probability, change time, Gaussian, position or sigma) is an error
/// naming the target, never a `null` in a file: it comes from weights or inputs far out of
/// range, and no downstream number computed from it would mean anything.
pub fn check_finite(predictions: &[Prediction]) -> Result<(), NnError> {
    for (index, p) in predictions.iter().enumerate() {
        for m in &p.modes {
            let what = if !m.probability.is_finite() {
                Some("mode probability")
            } else if m.manoeuvre.change_times.iter().any(|v| !v.is_finite()) {
                Some("manoeuvre change time")
            } else if m.gaussians.iter().flatten().any(|v| !v.is_finite()) {
                Some("Gaussian parameter")
            } else if m.positions_m.iter().flatten().any(|v| !v.is_finite()) {
                Some("position")
            } else if m.sigmas_m.iter().flatten().any(|v| !v.is_finite()) {
                Some("position sigma")
            } else {
                None
            };
            if let Some(what) = what {
                return Err(NnError::InvalidSample {
                    index,
                    reason: format!(
                        "the model's output is not finite (a {what} of mode {}): the \
                         checkpoint's weights or the inputs are far out of range",
                        m.mode
                    ),
                });
            }
        }
    }
    Ok(())
}

/// One target's prediction: its modes, most probable first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Modes sorted by decreasing probability (ties keep output order).
    pub modes: Vec<ModePrediction>,
}

/// The reference's channel order: `mu_lat = r1, mu_long = r0, sigma_lat = exp(r3),
/// sigma_long = exp(r2), rho = tanh(r4)`.
pub fn gaussian_from_head(r: &[f32; HEAD_OUTPUTS]) -> StepGaussian {
    [r[1], r[0], r[3].exp(), r[2].exp(), r[4].tanh()]
}

/// Positions, per-step sigmas and position spreads in metres (see [`ModePrediction`]).
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
pub(super) fn to_metres(
    norm: &Normalisation,
    traj_nll: TrajNll,
    g: &[StepGaussian],
) -> (Vec<[f32; 2]>, Vec<[f32; 2]>, Vec<[f32; 3]>) {
    let mut pos = [0.0f32; 2];
    let mut positions = Vec::with_capacity(g.len());
    let mut sigmas = Vec::with_capacity(g.len());
    let mut spreads = Vec::with_capacity(g.len());
    // Running variances and covariance (paper form), in f64.
    let (mut var_lat, mut var_long, mut cov) = (0.0f64, 0.0f64, 0.0f64);
    for s in g {
        for ch in 0..2 {
            pos[ch] += norm.denormalise_target(ch, s[ch]);
        }
        positions.push(pos);
        let sigma = [s[2] * norm.target_range(0), s[3] * norm.target_range(1)];
        sigmas.push(sigma);
        spreads.push(match traj_nll {
            TrajNll::Position => [sigma[0], sigma[1], s[4]],
            TrajNll::Paper => {
                let (a, b) = (sigma[0] as f64, sigma[1] as f64);
                var_lat += a * a;
                var_long += b * b;
                cov += s[4] as f64 * a * b;
                let (sa, sb) = (var_lat.sqrt(), var_long.sqrt());
                let rho = if sa > 0.0 && sb > 0.0 {
                    cov / (sa * sb)
                } else {
                    0.0
                };
                [sa as f32, sb as f32, rho as f32]
            }
        });
    }
    (positions, sigmas, spreads)
}
