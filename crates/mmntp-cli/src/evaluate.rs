//! `mmntp evaluate`: score checkpoints and the constant-velocity baseline on the test split of
//! a prepared dataset, or on every window of recordings (`[--format F] INPUT...`).

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_data::{Dataset, Split, WindowConfig, WindowSet};
use mmntp_metrics::{LinearBaseline, Prediction};
use mmntp_nn::{load_checkpoint, Checkpoint};

use mmntp_cli::glue;
use mmntp_cli::predictions::PredictionArrays;
use mmntp_cli::scoring::{
    self, BalanceArg, ModelPredictions, PlausibilityArg, Scene, ScoreInput, ScoreOptions,
    ScoredSplit,
};

use crate::input::{check_location, read_inputs, resolve_format, InputFormat, ReadOptions};
use crate::output::write_atomic;
use crate::train::run_name;

#[derive(Args, Debug)]
#[command(after_help = "\
Prints Table I (minRMSE-K, both conventions), Table II (maxACC-K on a test set balanced by \
manoeuvre, --balance), Table III (ablation over N: minRMSE-K and meanNLL; on the validation \
split with --data, as the paper), Table IV (minRMSE-1..3, div_2, \
div_3, CollisionRate, OffroadRate), the per-manoeuvre breakdown, minADE/minFDE and the Coverage \
table (calibration of the most probable mode). CV (from the recorded velocity where the format \
has one) and, with --baseline, Linear are scored beside the checkpoints. With --out: tables.txt, \
tables.md and results.json (every row with \"split\": test, val or recordings). Model names come from the run.json beside each checkpoint \
(`mmntp train --name`), else from its configuration (MMnTP-N6, MMnTP-MTP-N3, ...).

What is scored: --data DIR scores the dataset's test split, and its validation split for Table \
III; [--format F] INPUT... scores every window of those recordings (every track with 8 s, no split, no balancing), read as `mmntp \
prepare` reads them (the format told from the files unless --format gives it). Either way each model's inputs are the windows' raw features normalised \
with the statistics stored in its checkpoint (those of its own training split), never the \
dataset's, so a model is scored on data from other recordings as it would predict them.

Other models: --predictions FILE... scores prediction files (JSON or NumPy .npz: \
probabilities n x M, means n x M x 25 x 2 [lat, long] metres from the last observed position, \
optional covariances n x M x 25 x 2 x 2, manoeuvres n x M x 25 and windows n; \
docs/PREDICTIONS.md) by the same code, on the same windows, beside the checkpoints. \
--per-sample FILE.csv writes one row per model and scored window (ADE, FDE, NLL).")]
pub struct EvaluateArgs {
    /// Prepared dataset directory; its test split is scored.
    #[arg(long, required_unless_present = "inputs", conflicts_with_all = ["format", "inputs"])]
    data: Option<PathBuf>,
    /// Format of INPUT (default: told from the files).
    #[arg(long, value_enum, requires = "inputs")]
    format: Option<InputFormat>,
    /// Recordings to score every window of, instead of a dataset's test split: a highD/exiD
    /// directory or `XX_tracks.csv`, NGSIM files, CommonRoad XML files or directories of them.
    inputs: Vec<PathBuf>,
    /// NGSIM location to read from a portal CSV holding several (NGSIM inputs only).
    #[arg(long, requires = "inputs")]
    location: Option<String>,
    /// With INPUT: mend isolated motion glitches (and, for highD, rows with missing values,
    /// unsorted or repeated rows, short gaps) instead of refusing the recording; what was
    /// repaired goes to stderr.
    #[arg(long, requires = "inputs")]
    repair: bool,
    /// Name of the scored set: heads the tables and is written as `"set"` in every row of
    /// results.json.
    #[arg(long)]
    set: Option<String>,
    /// One or more checkpoints (`.safetensors`).
    #[arg(long, num_args = 1.., required_unless_present_any = ["baseline", "predictions"])]
    checkpoint: Vec<PathBuf>,
    /// Prediction files of other models (JSON or `.npz`, docs/PREDICTIONS.md), each scored
    /// as the model named by its `model` key or its file stem: row `i` predicts window
    /// `windows[i]` of the scored set (the test split, or every window of the recordings).
    #[arg(long, num_args = 1..)]
    predictions: Vec<PathBuf>,
    /// Write one CSV row per model and scored window (ADE, FDE, NLL, ...) here.
    #[arg(long, value_name = "FILE.csv")]
    per_sample: Option<PathBuf>,
    /// Linear-baseline files (`linear.json`, written by `mmntp train` into its run
    /// directory) scored as the model `Linear`.
    #[arg(long, num_args = 1..)]
    baseline: Vec<PathBuf>,
    /// Directory for tables.txt, tables.md and results.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write results.json here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Score at most this many windows (evenly spaced) of the test split, and as many of
    /// the validation split for Table III.
    #[arg(long)]
    max_samples: Option<usize>,
    /// Seed of the manoeuvre-balanced subset for maxACC.
    #[arg(long, default_value_t = scoring::DEFAULT_BALANCE_SEED)]
    balance_seed: u64,
    /// How Table II's test set is balanced: `steps` (every lane-change window plus lane-keep
    /// windows until LK steps = LC steps, the reference's rule, the one that balances
    /// training) or `classes` (as many windows of each class, a window's class being its
    /// first predicted lane change, else LK).
    #[arg(long, value_enum, default_value_t)]
    balance: BalanceArg,
    /// The modes CollisionRate and OffroadRate count: the 3 most probable (the reference's
    /// choice) or all N (the paper's words).
    #[arg(long, value_enum, default_value_t)]
    plausibility_modes: PlausibilityArg,
    /// Threads for inference.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// Predictions of a checkpoint on windows `indices` ([`glue::Forecaster::predict_windows`]:
/// the raw inputs normalised with the checkpoint's own statistics, its prior added).
pub fn predict_windows(
    checkpoint: &Checkpoint,
    windows: &WindowSet,
    indices: &[usize],
    threads: usize,
) -> Result<Vec<mmntp_nn::Prediction>, String> {
    let forecaster = glue::Forecaster::new(checkpoint, threads)?;
    // Chunks of the forecaster's own batch, so the bar moves as the batches finish.
    let bar = crate::log::bar(
        indices.len() as u64,
        "{bar:30} {pos}/{len} windows predicted  ETA {eta}",
    )?;
    let mut predictions = Vec::with_capacity(indices.len());
    for chunk in indices.chunks(glue::PREDICT_BATCH) {
        predictions.extend(forecaster.predict_windows(windows, chunk)?);
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    Ok(predictions)
}

/// Loads a checkpoint and checks that it can consume `windows` (their inputs are normalised
/// with its own statistics, see [`predict_windows`]).
pub fn load_for(path: &Path, windows: &WindowSet) -> Result<Checkpoint, String> {
    let ckpt = load_checkpoint(path).map_err(|e| e.to_string())?;
    glue::check_layout(&ckpt.config, windows).map_err(|e| format!("{}: {e}", path.display()))?;
    glue::checkpoint_statistics(&ckpt.normalisation)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(ckpt)
}

/// What is scored: the windows, their split's name in results.json, a line saying what they
/// are, and the validation split for Table III where there is one.
struct Scored {
    windows: WindowSet,
    split: &'static str,
    what: String,
    validation: Option<WindowSet>,
    /// The recordings the windows were cut from, where they are at hand (`--format`): the
    /// collision check then sees every vehicle, not only the eight SVs.
    recordings: Option<Vec<mmntp_data::Recording>>,
    /// The dataset's every-vehicle table (`--data`): the same obstacles as `recordings`.
    surroundings: Option<mmntp_data::store::SvTracks>,
}

/// The windows to score.
fn scored_windows(args: &EvaluateArgs) -> Result<Scored, String> {
    match (&args.data, args.inputs.is_empty()) {
        (Some(dir), true) => {
            let dataset =
                Dataset::load_splits(dir, &[Split::Test, Split::Val]).map_err(|e| e.to_string())?;
            if dataset.test.is_empty() {
                return Err(format!(
                    "{}: the test split holds no windows",
                    dir.display()
                ));
            }
            let validation = (!dataset.val.is_empty()).then_some(dataset.val);
            Ok(Scored {
                windows: dataset.test,
                split: "test",
                what: format!("test split of {}", dir.display()),
                validation,
                recordings: None,
                surroundings: Some(dataset.surroundings),
            })
        }
        (None, false) => {
            let format = resolve_format(args.format, &args.inputs)?;
            check_location(format, args.location.as_deref())?;
            let options = ReadOptions {
                location: args.location.clone(),
                repair: args.repair,
            };
            let recordings = read_inputs(format, &args.inputs, &options)?;
            eprint!("{}", crate::input::repair_report(&recordings));
            let recordings: Vec<mmntp_data::Recording> =
                recordings.into_iter().map(|r| r.recording).collect();
            let windows = mmntp_data::dataset::windows_of(&recordings, &WindowConfig::default())
                .map_err(|e| e.to_string())?;
            let inputs: Vec<String> = args
                .inputs
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            if windows.is_empty() {
                return Err(format!(
                    "{}: no track is long enough for one window (3 s observed, 5 s predicted, \
                     1 s more for the labels)",
                    inputs.join(", ")
                ));
            }
            let shown = if inputs.len() > 3 {
                format!("{}, ... ({} inputs)", inputs[..2].join(", "), inputs.len())
            } else {
                inputs.join(", ")
            };
            Ok(Scored {
                windows,
                split: "recordings",
                what: format!("every window of {} recordings ({shown})", recordings.len()),
                validation: None,
                recordings: Some(recordings),
                surroundings: None,
            })
        }
        _ => Err("give either --data DIR or recordings INPUT... [--format F]".into()),
    }
}

/// Loads linear-baseline files and checks they fit `windows`; names them `Linear`,
/// `Linear#2`, ...
pub fn load_baselines(
    paths: &[PathBuf],
    windows: &WindowSet,
) -> Result<Vec<(String, LinearBaseline, PathBuf)>, String> {
    paths
        .iter()
        .enumerate()
        .map(|(i, path)| {
            let baseline = LinearBaseline::load(path).map_err(|e| e.to_string())?;
            baseline
                .check_layout(windows.observed, mmntp_data::FEATURES, windows.predicted)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            let name = match i {
                0 => "Linear".to_string(),
                _ => format!("Linear#{}", i + 1),
            };
            Ok((name, baseline, path.clone()))
        })
        .collect()
}

/// Reads the prediction files and picks each one's predictions of the scored windows
/// `indices`; names them by their `model` key or file stem, made distinct from the other
/// models' names.
fn external_predictions(
    paths: &[PathBuf],
    windows: &WindowSet,
    indices: &[usize],
    models: &[(String, Checkpoint)],
) -> Result<Vec<(String, Vec<Prediction>)>, String> {
    let mut out: Vec<(String, Vec<Prediction>)> = Vec::new();
    for path in paths {
        let what = path.display().to_string();
        let arrays = PredictionArrays::read(path)?;
        if arrays.steps != windows.predicted {
            return Err(format!(
                "{what}: {} predicted steps, the scored windows have {}",
                arrays.steps, windows.predicted
            ));
        }
        let preds = arrays.for_windows(indices, windows.len(), &what)?;
        let base = arrays.model.clone().unwrap_or_else(|| "Predictions".into());
        let mut name = base.clone();
        let mut k = 2;
        while name == "CV"
            || name.starts_with("Linear")
            || models.iter().any(|(n, _)| *n == name)
            || out.iter().any(|(n, _)| *n == name)
        {
            name = format!("{base}#{k}");
            k += 1;
        }
        out.push((name, preds));
    }
    Ok(out)
}

/// One line saying what a linear baseline is, for the tables.
pub fn linear_note(name: &str, b: &LinearBaseline) -> String {
    format!(
        "{name} = ridge regression from the {} x {} raw inputs and the history ({}) to the \
         future positions, lambda {:e} chosen on {} validation windows, fitted on {} training \
         windows; its Gaussian is the per-step residual spread on the validation split",
        b.layout.observed,
        b.layout.features,
        b.layout.history.name(),
        b.lambda,
        b.n_val,
        b.n_train
    )
}

/// results.json with `"set": name` in every row.
fn label_rows(json: &str, set: &str) -> Result<String, String> {
    let mut value: serde_json::Value = serde_json::from_str(json).map_err(|e| e.to_string())?;
    if let Some(rows) = value.get_mut("rows").and_then(|r| r.as_array_mut()) {
        for row in rows {
            if let Some(object) = row.as_object_mut() {
                object.insert("set".into(), serde_json::Value::String(set.into()));
            }
        }
    }
    serde_json::to_string_pretty(&value).map_err(|e| e.to_string())
}

pub fn run(args: &EvaluateArgs) -> Result<(), String> {
    let scored = scored_windows(args)?;
    let test = &scored.windows;
    // Load every checkpoint before the slow part so a bad path fails at once.
    let mut models = Vec::new();
    for path in &args.checkpoint {
        let ckpt = load_for(path, test)?;
        let base = run_name(path).unwrap_or_else(|| glue::model_name(&ckpt.config));
        let mut name = base.clone();
        let mut k = 2;
        // Tables key rows by model name, so two checkpoints of the same configuration
        // (best and last, two seeds) get distinct names.
        while name == "CV"
            || name == "Linear"
            || models
                .iter()
                .any(|(n, _): &(String, Checkpoint)| *n == name)
        {
            name = format!("{base}#{k}");
            k += 1;
        }
        models.push((name, ckpt));
    }
    let baselines = load_baselines(&args.baseline, test)?;
    let indices = glue::subset(test.len(), args.max_samples);
    let scene = match (&scored.recordings, &scored.surroundings) {
        (Some(recordings), _) => Some(Scene::Recordings(
            mmntp_data::scene::SceneIndex::new(recordings, &WindowConfig::default())
                .map_err(|e| e.to_string())?,
        )),
        (None, Some(table)) => Some(Scene::Dataset(table)),
        (None, None) => None,
    };
    let external = external_predictions(&args.predictions, test, &indices, &models)?;
    let test_split = ScoredSplit::new(test, indices, scene.as_ref(), scored.split)?;
    // Table III on the validation split (the paper's "validation set of highD"), where the
    // dataset has one: every model again on its windows (prediction files predict the
    // scored set only).
    let validation = match &scored.validation {
        Some(val) => Some(ScoredSplit::new(
            val,
            glue::subset(val.len(), args.max_samples),
            None,
            "val",
        )?),
        None => None,
    };
    let mut scored_models = Vec::new();
    for (name, baseline, path) in &baselines {
        let linear = |split: &ScoredSplit<'_>| {
            split
                .indices
                .iter()
                .map(|&w| glue::linear_prediction(baseline, split.windows, w))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| format!("{}: {e}", path.display()))
        };
        scored_models.push(ModelPredictions {
            name: name.clone(),
            test: linear(&test_split)?,
            validation: validation.as_ref().map(linear).transpose()?,
            note: Some(linear_note(name, baseline)),
        });
    }
    for (name, ckpt) in &models {
        let predict = |split: &ScoredSplit<'_>| -> Result<Vec<Prediction>, String> {
            predict_windows(ckpt, split.windows, &split.indices, args.threads)?
                .iter()
                .map(|p| glue::metrics_prediction(p, &ckpt.normalisation))
                .collect()
        };
        let started = std::time::Instant::now();
        let preds = predict(&test_split)?;
        crate::log::note!(
            "{name}: {} test windows predicted in {:.1} s",
            test_split.indices.len(),
            started.elapsed().as_secs_f64()
        );
        scored_models.push(ModelPredictions {
            name: name.clone(),
            test: preds,
            validation: validation.as_ref().map(predict).transpose()?,
            note: None,
        });
    }
    for (name, preds) in external {
        scored_models.push(ModelPredictions {
            name,
            test: preds,
            validation: None,
            note: None,
        });
    }
    let what = match &args.set {
        Some(set) => format!("set {set}: {}", scored.what),
        None => scored.what.clone(),
    };
    let no_validation_note = match &args.data {
        Some(_) => {
            "Table III is on the test split: the dataset's validation split holds no windows"
        }
        None => {
            "Table III is on the scored recordings (they have no split; the paper's ablation \
             is on a validation split)"
        }
    };
    let result = scoring::score(&ScoreInput {
        test: &test_split,
        validation: validation.as_ref(),
        models: &scored_models,
        options: ScoreOptions {
            balance: args.balance,
            balance_seed: args.balance_seed,
            plausibility_modes: args.plausibility_modes,
        },
        what,
        no_validation_note: Some(no_validation_note.into()),
    })?;
    if let Some(path) = &args.per_sample {
        let mut per_sample: Vec<(&str, &[Prediction])> = vec![("CV", result.cv.as_slice())];
        per_sample.extend(
            scored_models
                .iter()
                .map(|m| (m.name.as_str(), m.test.as_slice())),
        );
        let csv =
            scoring::per_sample_csv(test, &test_split.indices, &test_split.truths, &per_sample);
        write_atomic(path, csv.as_bytes())?;
    }
    let (report, text) = (&result.report, &result.text);
    if args.json.as_deref() == Some(Path::new("-")) {
        // Standard output carries the JSON; the tables go to stderr.
        eprint!("{text}");
    } else {
        crate::output::emit(text)?;
    }
    let mut json = report.results().to_json().map_err(|e| e.to_string())?;
    if let Some(set) = &args.set {
        json = label_rows(&json, set)?;
    }
    if let Some(dir) = &args.out {
        mmntp_io::create_dir(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        write_atomic(&dir.join("tables.txt"), text.as_bytes())?;
        write_atomic(&dir.join("tables.md"), report.render_markdown().as_bytes())?;
        write_atomic(&dir.join("results.json"), json.as_bytes())?;
        crate::log::note!(
            "wrote {}, tables.md and results.json",
            dir.join("tables.txt").display()
        );
    }
    if let Some(path) = &args.json {
        write_atomic(path, json.as_bytes())?;
    }
    Ok(())
}

impl EvaluateArgs {
    /// What the command reads: the dataset or the recordings, the checkpoints and baselines.
    pub fn inputs(&self) -> Vec<PathBuf> {
        self.data
            .iter()
            .chain(&self.inputs)
            .chain(&self.checkpoint)
            .chain(&self.baseline)
            .chain(&self.predictions)
            .cloned()
            .collect()
    }
}
