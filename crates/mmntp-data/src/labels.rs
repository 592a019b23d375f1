//! Per-step manoeuvre labels and manoeuvre vectors (SPEC section 1.2, items 6 and 8).
//!
//! Labelling runs at the step resolution, i.e. at 5 Hz after decimation: the SPEC's slope
//! window "that step and the next 4 (1 s)" is 5 steps of 0.2 s, and lane crossings are
//! changes of the lane between consecutive steps. Lateral positions are in the common frame
//! (positive = left), lanes are counted from the right, so a left lane change raises the lane
//! and has a positive lateral slope in both driving directions.

use serde::{Deserialize, Serialize};

/// Lane keep.
pub const LK: u8 = 0;
/// Right lane change.
pub const RLC: u8 = 1;
/// Left lane change.
pub const LLC: u8 = 2;
/// Number of manoeuvre classes.
pub const MANOEUVRES: usize = 3;

/// Least-squares slope (m per step) of `lat` over each step and the `window - 1` steps after
/// it. Near the track's end the window shrinks to the steps that exist; a single point has
/// slope 0.
pub fn lateral_slopes(lat: &[f64], window: usize) -> Vec<f64> {
    let n = lat.len();
    (0..n)
        .map(|s| {
            let points = &lat[s..(s + window.max(1)).min(n)];
            let m = points.len() as f64;
            if points.len() < 2 {
                return 0.0;
            }
            let mean_t = (m - 1.0) / 2.0;
            let mean_y = points.iter().sum::<f64>() / m;
            let (mut num, mut den) = (0.0, 0.0);
            for (t, y) in points.iter().enumerate() {
                let dt = t as f64 - mean_t;
                num += dt * (y - mean_y);
                den += dt * dt;
            }
            num / den
        })
        .collect()
}

/// Per-step labels from lanes (counted from the right) and lateral slopes.
///
/// For every lane crossing at step `c` (`lane[c] != lane[c - 1]`), with `sign = +1` towards the
/// left (LLC) and `-1` towards the right (RLC), a step's slope "points to the target lane"
/// when `sign * slope > 0` (threshold 0). Then, exactly as the SPEC words it:
/// - `start` = the last step before `c` whose slope does not point there (`0` if none);
/// - `e` = the first step at or after `c` whose slope does not point there, and
///   `end = e - 1` (the track's end, `n`, if there is no such step);
/// - steps `[start, end)` get the label. Later crossings overwrite earlier ones.
pub fn manoeuvre_labels(lane: &[usize], slope: &[f64]) -> Vec<u8> {
    let n = lane.len();
    let mut labels = vec![LK; n];
    for c in 1..n {
        if lane[c] == lane[c - 1] {
            continue;
        }
        let (label, sign) = if lane[c] > lane[c - 1] {
            (LLC, 1.0)
        } else {
            (RLC, -1.0)
        };
        let points = |s: usize| sign * slope[s] > 0.0;
        let start = (0..c).rev().find(|&s| !points(s)).unwrap_or(0);
        let end = (c..n)
            .find(|&s| !points(s))
            .map_or(n, |e| e.saturating_sub(1));
        if start < end {
            labels[start..end].fill(label);
        }
    }
    labels
}

/// The change periods of a prediction horizon: `C` periods of `floor(T / C)` steps, the last
/// absorbing the remainder. Returns `(start, len)` per period.
pub fn change_periods(predicted: usize, periods: usize) -> Vec<(usize, usize)> {
    let base = predicted / periods.max(1);
    (0..periods)
        .map(|i| {
            let start = i * base;
            let len = if i + 1 == periods {
                predicted - start
            } else {
                base
            };
            (start, len)
        })
        .collect()
}

/// A manoeuvre vector: `C + 1` manoeuvre types (the first label of every period and the last
/// label of the horizon) and `C` normalised change times (`-1` = no change in the period).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManoeuvreVector {
    pub types: Vec<u8>,
    pub times: Vec<f32>,
}

impl ManoeuvreVector {
    /// From the future labels (`len = T_pred`). `types = (m[start_0], .., m[start_{C-1}],
    /// m[T - 1])`; `times[i]` = offset of the first step of period `i` whose label differs from
    /// the period's first, divided by the period's length (so in `(0, 1)`), or `-1`.
    pub fn from_labels(future: &[u8], periods: usize) -> Self {
        let layout = change_periods(future.len(), periods);
        let mut types: Vec<u8> = layout.iter().map(|&(start, _)| future[start]).collect();
        types.push(future[future.len() - 1]);
        let times = layout
            .iter()
            .map(|&(start, len)| {
                let period = &future[start..start + len];
                period
                    .iter()
                    .position(|&m| m != period[0])
                    .map_or(-1.0, |offset| offset as f32 / len as f32)
            })
            .collect();
        ManoeuvreVector { types, times }
    }

    /// Per-step labels (SPEC): in period `i`, steps `[start_i, start_i + round(V_i len_i))`
    /// get `U_i` and the rest of the period `U_{i+1}` (0-based; the SPEC's `U_{i-1}`, `U_i`
    /// with 1-based periods). `V_i = -1` means the whole period is `U_i`.
    pub fn to_labels(&self, predicted: usize) -> Vec<u8> {
        let layout = change_periods(predicted, self.times.len());
        let mut labels = vec![LK; predicted];
        for (i, &(start, len)) in layout.iter().enumerate() {
            let v = self.times[i];
            let before = if v < 0.0 {
                len
            } else {
                ((v * len as f32).round() as usize).min(len)
            };
            labels[start..start + before].fill(self.types[i]);
            labels[start + before..start + len].fill(self.types[i + 1]);
        }
        labels
    }
}
