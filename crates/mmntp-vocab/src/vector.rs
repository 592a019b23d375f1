//! The manoeuvre vector (SPEC section 1.2 item 8) and its rules: the `C` change periods of a
//! horizon, a change time as a fraction of its period, the step it maps to, `-1` for none.

use serde::{Deserialize, Serialize};

use crate::manoeuvre::LK;

/// The change time of a period that keeps its first type to the end.
pub const NO_CHANGE: f32 = -1.0;

/// Period `i` of a horizon of `predicted` steps cut into `periods` change periods:
/// `(start, len)`, every period `floor(predicted / periods)` steps long except the last, which
/// absorbs the remainder.
pub fn change_period(predicted: usize, periods: usize, i: usize) -> (usize, usize) {
    let base = predicted / periods.max(1);
    let start = i * base;
    let len = if i + 1 == periods {
        predicted - start
    } else {
        base
    };
    (start, len)
}

/// Every [`change_period`] of the horizon, in order: `(start, len)` per period.
pub fn change_periods(predicted: usize, periods: usize) -> Vec<(usize, usize)> {
    (0..periods)
        .map(|i| change_period(predicted, periods, i))
        .collect()
}

/// The step whose label is type `c` of a manoeuvre vector (`c` in `0..=periods`): the start
/// of each change period, then the horizon's last step.
pub fn type_position_step(predicted: usize, periods: usize, c: usize) -> usize {
    if c < periods {
        change_period(predicted, periods, c).0
    } else {
        predicted - 1
    }
}

/// The normalised change time of a change `offset` steps into a period of `len` steps:
/// `offset / len`, in `(0, 1)` for a change inside the period.
pub fn change_time_of_offset(offset: usize, len: usize) -> f32 {
    offset as f32 / len as f32
}

/// The steps of a period of `len` spent on its first type before the change at normalised
/// time `tau`: `round(tau * len)` (halves up) clamped to the period; the whole period for a
/// negative `tau` ([`NO_CHANGE`]). The inverse of [`change_time_of_offset`].
pub fn steps_before_change(tau: f32, len: usize) -> usize {
    if tau < 0.0 {
        return len;
    }
    // floor(x + 0.5): rounds halves up, the same rule the PyTorch parity script uses.
    ((tau * len as f32 + 0.5).floor().max(0.0) as usize).min(len)
}

/// A manoeuvre vector: `C + 1` manoeuvre types and `C` normalised change times, whether built
/// from a window's labels (the data crate: change times in `(0, 1)` or exactly `-1`) or
/// decoded from the network (the nn crate: any real, a negative one read as no change). Both
/// are the same object of the SPEC and go back to per-step labels by the same rule, so there
/// is one type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManoeuvreVector {
    /// `U`: the type at the start of each period and at the last step.
    pub types: Vec<u8>,
    /// `V`: normalised change time per period; [`NO_CHANGE`] (`-1`) means no change in that
    /// period.
    pub change_times: Vec<f32>,
}

impl ManoeuvreVector {
    /// From the future labels (`len = T_pred`). `types = (m[start_0], .., m[start_{C-1}],
    /// m[T - 1])` ([`type_position_step`]); `change_times[i]` = [`change_time_of_offset`] of
    /// the first step of period `i` whose label differs from the period's first, or
    /// [`NO_CHANGE`].
    pub fn from_labels(future: &[u8], periods: usize) -> Self {
        let layout = change_periods(future.len(), periods);
        let types = (0..=periods)
            .map(|c| future[type_position_step(future.len(), periods, c)])
            .collect();
        let change_times = layout
            .iter()
            .map(|&(start, len)| {
                let period = &future[start..start + len];
                period
                    .iter()
                    .position(|&m| m != period[0])
                    .map_or(NO_CHANGE, |offset| change_time_of_offset(offset, len))
            })
            .collect();
        ManoeuvreVector {
            types,
            change_times,
        }
    }

    /// [`steps_before_change`], where the vector's users look for it.
    pub fn steps_before_change(tau: f32, len: usize) -> usize {
        steps_before_change(tau, len)
    }

    /// Per-step labels (SPEC): in period `i`, steps `[start_i, start_i + k_i)` get `U_i` and
    /// the rest of the period `U_{i+1}`, with `k_i` = [`steps_before_change`]`(V_i, len_i)`
    /// (0-based; the SPEC's `U_{i-1}`, `U_i` with 1-based periods). `V_i < 0` means the whole
    /// period is `U_i`.
    pub fn to_labels(&self, predicted: usize) -> Vec<u8> {
        let mut labels = vec![LK; predicted];
        self.fill_labels(&mut labels);
        labels
    }

