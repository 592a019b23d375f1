//! `mmntp prepare`: recordings to a dataset directory (and optionally an NPZ for NumPy).

use std::path::PathBuf;

use clap::Args;
use mmntp_data::{
    export_npz, prepare, DataError, PrepareConfig, Recording, SplitConfig, SplitCounts,
};

use crate::input::{read_inputs, InputFormat, ReadOptions};
use crate::output::{emit, outln};

/// Reads every input, cuts windows (15 observed + 25 predicted steps at 5 Hz), splits the
/// tracks 70/10/20, balances train and val, normalises, and writes the dataset directory.
#[derive(Args, Debug)]
pub struct PrepareArgs {
    /// Format of the inputs.
    #[arg(long, value_enum)]
    pub format: InputFormat,
    /// highD/exiD: directories or XX_tracks.csv files; NGSIM: a file; CommonRoad: XML files
    /// or directories of them.
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// Dataset directory to write (train.bin, val.bin, test.bin, surroundings.bin, meta.json).
    #[arg(long, value_name = "DATASET_DIR")]
    pub out: PathBuf,
    /// Seed of the track split and of the lane-keep windows kept by balancing.
    #[arg(long, default_value_t = 0, value_name = "S")]
    pub seed: u64,
    /// Also write every split into one NumPy .npz archive.
    #[arg(long, value_name = "FILE.npz")]
    pub export_npz: Option<PathBuf>,
    /// NGSIM location to read from a portal CSV holding several (e.g. us-101, i-80).
    #[arg(long, value_name = "L")]
    pub location: Option<String>,
    /// Keep every train and val window instead of balancing them by manoeuvre (SPEC 1.2
    /// item 10). Where lane changes are frequent, as on the synthetic highway, the lane-change
    /// windows alone already hold as many LK steps as LC steps, so balancing keeps no pure
    /// lane-keep window at all and the model never sees a vehicle keep its lane for 5 s.
    #[arg(long)]
    pub no_balance: bool,
    /// highD: sort rows that are out of frame order, drop repeated frames and interpolate
    /// gaps of up to 5 s instead of rejecting the file; what was repaired goes to stderr.
    #[arg(long)]
    pub repair: bool,
}

/// The data crate's error, plus the usual reason a dataset comes out empty: tracks shorter
/// than one window (CommonRoad scenarios are cut to a few seconds).
fn explain(error: &DataError, recordings: &[Recording], config: &PrepareConfig) -> String {
    let windows = &config.windows;
    let longest = recordings
        .iter()
        .flat_map(|r| {
            r.tracks
                .iter()
                .map(move |t| (t.len() as f64 * windows.step_rate / r.frame_rate) as usize)
        })
        .max()
        .unwrap_or(0);
    if longest < windows.span() {
        format!(
            "{error} (the longest track has about {longest} steps of {} s, a window needs {}: \
             {} observed + {} predicted + {} look-ahead)",
            windows.step_seconds(),
            windows.span(),
            windows.observed,
            windows.predicted,
            windows.lookahead
        )
    } else {
        error.to_string()
    }
}

pub fn run(args: &PrepareArgs) -> Result<(), String> {
    let options = ReadOptions {
        location: args.location.clone(),
        repair: args.repair,
    };
    let inputs = read_inputs(args.format, &args.inputs, &options)?;
    eprint!("{}", crate::input::repair_report(&inputs));
    let recordings: Vec<_> = inputs.into_iter().map(|input| input.recording).collect();
    let config = PrepareConfig {
        split: SplitConfig {
            seed: args.seed,
            balance: !args.no_balance,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let dataset = prepare(&recordings, &config).map_err(|e| explain(&e, &recordings, &config))?;
    dataset.save(&args.out).map_err(|e| e.to_string())?;
    let mut report = String::new();
    let rows: usize = recordings.iter().map(|r| r.rows()).sum();
    outln!(
        report,
        "{} recordings, {} rows -> {}",
        recordings.len(),
        rows,
        args.out.display()
    );
    outln!(
        report,
        "{:<6} {:>8} {:>7}   {:>8} {:>8} {:>8}   {:>9} {:>9} {:>9}",
        "split",
        "windows",
        "tracks",
        "LK",
        "RLC",
        "LLC",
        "LK steps",
        "RLC steps",
        "LLC steps"
    );
    for counts in dataset.meta().counts {
        let SplitCounts {
            split,
            windows,
            tracks,
            future_steps,
            windows_by_manoeuvre,
        } = counts;
        outln!(
            report,
            "{:<6} {:>8} {:>7}   {:>8} {:>8} {:>8}   {:>9} {:>9} {:>9}",
            split.name(),
            windows,
            tracks,
            windows_by_manoeuvre[0],
            windows_by_manoeuvre[1],
            windows_by_manoeuvre[2],
            future_steps[0],
            future_steps[1],
            future_steps[2]
        );
    }
    outln!(
        report,
        "(windows by their first predicted manoeuvre; steps = predicted steps per label)"
    );
    if let Some(npz) = &args.export_npz {
        export_npz(&dataset, npz).map_err(|e| e.to_string())?;
        outln!(report, "wrote {}", npz.display());
    }
    emit(&report)
}
