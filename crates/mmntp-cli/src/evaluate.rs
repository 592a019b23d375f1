//! `mmntp evaluate`: score checkpoints and the constant-velocity baseline on the test split.

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_data::{Dataset, WindowSet};
use mmntp_metrics::{
    balance_by_manoeuvre, evaluate, EvalConfig, Evaluation, GroundTruth, Prediction, Report,
};
use mmntp_nn::{load_checkpoint, Checkpoint, Predictor};

use mmntp_cli::glue;

use crate::train::{run_name, write_atomic};

#[derive(Args, Debug)]
#[command(after_help = "\
Prints Table I (minRMSE-K, both conventions), Table II (maxACC-K on a test set balanced by \
manoeuvre), Table III (ablation over N: minRMSE-K and meanNLL), Table IV (minRMSE-1..3, div_2, \
div_3, CollisionRate, OffroadRate) and the per-manoeuvre breakdown. With --out: tables.txt, \
tables.md and results.json. Model names come from the run.json beside each checkpoint \
(`mmntp train --name`), else from its configuration (MMnTP-N6, MMnTP-MTP-N3, ...).")]
pub struct EvaluateArgs {
    /// Prepared dataset directory; its test split is scored.
    #[arg(long)]
    data: PathBuf,
    /// One or more checkpoints (`.safetensors`).
    #[arg(long, num_args = 1.., required = true)]
    checkpoint: Vec<PathBuf>,
    /// Directory for tables.txt, tables.md and results.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write results.json here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Score at most this many test windows (evenly spaced).
    #[arg(long)]
    max_samples: Option<usize>,
    /// Seed of the manoeuvre-balanced subset for maxACC.
    #[arg(long, default_value_t = 42)]
    balance_seed: u64,
    /// Threads for inference.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// Predictions of a checkpoint on windows `indices`, in batches.
pub fn predict_windows(
    checkpoint: &Checkpoint,
    windows: &WindowSet,
    stats: &mmntp_data::Statistics,
    indices: &[usize],
    threads: usize,
) -> Result<Vec<mmntp_nn::Prediction>, String> {
    let predictor = Predictor::new(checkpoint, threads.max(1));
    let mut out = Vec::with_capacity(indices.len());
    for chunk in indices.chunks(512) {
        let (flat, last) = glue::model_inputs(windows, stats, chunk);
        out.extend(predictor.predict(&flat, &last).map_err(|e| e.to_string())?);
    }
    Ok(out)
}

/// Loads a checkpoint and checks it fits the dataset and was trained on its statistics.
pub fn load_for(path: &Path, dataset: &Dataset) -> Result<Checkpoint, String> {
    let ckpt = load_checkpoint(path).map_err(|e| e.to_string())?;
    glue::check_layout(&ckpt.config, &dataset.test)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(ckpt)
}

pub fn run(args: &EvaluateArgs) -> Result<(), String> {
    let dataset = Dataset::load(&args.data).map_err(|e| e.to_string())?;
    let test = &dataset.test;
    if test.is_empty() {
        return Err(format!(
            "{}: the test split holds no windows",
            args.data.display()
        ));
    }
    // Load every checkpoint before the slow part so a bad path fails at once.
    let mut models = Vec::new();
    for path in &args.checkpoint {
        let ckpt = load_for(path, &dataset)?;
        let base = run_name(path).unwrap_or_else(|| glue::model_name(&ckpt.config));
        let mut name = base.clone();
        let mut k = 2;
        // Tables key rows by model name, so two checkpoints of the same configuration
        // (best and last, two seeds) get distinct names.
        while name == "CV"
            || models
                .iter()
                .any(|(n, _): &(String, Checkpoint)| *n == name)
        {
            name = format!("{base}#{k}");
            k += 1;
        }
        models.push((name, ckpt));
    }
    let indices = glue::subset(test.len(), args.max_samples);
    let truths: Vec<GroundTruth> = indices
        .iter()
        .map(|&w| glue::ground_truth(test, w))
        .collect::<Result<_, _>>()?;
    let config = EvalConfig::default();
    let balanced = balance_by_manoeuvre(&truths, args.balance_seed).map_err(|e| e.to_string())?;
    let balanced_truths = balanced.select(&truths);
    let cv: Vec<Prediction> = indices
        .iter()
        .map(|&w| glue::constant_velocity(test, w))
        .collect();
    let score = |name: &str, preds: &[Prediction]| -> Result<(Evaluation, Evaluation), String> {
        let all = evaluate(name, preds, &truths, &config).map_err(|e| format!("{name}: {e}"))?;
        let bal = evaluate(name, &balanced.select(preds), &balanced_truths, &config)
            .map_err(|e| format!("{name}: {e}"))?;
        Ok((all, bal))
    };
    let (cv_all, cv_bal) = score("CV", &cv)?;
    let mut evaluations = vec![cv_all];
    let mut balanced_evals = vec![cv_bal];
    for (name, ckpt) in &models {
        let started = std::time::Instant::now();
        let preds = predict_windows(ckpt, test, &dataset.statistics, &indices, args.threads)?;
        let preds = preds
            .iter()
            .map(|p| glue::metrics_prediction(p, &ckpt.normalisation))
            .collect::<Result<Vec<_>, _>>()?;
        eprintln!(
            "{name}: {} test windows predicted in {:.1} s",
            indices.len(),
            started.elapsed().as_secs_f64()
        );
        let (all, bal) = score(name, &preds)?;
        evaluations.push(all);
        balanced_evals.push(bal);
    }
    let report = Report::new(evaluations).with_balanced(balanced_evals);
    let text = format!(
        "test split of {}: {} windows ({} in the manoeuvre-balanced subset: {} per class)\n\n{}",
        args.data.display(),
        indices.len(),
        balanced.indices.len(),
        balanced.per_class,
        report.render_text()
    );
    crate::output::emit(&text)?;
    let json = report.results().to_json().map_err(|e| e.to_string())?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        write_atomic(&dir.join("tables.txt"), text.as_bytes())?;
        write_atomic(&dir.join("tables.md"), report.render_markdown().as_bytes())?;
        write_atomic(&dir.join("results.json"), json.as_bytes())?;
        eprintln!(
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
    /// What the command reads: the dataset and the checkpoints.
    pub fn inputs(&self) -> Vec<PathBuf> {
        std::iter::once(self.data.as_path())
            .chain(self.checkpoint.iter().map(PathBuf::as_path))
            .map(Path::to_path_buf)
            .collect()
    }
}
