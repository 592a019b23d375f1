//! # mmntp-metrics
//!
//! Scores any trajectory and manoeuvre predictor in metres and seconds, the way the MMnTP
//! paper (Mozaffari et al., RA-L 2023) does, on plain structs: no tensors, no model, so a
//! user's own predictor is scored by exactly the same code as MMnTP and the
//! constant-velocity baseline.
//!
//! - [`types`]: the data model ([`Prediction`] of [`Mode`]s, [`GroundTruth`], [`TimeGrid`]).
//! - [`evaluate`]: one pass over a test set, giving an [`Evaluation`] with minRMSE-K (both
//!   [`Convention`]s), minADE-K, minFDE-K, miss rate, meanNLL, maxACC-K, div_K,
//!   CollisionRate, OffroadRate and a per-manoeuvre breakdown.
//! - [`sample`]: the per-sample building blocks (overlap, collision, off-road, mixture NLL).
//! - [`baseline`]: the constant-velocity predictor.
//! - [`linear`]: the linear (ridge regression) baseline, fitted in closed form.
//! - [`balance`]: a seeded manoeuvre-balanced subset for maxACC.
//! - [`tables`], [`report`], [`results`]: the paper's Tables I-IV as text and Markdown, and
//!   the `results.json` long form.
//!
//! The crate never prints; rendering returns `String`s and files are written atomically.
//! The exact definition of every metric is in the crate's `README.md`.
//!
//! ```
//! use mmntp_metrics::*;
//!
//! let time = TimeGrid { step_s: 0.2, steps: 25 };
//! // The truth drives at 30 m/s straight ahead; CV predicts exactly that.
//! let truth = GroundTruth::new(
//!     (1..=25).map(|n| Position::new(0.0, 30.0 * 0.2 * n as f64)).collect(),
//! );
//! let cv = constant_velocity(Velocity { lat: 0.0, long: 30.0 }, &time);
//! let eval = evaluate("CV", &[cv], &[truth], &EvalConfig::default()).unwrap();
//! assert!(eval.min_rmse(Convention::Cumulative, 1).unwrap()[4] < 1e-9);
//! let text = Report::new(vec![eval]).render_text();
//! assert!(text.contains("CV"));
//! ```

pub mod balance;
pub mod baseline;
pub mod error;
pub mod evaluation;
pub mod linear;
pub mod report;
pub mod results;
pub mod sample;
pub mod tables;
pub mod types;
pub mod validate;

pub use balance::{
    balance_by_manoeuvre, balance_classes, balance_steps, balance_test_set, BalanceRule,
    BalancedSubset,
};
pub use baseline::{constant_velocity, constant_velocity_from_displacement};
pub use error::{Location, MetricsError, Result};
pub use evaluation::{
    evaluate, ClassMetrics, Convention, Coverage, DisplacementMetrics, EvalConfig, Evaluation,
    ModeChoice, PlausibilityModes, CALIBRATED_1_SIGMA, CALIBRATED_2_SIGMA,
    CALIBRATED_MEDIAN_MAHALANOBIS_SQ,
};
pub use linear::{
    HistoryInput, LambdaScore, LinearBaseline, LinearLayout, LinearSample, LinearWindow,
    NormalEquations, TargetKind, DEFAULT_LAMBDAS,
};
pub use report::{write_atomic, Report, WrittenFiles};
pub use results::{ResultRow, Results};
pub use sample::OverlapThresholds;
pub use tables::{Table, TableRow};
pub use types::{
    Covariance, GroundTruth, LateralBounds, Manoeuvre, Mode, Position, Prediction, RoadBounds,
    StepGaussian, TimeGrid, VehicleBox, VehicleSize, Velocity,
};
