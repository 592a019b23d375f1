//! `mmntp predict`: run a checkpoint on observation windows given as JSON.

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_nn::infer::PredictionRecord;
use mmntp_nn::{load_checkpoint, Normalisation, Predictor};
use serde::{Deserialize, Serialize};

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// Model checkpoint (`.safetensors`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Input JSON: `{"windows": [[[features] x obs_len], ...], "last_displacements": [[d_lat, d_long], ...]}`.
    #[arg(long)]
    windows: PathBuf,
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
    let config = &checkpoint.config;
    let text = std::fs::read_to_string(&args.windows)
        .map_err(|e| format!("{}: {e}", args.windows.display()))?;
    let input: WindowsFile = serde_json::from_str(&text)
        .map_err(|e| format!("{}: not a windows file: {e}", args.windows.display()))?;
    if input.windows.len() != input.last_displacements.len() {
        return Err(format!(
            "{}: {} windows but {} last displacements",
            args.windows.display(),
            input.windows.len(),
            input.last_displacements.len()
        ));
    }
    let mut flat = Vec::with_capacity(input.windows.len() * config.obs_len * config.features);
    for (i, window) in input.windows.iter().enumerate() {
        if window.len() != config.obs_len {
            return Err(format!(
                "{}: window {i} has {} steps, the model observes {}",
                args.windows.display(),
                window.len(),
                config.obs_len
            ));
        }
        for (s, step) in window.iter().enumerate() {
            if step.len() != config.features {
                return Err(format!(
                    "{}: window {i} step {s} has {} features, the model takes {}",
                    args.windows.display(),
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
    let predictor = Predictor::new(&checkpoint, args.threads);
    let predictions = predictor
        .predict(&flat, &last)
        .map_err(|e| format!("{}: {e}", args.windows.display()))?;
    let out = OutputFile {
        predictions: predictions
            .iter()
            .map(|p| PredictionRecord::new(p, !args.raw))
            .collect(),
    };
    write_json(&args.out, &out)
}

fn normalise(norm: &Normalisation, features: usize, windows: &mut [f32], last: &mut [[f32; 2]]) {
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

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), String> {
    let bytes = serde_json::to_vec(value).map_err(|e| e.to_string())?;
    mmntp_nn::checkpoint::write_atomically(path, &bytes).map_err(|e| e.to_string())
}
