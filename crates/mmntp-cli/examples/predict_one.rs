//! Predict the futures of one target vehicle from Rust: the README's library example.
//!
//! `cargo run --release -p mmntp-cli --example predict_one -- DATASET_DIR CHECKPOINT`
//! (after `cargo xtask train-and-evaluate`: `out/train-and-evaluate/dataset` and
//! `out/train-and-evaluate/runs/MMnTP-N6/best.safetensors`).

use mmntp_data::Dataset;
use mmntp_nn::load_checkpoint;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, checkpoint] = args.as_slice() else {
        return Err("usage: predict_one DATASET_DIR CHECKPOINT".into());
    };
    let dataset = Dataset::load(dataset.as_ref())?;
    let checkpoint = load_checkpoint(checkpoint.as_ref())?;
    let (windows, w) = (&dataset.test, 0); // the first test window: one target vehicle
                                           // The window's raw inputs normalised with the checkpoint's statistics, the model run, and
                                           // its prior (if it has one) added.
    let forecaster = mmntp_cli::glue::Forecaster::new(&checkpoint, 1)?;
    let prediction = &forecaster.predict_windows(windows, &[w])?[0];
    for mode in &prediction.modes {
        let [lat, long] = mode.positions_m[24]; // metres after 5 s, road frame
        println!(
            "p = {:.2}  manoeuvre {:?}  at 5 s: lateral {lat:+.2} m, longitudinal {long:+.1} m",
            mode.probability, mode.manoeuvre.types
        );
    }
    Ok(())
}
