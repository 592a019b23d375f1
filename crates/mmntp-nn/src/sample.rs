//! The plain structs the trainer and the predictor consume.
//!
//! They carry already-normalised numbers in fixed layouts so that any data pipeline can fill
//! them; the data crate's dataset is converted into them one level up.

use serde::{Deserialize, Serialize};

use crate::config::{ModelConfig, MANOEUVRE_CLASSES};
use crate::NnError;

/// Min-max statistics of the training split (SPEC 1.2 item 11), stored in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Per input feature minimum (`features` values).
    pub input_min: Vec<f32>,
    /// Per input feature maximum.
    pub input_max: Vec<f32>,
    /// Minimum of the target displacement channels `[d_lat, d_long]` in metres.
    pub target_min: [f32; 2],
    /// Maximum of the target displacement channels.
    pub target_max: [f32; 2],
}

impl Normalisation {
    /// Statistics that leave numbers unchanged (range `[0, 1]`), for tests and raw runs.
    pub fn identity(features: usize) -> Self {
        Self {
            input_min: vec![0.0; features],
            input_max: vec![1.0; features],
            target_min: [0.0; 2],
            target_max: [1.0; 2],
        }
    }

    /// Range `max - min` of target channel `c`.
    pub fn target_range(&self, c: usize) -> f32 {
        self.target_max[c] - self.target_min[c]
    }

    /// A normalised displacement channel back in metres.
    pub fn denormalise_target(&self, c: usize, value: f32) -> f32 {
        value * self.target_range(c) + self.target_min[c]
    }

    /// Checks the lengths against the model and that every range is finite.
    pub fn validate(&self, config: &ModelConfig) -> Result<(), NnError> {
        if self.input_min.len() != config.features || self.input_max.len() != config.features {
            return Err(NnError::Config(format!(
                "normalisation has {} / {} input statistics, the model has {} features",
                self.input_min.len(),
                self.input_max.len(),
                config.features
            )));
        }
        let all = self
            .input_min
            .iter()
            .chain(&self.input_max)
            .chain(&self.target_min)
            .chain(&self.target_max);
        if all.into_iter().any(|v| !v.is_finite()) {
            return Err(NnError::Config(
                "normalisation statistics hold a non-finite value".into(),
            ));
        }
        Ok(())
    }
}

/// One training window, normalised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingSample {
    /// `obs_len x features` normalised inputs, row-major (step-major).
    pub inputs: Vec<f32>,
    /// Last observed displacement `[d_lat, d_long]`, normalised: the first decoder input.
    pub history_last: [f32; 2],
    /// `pred_len x 2` normalised target displacements `[d_lat, d_long]` per step.
    pub targets: Vec<f32>,
    /// `pred_len` per-step manoeuvre labels (`LK = 0, RLC = 1, LLC = 2`).
    pub labels: Vec<u8>,
    /// Type vector `U` (`change_periods + 1` labels, SPEC 1.2 item 8).
    pub man_types: Vec<u8>,
    /// Normalised change time per period, `-1` when the period has no change.
    pub man_times: Vec<f32>,
}

impl TrainingSample {
    /// Checks every length and value range against the model; `index` names the sample.
    pub fn validate(&self, config: &ModelConfig, index: usize) -> Result<(), NnError> {
        let bad = |reason: String| Err(NnError::InvalidSample { index, reason });
        let lens = [
            (
                "inputs",
                self.inputs.len(),
                config.obs_len * config.features,
            ),
            ("targets", self.targets.len(), config.pred_len * 2),
            ("labels", self.labels.len(), config.pred_len),
            ("man_types", self.man_types.len(), config.type_positions()),
            ("man_times", self.man_times.len(), config.change_periods),
        ];
        for (what, found, expected) in lens {
            if found != expected {
                return bad(format!("{what} has {found} values, expected {expected}"));
            }
        }
        let floats = self
            .inputs
            .iter()
            .chain(&self.history_last)
            .chain(&self.targets)
            .chain(&self.man_times);
        if let Some(v) = floats.into_iter().find(|v| !v.is_finite()) {
            return bad(format!("holds the non-finite value {v}"));
        }
        if let Some(l) = self
            .labels
            .iter()
            .chain(&self.man_types)
            .find(|&&l| l as usize >= MANOEUVRE_CLASSES)
        {
            return bad(format!(
                "manoeuvre label {l} is not 0 (LK), 1 (RLC) or 2 (LLC)"
            ));
        }
        if let Some(t) = self
            .man_times
            .iter()
            .find(|&&t| t != -1.0 && !(0.0..=1.0).contains(&t))
        {
            return bad(format!("change time {t} is neither -1 nor in [0, 1]"));
        }
        Ok(())
    }
}
