//! The crate's one error type.
//!
//! Every variant that comes from bad input names where it was found (sample, mode and step
//! indices into the slices given to [`evaluate`](crate::evaluate)), so a user can find the
//! offending value in their own data.

use std::fmt;
use std::path::PathBuf;

/// Where in the evaluated input a problem was found: indices into the `predictions` /
/// `truths` slices, the prediction's `modes` and the per-step vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Location {
    pub sample: Option<usize>,
    pub mode: Option<usize>,
    pub step: Option<usize>,
}

impl Location {
    pub fn sample(sample: usize) -> Self {
        Self {
            sample: Some(sample),
            ..Self::default()
        }
    }

    pub fn mode(sample: usize, mode: usize) -> Self {
        Self {
            sample: Some(sample),
            mode: Some(mode),
            step: None,
        }
    }

    pub fn with_step(self, step: usize) -> Self {
        Self {
            step: Some(step),
            ..self
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if let Some(s) = self.sample {
            parts.push(format!("sample {s}"));
        }
        if let Some(m) = self.mode {
            parts.push(format!("mode {m}"));
        }
        if let Some(t) = self.step {
            parts.push(format!("step {t}"));
        }
        if parts.is_empty() {
            f.write_str("input")
        } else {
            f.write_str(&parts.join(", "))
        }
    }
}

/// Everything that can go wrong while scoring predictions or writing reports.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MetricsError {
    #[error("no samples to evaluate")]
    NoSamples,

    #[error("{predictions} predictions but {truths} ground truths: they must pair up one to one")]
    SampleCountMismatch { predictions: usize, truths: usize },

    #[error("{at}: the prediction has no modes")]
    NoModes { at: Location },

    #[error("{at}: {what} has {found} steps, expected {expected}")]
    StepCountMismatch {
        at: Location,
        what: &'static str,
        found: usize,
        expected: usize,
    },

    #[error(
        "{at}: the prediction has {found} modes but sample 0 has {expected}; \
         every prediction of one evaluation needs the same number of modes"
    )]
    ModeCountMismatch {
        at: Location,
        found: usize,
        expected: usize,
    },

    #[error("{at}: {field} is {value}, not a finite number")]
    NotFinite {
        at: Location,
        field: &'static str,
        value: f64,
    },

    #[error("{at}: {field} is {value}, but it {requirement}")]
    OutOfRange {
        at: Location,
        field: &'static str,
        value: f64,
        requirement: &'static str,
    },

    #[error("{at}: mode probabilities sum to {sum}, expected 1 within {tolerance}")]
    ProbabilitySum {
        at: Location,
        sum: f64,
        tolerance: f64,
    },

    #[error(
        "{at}: {field} is missing here but given for other samples or modes; \
         give it everywhere or nowhere"
    )]
    PartiallyGiven { at: Location, field: &'static str },

    #[error("{at}: {field} is required here but missing")]
    Missing { at: Location, field: &'static str },

    #[error("invalid manoeuvre label {label}: expected 0 (LK), 1 (RLC) or 2 (LLC)")]
    InvalidManoeuvreLabel { label: i64 },

    #[error("horizon {horizon_s} s: {reason}")]
    InvalidHorizon { horizon_s: f64, reason: String },

    #[error("invalid configuration: {0}")]
    InvalidConfig(String),

    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("results JSON: {0}")]
    Json(#[from] serde_json::Error),

    /// Fitting or applying the linear baseline went wrong (no windows, a window of the wrong
    /// size, a non-finite input).
    #[error("linear baseline: {0}")]
    Linear(String),

    /// A linear-baseline file that cannot be read, is not one, or is inconsistent.
    #[error("{path}: {reason}")]
    LinearFile { path: PathBuf, reason: String },
}

pub type Result<T, E = MetricsError> = std::result::Result<T, E>;

impl From<mmntp_vocab::UnknownManoeuvre> for MetricsError {
    fn from(e: mmntp_vocab::UnknownManoeuvre) -> Self {
        MetricsError::InvalidManoeuvreLabel { label: e.label }
    }
}
