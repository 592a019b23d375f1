//! Per-step manoeuvre labels (SPEC section 1.2, item 6); the manoeuvre vectors they give
//! (item 8) are `mmntp_vocab::ManoeuvreVector::from_labels`.
//!
//! Labelling runs at the step resolution, i.e. at 5 Hz after decimation: the SPEC's slope
//! window "that step and the next 4 (1 s)" is 5 steps of 0.2 s, and lane crossings are
//! changes of the lane between consecutive steps. Lateral positions are in the common frame
//! (positive = left), lanes are counted from the right, so a left lane change raises the lane
//! and has a positive lateral slope in both driving directions.

// The classes, the change periods and the manoeuvre vector are the shared vocabulary's; the
// data crate's old paths name them still.
pub use mmntp_vocab::{
    change_periods, ManoeuvreVector, LK, LLC, MANOEUVRE_CLASSES as MANOEUVRES, RLC,
};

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