    /// [`Self::to_labels`] into a caller's buffer of the horizon's length.
    pub fn fill_labels(&self, labels: &mut [u8]) {
        let periods = self.change_times.len();
        for (i, &tau) in self.change_times.iter().enumerate() {
            let (start, len) = change_period(labels.len(), periods, i);
            let k = steps_before_change(tau, len);
            labels[start..start + k].fill(self.types[i]);
            labels[start + k..start + len].fill(self.types[i + 1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manoeuvre::{LLC, RLC};

    #[test]
    fn periods_of_the_papers_horizon() {
        // 25 steps: 2 periods of floor(25 / 2) = 12, the last 12 + 1; 3 of 8, the last 8 + 1.
        assert_eq!(change_periods(25, 2), vec![(0, 12), (12, 13)]);
        assert_eq!(change_periods(25, 3), vec![(0, 8), (8, 8), (16, 9)]);
        assert_eq!(change_periods(25, 1), vec![(0, 25)]);
        assert_eq!(change_period(25, 2, 1), (12, 13));
        assert!(change_periods(25, 0).is_empty());
        // The types sit at the periods' starts and the last step.
        let steps: Vec<usize> = (0..=2).map(|c| type_position_step(25, 2, c)).collect();
        assert_eq!(steps, vec![0, 12, 24]);
    }

    #[test]
    fn change_times_round_to_steps_by_hand() {
        // 0.25 * 12 = 3; 0.5 * 13 = 6.5 rounds up to 7; 0.04 * 12 = 0.48 rounds to 0;
        // 5 / 12 * 12 = 5 (to the float's error).
        assert_eq!(steps_before_change(0.25, 12), 3);
        assert_eq!(steps_before_change(0.5, 13), 7);
        assert_eq!(steps_before_change(0.04, 12), 0);
        assert_eq!(steps_before_change(5.0 / 12.0, 12), 5);
        // Negative: no change; past the end: clamped to the period.
        assert_eq!(steps_before_change(NO_CHANGE, 12), 12);
        assert_eq!(steps_before_change(-0.2, 12), 12);
        assert_eq!(steps_before_change(2.0, 13), 13);
        assert_eq!(change_time_of_offset(5, 12), 5.0 / 12.0);
        // Every offset of every period length comes back.
        for len in 1..=100 {
            for offset in 0..=len {
                let tau = change_time_of_offset(offset, len);
                assert_eq!(steps_before_change(tau, len), offset, "{offset}/{len}");
            }
        }
    }

    #[test]
    fn a_vector_from_labels_and_back() {
        // LK for 5 steps, RLC from step 5 (5 / 12 into period 0), back to LK at step 20
        // (8 / 13 into period 1).
        let mut m = vec![LK; 25];
        m[5..20].fill(RLC);
        let v = ManoeuvreVector::from_labels(&m, 2);
        assert_eq!(v.types, vec![LK, RLC, LK]);
        assert_eq!(v.change_times, vec![5.0 / 12.0, 8.0 / 13.0]);
        assert_eq!(v.to_labels(25), m);
        let v = ManoeuvreVector::from_labels(&[LLC; 25], 2);
        assert_eq!(v.change_times, vec![NO_CHANGE; 2]);
        assert_eq!(v.to_labels(25), vec![LLC; 25]);
    }

    #[test]
    fn the_serialised_form_is_the_predictions() {
        // `mmntp predict`'s JSON and the nn crate's `ModePrediction` carry these names.
        let v = ManoeuvreVector {
            types: vec![LK, RLC, RLC],
            change_times: vec![0.5, NO_CHANGE],
        };
        let json = serde_json::to_string(&v).unwrap();
        assert_eq!(json, r#"{"types":[0,1,1],"change_times":[0.5,-1.0]}"#);
        assert_eq!(serde_json::from_str::<ManoeuvreVector>(&json).unwrap(), v);
        let names = serde_json::to_string(&crate::Manoeuvre::ALL).unwrap();
        assert_eq!(names, r#"["LK","RLC","LLC"]"#);
    }

    #[test]
    fn reconstruction_follows_the_spec() {
        // RLC from the start, back to LK at step 3 of period 0 (tau 0.25 * 12 = 3), no change
        // in period 1 (-1): steps 0..3 RLC, 3..12 LK, 12..25 LK.
        let v = ManoeuvreVector {
            types: vec![RLC, LK, LK],
            change_times: vec![0.25, NO_CHANGE],
        };
        let m = v.to_labels(25);
        assert_eq!(&m[..3], &[RLC; 3]);
        assert!(m[3..].iter().all(|&x| x == LK));
        // Period 1 has 13 steps: tau 0.5 -> round(6.5) = 7 steps of LK, then LLC from step 19.
        let v = ManoeuvreVector {
            types: vec![LK, LK, LLC],
            change_times: vec![0.9, 0.5],
        };
        let mut m = vec![RLC; 25];
        v.fill_labels(&mut m);
        assert!(m[..19].iter().all(|&x| x == LK));
        assert!(m[19..].iter().all(|&x| x == LLC));
    }
}
