//! The linear baseline (`Linear` in the tables): a ridge regression from one window's
//! observed inputs to its future positions, fitted in closed form on the training split.
//!
//! - **Inputs** (one row per window): the `observed x features` raw input features, then the
//!   `observed x 2` history ([`HistoryInput`]: the per-step displacements, or the positions
//!   relative to the last observed one). Each column is standardised with the training
//!   split's mean and standard deviation (a constant column is dropped: its weights are 0).
//! - **Outputs**: the `predicted x 2` future positions `[lat, long]` relative to the last
//!   observed position, centred on their training mean (the intercept, not penalised).
//!   Regressing the per-step displacements and summing them ([`TargetKind`]) gives the
//!   same predictions for one `lambda`: the ridge solution is linear in the targets and
//!   positions are a fixed linear map (a cumulative sum) of displacements.
//! - **Fit**: `W = (Z'Z / n + lambda I)^-1 Z'Y / n` by Cholesky in f64 (the normal equations
//!   of the standardised inputs `Z`), for every `lambda` of a small grid; the one with the
//!   least validation RMSE over all predicted steps (the cumulative minRMSE-1 at the last
//!   horizon) is kept.
//! - **Uncertainty**: the per-step second moment of the validation residuals (truth minus
//!   prediction, positions), as one bivariate Gaussian per step, so meanNLL and the Coverage
//!   table are defined for it. One mode, probability 1, no manoeuvres.
//!
//! [`LinearBaseline::predict`] is a plain function of one window's raw inputs, so it works on
//! any windows with the same layout; the file ([`LinearBaseline::save`], JSON) carries its own
//! statistics, so it does not depend on the dataset it is applied to.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::types::{Covariance, Mode, Position, Prediction};

mod cholesky;
mod normal;

pub use normal::NormalEquations;

/// The `format` field of a linear-baseline file.
pub const LINEAR_FORMAT: &str = "mmntp-linear-baseline";
/// The file layout's version; bump on any change of its fields' meaning.
pub const LINEAR_VERSION: u32 = 1;
/// The default `lambda` grid (relative to the standardised inputs' unit variance).
pub const DEFAULT_LAMBDAS: [f64; 8] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0];
/// The least standard deviation of a residual Gaussian (m): a perfect fit would otherwise
/// give a zero sigma, which the metrics reject.
const MIN_SIGMA_M: f64 = 1e-6;
/// Windows per block of the parallel accumulation; blocks are summed in order, so the fit is
/// the same whatever the number of threads.
const BLOCK: usize = 2048;
/// Blocks accumulated at the same time (bounds the memory of the partial normal equations).
const BLOCKS_AT_ONCE: usize = 8;

/// How the observed history enters the regression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HistoryInput {
    /// The per-step displacements `[d_lat, d_long]` into each observed step, as stored.
    #[default]
    Displacements,
    /// The observed positions relative to the last observed one (whose own entry is 0).
    Positions,
}

impl HistoryInput {
    pub fn name(self) -> &'static str {
        match self {
            HistoryInput::Displacements => "displacements",
            HistoryInput::Positions => "positions",
        }
    }
}

/// What the regression's outputs are; both give the same predictions for one `lambda`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    /// The future positions relative to the last observed one.
    #[default]
    Positions,
    /// The per-step future displacements, summed into positions when predicting.
    Displacements,
}

/// The shape of one window and how it is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinearLayout {
    /// Observed steps (15).
    pub observed: usize,
    /// Input features per observed step (18).
    pub features: usize,
    /// Predicted steps (25).
    pub predicted: usize,
    pub history: HistoryInput,
    pub targets: TargetKind,
}

impl LinearLayout {
    /// The SPEC's window (15 x 18 inputs, 25 steps) read the default way.
    pub fn new(observed: usize, features: usize, predicted: usize) -> Self {
        Self {
            observed,
            features,
            predicted,
            history: HistoryInput::default(),
            targets: TargetKind::default(),
        }
    }

