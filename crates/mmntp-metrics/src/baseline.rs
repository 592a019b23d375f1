//! The constant-velocity (CV) baseline: the last observed velocity held over the whole
//! prediction, as a one-mode [`Prediction`] scored by the same code as any model.

use crate::types::{Mode, Position, Prediction, TimeGrid, Velocity};

/// One mode of probability 1 at `velocity * (t + 1) * step_s` for step `t`, relative to the
/// last observed position. It carries no covariances and no manoeuvres, so meanNLL and maxACC
/// are `None` for a CV-only evaluation.
pub fn constant_velocity(velocity: Velocity, time: &TimeGrid) -> Prediction {
    let positions = (1..=time.steps)
        .map(|n| {
            let t = n as f64 * time.step_s;
            Position::new(velocity.lat * t, velocity.long * t)
        })
        .collect();
    Prediction::new(vec![Mode::from_positions(1.0, positions)])
}

/// CV from the last observed displacement `last_displacement` (position at the last observed
/// frame minus the one before), taken over `observed_step_s` seconds (0.2 s after
/// decimation to 5 Hz).
pub fn constant_velocity_from_displacement(
    last_displacement: Position,
    observed_step_s: f64,
    time: &TimeGrid,
) -> Prediction {
    constant_velocity(
        Velocity::from_displacement(last_displacement, observed_step_s),
        time,
    )
}
