//! `mmntp prepare`: recordings to a dataset directory (and optionally an NPZ for NumPy).

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_cli::protocol::{split_method, SplitArg};
use mmntp_data::{
    export_npz, DataError, Dataset, DatasetBuilder, PrepareConfig, SplitConfig, SplitCounts,
};

use crate::input::{
    check_location, no_recordings, read_unit, recording_bar, repair_report, resolve_format,
    unique_names, units, InputFormat, ReadOptions,
};
use crate::output::{emit, outln};

/// Reads every input, cuts windows (15 observed + 25 predicted steps at 5 Hz), splits the
/// tracks 70/10/20, balances train and val, normalises, and writes the dataset directory.
#[derive(Args, Debug)]
pub struct PrepareArgs {
    /// Format of the inputs (default: told from the files: a tracks file's header, an NGSIM
    /// header or row, an XML root, a directory's files).
    #[arg(long, value_enum)]
    pub format: Option<InputFormat>,
    /// highD/exiD: directories or XX_tracks.csv files; NGSIM: a file; CommonRoad: XML files
    /// or directories of them.
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// Dataset directory to write (train.bin, val.bin, test.bin, surroundings.bin, meta.json).
    #[arg(long, value_name = "DATASET_DIR")]
    pub out: PathBuf,
    /// Seed of the track split (with --split tracks) and of the lane-keep windows kept by
    /// balancing.
    #[arg(long, default_value_t = 0, value_name = "S")]
    pub seed: u64,
    /// How tracks go to train/val/test (70/10/20). Default: cs-lstm for highD and NGSIM (the
    /// paper's protocol), tracks for CommonRoad and exiD (see docs/PROTOCOL.md).
    #[arg(long, value_enum, value_name = "METHOD")]
    pub split: Option<SplitArg>,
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
    /// Every format: mend isolated motion glitches (up to 5 consecutive frames faster than
    /// 100 m/s, interpolated); highD also: drop rows with missing values, sort rows that are
    /// out of frame order, drop repeated frames and interpolate gaps of up to 5 s, instead of
    /// rejecting the file. What was repaired goes to stderr.
    #[arg(long)]
    pub repair: bool,
}

/// The data crate's error, plus the usual reason a dataset comes out empty: tracks shorter
/// than one window (CommonRoad scenarios are cut to a few seconds). `longest` is the longest
/// track in steps.
fn explain(error: &DataError, longest: usize, config: &PrepareConfig) -> String {
    let windows = &config.windows;
    if matches!(error, DataError::NoTrainingWindows) && longest < windows.span() {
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

/// Prepares in two passes over the inputs (see `mmntp_data::stream`): the first labels every
/// recording and keeps a byte per window, the second reads each recording again and appends
/// its kept windows to the dataset files, so memory is bounded by the largest recording
/// instead of growing with their number. The price is reading every input twice.
pub fn run(args: &PrepareArgs) -> Result<(), String> {
    let format = resolve_format(args.format, &args.inputs)?;
    check_location(format, args.location.as_deref())?;
    let options = ReadOptions {
        location: args.location.clone(),
        repair: args.repair,
    };
    let config = PrepareConfig {
        split: SplitConfig {
            seed: args.seed,
            balance: !args.no_balance,
            method: split_method(args.split, format.format()),
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let units = units(format, &args.inputs)?;
    let mut builder = DatasetBuilder::new(&config).map_err(|e| e.to_string())?;
    let mut paths = Vec::new();
    let progress = recording_bar(units.len(), "recordings labelled")?;
    for unit in &units {
        progress.set_message(unit.label());
        for input in read_unit(format, unit, &options)? {
            let report = repair_report(std::slice::from_ref(&input));
            if !report.is_empty() {
                progress.suspend(|| eprint!("{report}"));
            }
            builder
                .survey(&input.recording)
                .map_err(|e| format!("{}: {e}", input.path.display()))?;
            paths.push(input.path);
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    if paths.is_empty() {
        return Err(no_recordings(format));
    }
    let names: Vec<String> = builder.names().map(str::to_owned).collect();
    let paths: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
    for (k, name) in unique_names(&names, &paths).into_iter().enumerate() {
        builder.rename(k, name);
    }
    let longest = builder.longest_track_steps();
    let rows = builder.rows();
    let recordings = builder.recordings();
    let plan = builder.plan().map_err(|e| explain(&e, longest, &config))?;
    let mut writer = plan.write_to(&args.out).map_err(|e| e.to_string())?;
    let progress = recording_bar(units.len(), "recordings written")?;
    for unit in &units {
        progress.set_message(unit.label());
        for input in read_unit(format, unit, &options)? {
            writer
                .add(&input.recording)
                .map_err(|e| format!("{}: {e}", input.path.display()))?;
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    let meta = writer.finish().map_err(|e| explain(&e, longest, &config))?;
    let mut report = String::new();
    outln!(
        report,
        "{} recordings, {} rows -> {} (split: {})",
        recordings,
        rows,
        args.out.display(),
        config.split.method.name()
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
    for counts in &meta.counts {
        if counts.windows == 0 {
            // A training run needs train and val windows; evaluation needs test windows.
            eprintln!(
                "warning: the {} split has no windows (too few or too short tracks for the \
                 {} split; more recordings or `--split tracks` may help)",
                counts.split.name(),
                config.split.method.name()
            );
        }
    }
    for counts in meta.counts {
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
        // The archive holds every split at once, so this loads the whole dataset.
        let dataset = Dataset::load(&args.out).map_err(|e| e.to_string())?;
        export_npz(&dataset, npz).map_err(|e| e.to_string())?;
        outln!(report, "wrote {}", npz.display());
    }
    if args.export_npz.as_deref() == Some(Path::new("-")) {
        // Standard output carries the archive; the report goes to stderr.
        eprint!("{report}");
        Ok(())
    } else {
        emit(&report)
    }
}