    /// Columns of the design matrix (without the intercept).
    pub fn inputs(&self) -> usize {
        self.observed * (self.features + 2)
    }

    /// Regression outputs: two per predicted step.
    pub fn outputs(&self) -> usize {
        self.predicted * 2
    }

    fn check(&self) -> Result<()> {
        if self.observed == 0 || self.predicted == 0 {
            return Err(MetricsError::Linear(format!(
                "a window needs observed and predicted steps, got {} and {}",
                self.observed, self.predicted
            )));
        }
        Ok(())
    }

    /// Checks one window's slices; `at` names it in the error.
    fn check_window(&self, window: &LinearWindow<'_>, at: &dyn Fn() -> String) -> Result<()> {
        let wrong = |what: &str, found: usize, expected: usize| {
            MetricsError::Linear(format!(
                "{}: {what} has {found} values, the baseline takes {expected}",
                at()
            ))
        };
        let o = self.observed;
        if window.features.len() != o * self.features {
            return Err(wrong(
                "the input features",
                window.features.len(),
                o * self.features,
            ));
        }
        if window.history.len() != o * 2 {
            return Err(wrong("the history", window.history.len(), o * 2));
        }
        if let Some(i) = window
            .features
            .iter()
            .chain(window.history)
            .position(|v| !v.is_finite())
        {
            return Err(MetricsError::Linear(format!(
                "{}: input value {i} is not finite",
                at()
            )));
        }
        Ok(())
    }

    /// The design row of a window (checked) into `out` (`inputs()` values).
    fn design_row(&self, window: &LinearWindow<'_>, out: &mut [f64]) {
        let nf = self.observed * self.features;
        for (o, &v) in out[..nf].iter_mut().zip(window.features) {
            *o = v as f64;
        }
        let hist = &mut out[nf..];
        match self.history {
            HistoryInput::Displacements => {
                for (o, &v) in hist.iter_mut().zip(window.history) {
                    *o = v as f64;
                }
            }
            HistoryInput::Positions => {
                // Position of observed step k relative to the last: minus the displacements
                // into the steps after it.
                let (mut lat, mut long) = (0.0, 0.0);
                for k in (0..self.observed).rev() {
                    hist[2 * k] = lat;
                    hist[2 * k + 1] = long;
                    lat -= window.history[2 * k] as f64;
                    long -= window.history[2 * k + 1] as f64;
                }
            }
        }
    }

    /// The regression outputs of a sample (targets checked) into `out` (`outputs()` values).
    fn output_row(&self, targets: &[f32], out: &mut [f64]) {
        match self.targets {
            TargetKind::Displacements => {
                for (o, &v) in out.iter_mut().zip(targets) {
                    *o = v as f64;
                }
            }
            TargetKind::Positions => {
                let (mut lat, mut long) = (0.0, 0.0);
                for (o, d) in out.chunks_exact_mut(2).zip(targets.chunks_exact(2)) {
                    lat += d[0] as f64;
                    long += d[1] as f64;
                    o[0] = lat;
                    o[1] = long;
                }
            }
        }
    }

    /// Regression outputs to positions, in place.
    fn outputs_to_positions(&self, out: &mut [f64]) {
        if self.targets == TargetKind::Displacements {
            let (mut lat, mut long) = (0.0, 0.0);
            for o in out.chunks_exact_mut(2) {
                lat += o[0];
                long += o[1];
                o[0] = lat;
                o[1] = long;
            }
        }
    }
}

/// One window's raw inputs, in the data crate's layout.
#[derive(Debug, Clone, Copy)]
pub struct LinearWindow<'a> {
    /// `observed * features` raw (not normalised) input features, step by step.
    pub features: &'a [f32],
    /// `observed * 2` displacements `[d_lat, d_long]` into each observed step (m).
    pub history: &'a [f32],
}

