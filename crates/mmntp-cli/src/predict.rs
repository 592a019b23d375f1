//! `mmntp predict`: run a checkpoint on a recording at one frame, or on observation windows
//! given as JSON.

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_nn::infer::PredictionRecord;
use mmntp_nn::{load_checkpoint, Normalisation, Predictor};
use serde::{Deserialize, Serialize};

#[derive(Args, Debug)]
#[command(after_help = "\
Recording mode (--format FORMAT INPUT): every vehicle with 3 s of history at --frame (default: \
the frame between 25 % and 75 % of the recording at which the most vehicles qualify, nearest \
the middle on ties) is predicted. The JSON holds, per vehicle, its modes sorted by \
probability with manoeuvre vectors, per-step manoeuvres, positions and position covariances \
(steps treated as independent) both in the target's road frame (lat, long relative to its \
last observed centre) and in the recording's own image coordinates (box centre x, y in \
metres, as in the input files).

Windows mode (--windows IN.json): the features and last displacements are given directly; \
--raw means they are already normalised (outputs stay normalised too).")]
pub struct PredictArgs {
    /// Model checkpoint (`.safetensors`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Recording format of INPUT.
    #[arg(long, value_enum, requires = "input", conflicts_with = "windows")]
    format: Option<crate::recordings::Format>,
    /// Recording: a highD/exiD directory or `XX_tracks.csv`, an NGSIM file, a CommonRoad XML.
    input: Option<PathBuf>,
    /// Recording id in a highD/exiD directory (default: the first), or NGSIM period (1-based).
    #[arg(long)]
    recording: Option<String>,
    /// Frame to predict from (recording's own numbering).
    #[arg(long)]
    frame: Option<i64>,
    /// Only this vehicle (track id).
    #[arg(long)]
    vehicle: Option<u32>,
    /// Input JSON: `{"windows": [[[features] x obs_len], ...], "last_displacements": [[d_lat, d_long], ...]}`.
    #[arg(long, required_unless_present = "format")]
    windows: Option<PathBuf>,
    /// Inputs are already normalised model inputs and outputs stay normalised; without it,
    /// inputs are in physical units and normalised with the checkpoint's statistics.
    #[arg(long)]
    raw: bool,
    /// Output JSON file.
    #[arg(long)]
    out: PathBuf,
    /// Threads for the matrix products.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

#[derive(Deserialize)]
struct WindowsFile {
    windows: Vec<Vec<Vec<f32>>>,
    last_displacements: Vec<[f32; 2]>,
}

#[derive(Serialize)]
struct OutputFile {
    predictions: Vec<PredictionRecord>,
}

pub fn run(args: &PredictArgs) -> Result<(), String> {
    let checkpoint = load_checkpoint(&args.checkpoint).map_err(|e| e.to_string())?;
    match (&args.format, &args.input, &args.windows) {
        (Some(format), Some(input), None) => {
            crate::recordings::predict_recording(args, &checkpoint, *format, input)
        }
        (None, None, Some(windows)) => predict_windows_file(args, &checkpoint, windows),
        _ => Err("give either --format FORMAT INPUT or --windows FILE".into()),
    }
}

/// Options the recording mode reads.
impl PredictArgs {
    pub fn recording(&self) -> Option<&str> {
        self.recording.as_deref()
    }
    pub fn frame(&self) -> Option<i64> {
        self.frame
    }
    pub fn vehicle(&self) -> Option<u32> {
        self.vehicle
    }
    pub fn out(&self) -> &Path {
        &self.out
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn checkpoint_path(&self) -> &Path {
        &self.checkpoint
    }
}

fn predict_windows_file(
    args: &PredictArgs,
    checkpoint: &mmntp_nn::Checkpoint,
    windows: &Path,
) -> Result<(), String> {
    let config = &checkpoint.config;
    let text =
        std::fs::read_to_string(windows).map_err(|e| format!("{}: {e}", windows.display()))?;
    let input: WindowsFile = serde_json::from_str(&text)
        .map_err(|e| format!("{}: not a windows file: {e}", windows.display()))?;
    if input.windows.len() != input.last_displacements.len() {
        return Err(format!(
            "{}: {} windows but {} last displacements",
            windows.display(),
            input.windows.len(),
            input.last_displacements.len()
        ));
    }
    let mut flat = Vec::with_capacity(input.windows.len() * config.obs_len * config.features);
    for (i, window) in input.windows.iter().enumerate() {
        if window.len() != config.obs_len {
            return Err(format!(
                "{}: window {i} has {} steps, the model observes {}",
                windows.display(),
                window.len(),
                config.obs_len
            ));
        }
        for (s, step) in window.iter().enumerate() {
            if step.len() != config.features {
                return Err(format!(
                    "{}: window {i} step {s} has {} features, the model takes {}",
                    windows.display(),
                    step.len(),
                    config.features
                ));
            }
            flat.extend_from_slice(step);
        }
    }
    let mut last = input.last_displacements.clone();
    if !args.raw {
        normalise(
            &checkpoint.normalisation,
            config.features,
            &mut flat,
            &mut last,
        );
    }
    let predictor = Predictor::new(checkpoint, args.threads);
    let predictions = predictor
        .predict(&flat, &last)
        .map_err(|e| format!("{}: {e}", windows.display()))?;
    let out = OutputFile {
        predictions: predictions
            .iter()
            .map(|p| PredictionRecord::new(p, !args.raw))
            .collect(),
    };
    write_json(&args.out, &out)
}

pub fn normalise(
    norm: &Normalisation,
    features: usize,
    windows: &mut [f32],
    last: &mut [[f32; 2]],
) {
    for (i, v) in windows.iter_mut().enumerate() {
        let f = i % features;
        let range = norm.input_max[f] - norm.input_min[f];
        *v = if range > 0.0 {
            (*v - norm.input_min[f]) / range
        } else {
            0.0
        };
    }
    for l in last {
        for (c, v) in l.iter_mut().enumerate() {
            let range = norm.target_range(c);
            *v = if range > 0.0 {
                (*v - norm.target_min[c]) / range
            } else {
                0.0
            };
        }
    }
}

pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), String> {
    let bytes = serde_json::to_vec(value).map_err(|e| e.to_string())?;
    mmntp_nn::checkpoint::write_atomically(path, &bytes).map_err(|e| e.to_string())
}
