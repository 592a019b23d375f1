//! The vocabulary every mmntp crate shares, with one definition each (SPEC section 1.2):
//! the three manoeuvre classes ([`Manoeuvre`] and its `u8` labels), the manoeuvre vector
//! ([`ManoeuvreVector`]: its change periods, how a change time maps to a step and back, `-1`
//! for no change), the prediction step ([`STEP_S`]) and the file names of a run directory
//! ([`run_dir`]).
//!
//! Plain numbers and serde only: no tensors, no vehicles, no files, so the data, metrics and
//! planning crates use it without depending on the model.

mod manoeuvre;
pub mod run_dir;
mod vector;

pub use manoeuvre::{Manoeuvre, UnknownManoeuvre, LK, LLC, MANOEUVRE_CLASSES, RLC};
pub use vector::{
    change_period, change_periods, change_time_of_offset, steps_before_change, type_position_step,
    ManoeuvreVector, NO_CHANGE,
};

/// Steps per second after decimation (SPEC 1.2: 5 Hz).
pub const STEP_HZ: f64 = 5.0;

/// Seconds per prediction step after decimation, `1 / STEP_HZ`.
pub const STEP_S: f64 = 0.2;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_step_is_the_rate_inverted() {
        assert_eq!(1.0 / STEP_HZ, STEP_S);
        // 25 steps are the SPEC's 5 s horizon.
        assert!((25.0 * STEP_S - 5.0).abs() < 1e-12);
    }
}