/// A window with what happened next: `predicted * 2` future displacements
/// `[d_lat, d_long]` (m), as the data crate stores its targets.
#[derive(Debug, Clone, Copy)]
pub struct LinearSample<'a> {
    pub window: LinearWindow<'a>,
    pub targets: &'a [f32],
}

/// The validation score of one `lambda`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LambdaScore {
    pub lambda: f64,
    /// RMSE (m) of the predicted positions over all steps and windows of the validation
    /// split (NaN without validation windows, `null` in the file).
    #[serde(with = "nan_as_null")]
    pub rmse_m: f64,
}

/// JSON has no NaN: an absent number is `null` in the file and NaN in memory.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// A fitted linear baseline: everything [`LinearBaseline::predict`] needs, and what the file
/// holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearBaseline {
    pub format: String,
    pub version: u32,
    pub layout: LinearLayout,
    /// The chosen ridge penalty.
    pub lambda: f64,
    /// Every `lambda` tried, with its validation RMSE.
    pub validation: Vec<LambdaScore>,
    pub n_train: usize,
    pub n_val: usize,
    /// Per design column: the training mean and standard deviation (0 = constant, unused).
    pub input_mean: Vec<f64>,
    pub input_scale: Vec<f64>,
    /// Per output: the training mean (the intercept).
    pub output_mean: Vec<f64>,
    /// `inputs() x outputs()`, row-major: the weights of the standardised inputs.
    pub weights: Vec<f64>,
    /// Per predicted step: the position residuals' second moment as a Gaussian, measured on
    /// the validation split (on the training split when there is none).
    pub residual: Vec<Covariance>,
}

impl LinearBaseline {
    /// [`NormalEquations::accumulate`] then [`NormalEquations::select`] in one call.
    pub fn fit<'a, 'b, F, G>(
        layout: LinearLayout,
        lambdas: &[f64],
        n_train: usize,
        train: F,
        n_val: usize,
        val: G,
    ) -> Result<Self>
    where
        F: Fn(usize) -> LinearSample<'a> + Sync,
        G: Fn(usize) -> LinearSample<'b> + Sync,
    {
        let normal = NormalEquations::accumulate(layout, n_train, train)?;
        normal.select(lambdas, n_val, val)
    }

