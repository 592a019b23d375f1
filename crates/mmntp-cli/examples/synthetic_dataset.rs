//! Simulates a synthetic highway and saves a prepared dataset directory, the same as
//! `mmntp simulate` followed by `mmntp prepare` (which live on another branch).
//!
//! `cargo run --release -p mmntp-cli --example synthetic_dataset -- OUT_DIR [MINUTES] [SEED] [RECORDINGS_DIR]`
//! (with RECORDINGS_DIR the highD files of the recording are written there too)
use mmntp_data::{prepare, simulate, PrepareConfig, SimulationConfig};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(out) = args.first() else {
        eprintln!("usage: synthetic_dataset OUT_DIR [MINUTES] [SEED] [RECORDINGS_DIR]");
        std::process::exit(2);
    };
    let minutes: f64 = args.get(1).and_then(|m| m.parse().ok()).unwrap_or(20.0);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let run = || -> Result<(), String> {
        let config = SimulationConfig {
            seed,
            minutes,
            ..SimulationConfig::default()
        };
        let synthetic = match args.get(3) {
            Some(dir) => {
                mmntp_data::write_synthetic(dir, "01", &config)
                    .map_err(|e| e.to_string())?
                    .0
            }
            None => simulate(&config, "01").map_err(|e| e.to_string())?,
        };
        let mut prep = PrepareConfig::default();
        prep.split.seed = seed;
        let dataset = prepare(&[synthetic.recording], &prep).map_err(|e| e.to_string())?;
        dataset
            .save(std::path::Path::new(out))
            .map_err(|e| e.to_string())?;
        println!(
            "{out}: {} train, {} val, {} test windows",
            dataset.train.len(),
            dataset.val.len(),
            dataset.test.len()
        );
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
