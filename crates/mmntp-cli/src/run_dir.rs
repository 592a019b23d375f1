//! The layout of a run directory (`mmntp train --out`): every file name in one place.
//! `train` writes them (the three checkpoint files through the nn trainer, which owns how
//! they are written), `evaluate`, `info` and `plot training` read them.

pub use mmntp_nn::train::{BEST_CHECKPOINT, LAST_CHECKPOINT, TRAIN_STATE};

/// What the run is (`train::RunInfo`): its name, model, training settings and data.
pub const RUN_INFO: &str = "run.json";
/// One row per validated epoch: [`METRICS_HEADER`].
pub const METRICS: &str = "metrics.csv";
/// The columns of [`METRICS`].
pub const METRICS_HEADER: &str = "epoch,step,train_loss,train_trajectory_nll,train_manoeuvre_loss,\
val_min_rmse_1_5s_m,lr,seconds\n";

/// The header of a `metrics.csv` written before the loss parts were logged.
const METRICS_HEADER_WITHOUT_PARTS: &str = "epoch,step,train_loss,val_min_rmse_1_5s_m,lr,seconds";

/// `metrics.csv` text in today's columns ([`METRICS_HEADER`]): a file written before the loss
/// parts were logged gets empty part columns, so a resumed run appends lines of one shape.
pub fn current_metrics(text: &str) -> Result<String, String> {
    let mut lines = text.lines();
    match lines.next().map(str::trim) {
        None => Ok(METRICS_HEADER.to_string()),
        Some(header) if header == METRICS_HEADER.trim_end() => Ok(text.to_string()),
        Some(METRICS_HEADER_WITHOUT_PARTS) => {
            let mut out = METRICS_HEADER.to_string();
            for (i, line) in lines.enumerate() {
                let fields: Vec<&str> = line.split(',').collect();
                if fields.len() != 6 {
                    return Err(format!(
                        "line {} has {} fields where its header has 6",
                        i + 2,
                        fields.len()
                    ));
                }
                out.push_str(&format!(
                    "{},,,{}\n",
                    fields[..3].join(","),
                    fields[3..].join(",")
                ));
            }
            Ok(out)
        }
        Some(other) => Err(format!(
            "unknown columns {other:?} (this mmntp writes {:?})",
            METRICS_HEADER.trim_end()
        )),
    }
}
/// The linear baseline fitted before training (the prior of `prior = "linear"` models).
pub const LINEAR: &str = "linear.json";
/// The lock file `train` holds while it runs.
pub const LOCK: &str = "train.lock";
/// `mmntp plot training`'s default output.
pub const TRAINING_PLOT: &str = "training.svg";

/// Files whose presence means a run directory already holds a run.
pub const RUN_FILES: [&str; 4] = [RUN_INFO, LAST_CHECKPOINT, BEST_CHECKPOINT, TRAIN_STATE];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_metrics_file_without_the_loss_parts_gets_empty_part_columns() {
        let old = "epoch,step,train_loss,val_min_rmse_1_5s_m,lr,seconds\n1,4,2.5,3.25,0.001,1.5\n";
        assert_eq!(
            current_metrics(old).unwrap(),
            format!("{METRICS_HEADER}1,4,2.5,,,3.25,0.001,1.5\n")
        );
        let today = format!("{METRICS_HEADER}1,4,2.5,2,0.5,3.25,0.001,1.5\n");
        assert_eq!(current_metrics(&today).unwrap(), today);
        assert_eq!(current_metrics("").unwrap(), METRICS_HEADER);
        let short = "epoch,step,train_loss,val_min_rmse_1_5s_m,lr,seconds\n1,4,2.5\n";
        assert!(current_metrics(short)
            .unwrap_err()
            .contains("line 2 has 3 fields"));
        assert!(current_metrics("a,b\n")
            .unwrap_err()
            .contains("unknown columns"));
    }
}
