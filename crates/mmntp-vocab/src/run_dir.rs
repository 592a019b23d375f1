//! The names of the files in a run directory (`mmntp train --out`), decided once: the nn
//! trainer writes the checkpoints, the CLI the rest, `cargo xtask train-and-evaluate` and the
//! Python package read them.

/// The best checkpoint by validation minRMSE-1 at 5 s.
pub const BEST_CHECKPOINT: &str = "best.safetensors";
/// The checkpoint of the last finished epoch.
pub const LAST_CHECKPOINT: &str = "last.safetensors";
/// The resume state (weights, optimiser, schedule, counters) of the last finished epoch.
pub const TRAIN_STATE: &str = "last.train.safetensors";
/// What the run is: its name, model, training settings and data.
pub const RUN_INFO: &str = "run.json";
/// One row per validated epoch.
pub const METRICS: &str = "metrics.csv";
/// The linear baseline fitted before training (the prior of `prior = "linear"` models).
pub const LINEAR: &str = "linear.json";
/// The lock file `train` holds while it runs.
pub const LOCK: &str = "train.lock";
/// `mmntp plot training`'s default output.
pub const TRAINING_PLOT: &str = "training.svg";

/// Files whose presence means a run directory already holds a run.
pub const RUN_FILES: [&str; 4] = [RUN_INFO, LAST_CHECKPOINT, BEST_CHECKPOINT, TRAIN_STATE];
