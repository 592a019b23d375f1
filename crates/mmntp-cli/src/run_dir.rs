//! The layout of a run directory (`mmntp train --out`): every file name in one place.
//! `train` writes them (the three checkpoint files through the nn trainer, which owns how
//! they are written), `evaluate`, `info` and `plot training` read them.

pub use mmntp_nn::train::{BEST_CHECKPOINT, LAST_CHECKPOINT, TRAIN_STATE};

/// What the run is (`train::RunInfo`): its name, model, training settings and data.
pub const RUN_INFO: &str = "run.json";
/// One row per validated epoch: [`METRICS_HEADER`].
pub const METRICS: &str = "metrics.csv";
/// The columns of [`METRICS`].
pub const METRICS_HEADER: &str = "epoch,step,train_loss,val_min_rmse_1_5s_m,lr,seconds\n";
/// The linear baseline fitted before training (the prior of `prior = "linear"` models).
pub const LINEAR: &str = "linear.json";
/// The lock file `train` holds while it runs.
pub const LOCK: &str = "train.lock";
/// `mmntp plot training`'s default output.
pub const TRAINING_PLOT: &str = "training.svg";

/// Files whose presence means a run directory already holds a run.
pub const RUN_FILES: [&str; 4] = [RUN_INFO, LAST_CHECKPOINT, BEST_CHECKPOINT, TRAIN_STATE];