    /// The regression outputs as positions for a design row `x` into `out`.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        let no = self.layout.outputs();
        out.copy_from_slice(&self.output_mean);
        for (r, &v) in x.iter().enumerate() {
            let s = self.input_scale[r];
            if s == 0.0 {
                continue;
            }
            let z = (v - self.input_mean[r]) / s;
            for (o, w) in out.iter_mut().zip(&self.weights[r * no..(r + 1) * no]) {
                *o += z * w;
            }
        }
        self.layout.outputs_to_positions(out);
    }

    /// The predicted future positions of one window, `[lat, long]` per step.
    pub fn predict_positions(&self, window: LinearWindow<'_>) -> Result<Vec<Position>> {
        self.layout
            .check_window(&window, &|| "the window".to_string())?;
        let mut x = vec![0.0; self.layout.inputs()];
        self.layout.design_row(&window, &mut x);
        let mut out = vec![0.0; self.layout.outputs()];
        self.apply(&x, &mut out);
        Ok(out
            .chunks_exact(2)
            .map(|p| Position::new(p[0], p[1]))
            .collect())
    }

    /// One window's prediction for the metrics: one mode of probability 1 with the fitted
    /// residual Gaussian at every step, no manoeuvres.
    pub fn predict(&self, window: LinearWindow<'_>) -> Result<Prediction> {
        let positions = self.predict_positions(window)?;
        let mut mode = Mode::from_positions(1.0, positions);
        mode.position_covariances = Some(self.residual.clone());
        Ok(Prediction::new(vec![mode]))
    }

    /// Checks that windows of `observed x features` inputs and `predicted` steps fit.
    pub fn check_layout(&self, observed: usize, features: usize, predicted: usize) -> Result<()> {
        let l = &self.layout;
        if (l.observed, l.features, l.predicted) != (observed, features, predicted) {
            return Err(MetricsError::Linear(format!(
                "fitted on windows of {} x {} inputs and {} predicted steps, these have {} x {} \
                 and {}",
                l.observed, l.features, l.predicted, observed, features, predicted
            )));
        }
        Ok(())
    }

    /// Whether every array has the length the layout implies and every number is usable.
    fn consistency(&self) -> std::result::Result<(), String> {
        if self.format != LINEAR_FORMAT {
            return Err(format!(
                "not a linear-baseline file (format {:?}, expected {LINEAR_FORMAT:?})",
                self.format
            ));
        }
        if self.version != LINEAR_VERSION {
            return Err(format!(
                "linear-baseline file version {}, this program reads version {LINEAR_VERSION}",
                self.version
            ));
        }
        let l = &self.layout;
        if l.observed == 0 || l.predicted == 0 {
            return Err("the layout has no observed or no predicted steps".into());
        }
        let (ni, no) = (l.inputs(), l.outputs());
        for (name, found, wanted) in [
            ("input_mean", self.input_mean.len(), ni),
            ("input_scale", self.input_scale.len(), ni),
            ("output_mean", self.output_mean.len(), no),
            ("weights", self.weights.len(), ni * no),
            ("residual", self.residual.len(), l.predicted),
        ] {
            if found != wanted {
                return Err(format!(
                    "{name} has {found} values, the layout needs {wanted}"
                ));
            }
        }
        let mut numbers = self
            .input_mean
            .iter()
            .chain(&self.input_scale)
            .chain(&self.output_mean)
            .chain(&self.weights);
        if numbers.any(|v| !v.is_finite()) || self.input_scale.iter().any(|&s| s < 0.0) {
            return Err("a weight or statistic is not a finite number (or a scale < 0)".into());
        }
        if let Some(t) = self.residual.iter().position(|c| {
            !(c.sigma_lat.is_finite()
                && c.sigma_lat > 0.0
                && c.sigma_long.is_finite()
                && c.sigma_long > 0.0
                && c.rho.abs() < 1.0)
        }) {
            return Err(format!("the residual Gaussian of step {t} is not proper"));
        }
        Ok(())
    }

    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string(self)?)
    }

    /// Writes the baseline as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::report::write_atomic(path, self.to_json()?.as_bytes())
    }

    /// Reads a file written by [`LinearBaseline::save`], checking it is one and consistent.
    pub fn load(path: &Path) -> Result<Self> {
        let bad = |reason: String| MetricsError::LinearFile {
            path: path.to_path_buf(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
        Self::from_json(&text).map_err(bad)
    }

    /// Parses [`LinearBaseline::to_json`]'s text with [`LinearBaseline::load`]'s checks; the
    /// error says what is wrong (the caller names where the text came from).
    pub fn from_json(text: &str) -> std::result::Result<Self, String> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| format!("not a linear-baseline file (JSON: {e})"))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(LINEAR_FORMAT) {
            return Err(format!(
                "not a linear-baseline file (no \"format\": {LINEAR_FORMAT:?})"
            ));
        }
        let baseline: LinearBaseline =
            serde_json::from_value(value).map_err(|e| format!("malformed: {e}"))?;
        baseline.consistency()?;
        Ok(baseline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_positions_are_relative_to_the_last_observed_step() {
        let layout = LinearLayout {
            history: HistoryInput::Positions,
            ..LinearLayout::new(3, 0, 1)
        };
        // Displacements into steps 0, 1, 2: the positions relative to step 2 are
        // step 1 = -(d2), step 0 = -(d1 + d2).
        let history = [9.0, 9.0, 1.0, 2.0, 3.0, 5.0];
        let mut x = vec![0.0; layout.inputs()];
        layout.design_row(
            &LinearWindow {
                features: &[],
                history: &history,
            },
            &mut x,
        );
        assert_eq!(x, vec![-4.0, -7.0, -3.0, -5.0, 0.0, 0.0]);
    }
}
