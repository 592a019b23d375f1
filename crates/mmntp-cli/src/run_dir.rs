//! The layout of a run directory (`mmntp train --out`): the file names are
//! [`mmntp_vocab::run_dir`]'s (the one place, which the nn trainer and xtask use too); this
//! adds the columns of `metrics.csv`. `train` writes them, `evaluate`, `info` and `plot
//! training` read them.

pub use mmntp_vocab::run_dir::{
    BEST_CHECKPOINT, LAST_CHECKPOINT, LINEAR, LOCK, METRICS, RUN_FILES, RUN_INFO, TRAINING_PLOT,
    TRAIN_STATE,
};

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
