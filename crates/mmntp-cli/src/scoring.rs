//! Scoring named predictions of a window set the way `mmntp evaluate` does (CV first, the
//! whole set and the seeded manoeuvre-balanced subset), for the Python package's
//! `mmntp.evaluate`, and the per-sample rows of `evaluate --per-sample`.

use mmntp_data::WindowSet;
use mmntp_metrics::{
    balance_by_manoeuvre, evaluate, sample::mixture_nll_per_step, BalancedSubset, EvalConfig,
    Evaluation, GroundTruth, Manoeuvre, Prediction, Report,
};

use crate::glue;

/// What [`score`] returns: the report (tables, `results.json`) and the balanced subset.
#[derive(Debug)]
pub struct Scored {
    pub report: Report,
    pub balanced: BalancedSubset,
    /// The tables as `mmntp evaluate` prints them, after its heading line.
    pub text: String,
}

/// The ground truths of windows `indices`.
pub fn ground_truths(windows: &WindowSet, indices: &[usize]) -> Result<Vec<GroundTruth>, String> {
    indices
        .iter()
        .map(|&w| glue::ground_truth(windows, w))
        .collect()
}

/// Scores CV and every `(name, predictions)` of windows `indices` (`predictions[i]` is
/// window `indices[i]`), on the whole set and on the manoeuvre-balanced subset drawn with
/// `balance_seed`, with `EvalConfig::default()`: the numbers `mmntp evaluate` prints.
pub fn score(
    windows: &WindowSet,
    indices: &[usize],
    models: &[(String, Vec<Prediction>)],
    balance_seed: u64,
) -> Result<Scored, String> {
    let truths = ground_truths(windows, indices)?;
    let config = EvalConfig::default();
    let balanced = balance_by_manoeuvre(&truths, balance_seed).map_err(|e| e.to_string())?;
    let balanced_truths = balanced.select(&truths);
    let one = |name: &str, preds: &[Prediction]| -> Result<(Evaluation, Evaluation), String> {
        if preds.len() != truths.len() {
            return Err(format!(
                "{name}: {} predictions for {} windows",
                preds.len(),
                truths.len()
            ));
        }
        let all = evaluate(name, preds, &truths, &config).map_err(|e| format!("{name}: {e}"))?;
        let bal = evaluate(name, &balanced.select(preds), &balanced_truths, &config)
            .map_err(|e| format!("{name}: {e}"))?;
        Ok((all, bal))
    };
    let cv: Vec<Prediction> = indices
        .iter()
        .map(|&w| glue::constant_velocity(windows, w))
        .collect();
    let (cv_all, cv_bal) = one("CV", &cv)?;
    let mut evaluations = vec![cv_all];
    let mut balanced_evals = vec![cv_bal];
    for (name, preds) in models {
        if name == "CV" {
            return Err("the name CV is the constant-velocity baseline's".into());
        }
        let (all, bal) = one(name, preds)?;
        evaluations.push(all);
        balanced_evals.push(bal);
    }
    let report = Report::new(evaluations)
        .with_balanced(balanced_evals)
        .with_notes(vec![glue::constant_velocity_note(windows, indices)]);
    let text = report.render_text();
    Ok(Scored {
        report,
        balanced,
        text,
    })
}

/// The header of [`per_sample_csv`].
pub const PER_SAMPLE_HEADER: &str = "model,window,recording,track_id,frame,manoeuvre,modes,\
top_probability,top_ade_m,top_fde_m,min_ade_m,min_fde_m,nll";

/// One row per model and scored window: the window (index in the scored set, recording
/// index, track, last observed frame), its true manoeuvre class, the most probable mode's
/// probability, ADE and FDE (metres), the minimum over all modes of ADE and of FDE, and the
/// mixture's negative log-likelihood per step averaged over the steps (empty without
/// covariances).
pub fn per_sample_csv(
    windows: &WindowSet,
    indices: &[usize],
    truths: &[GroundTruth],
    models: &[(&str, &[Prediction])],
) -> String {
    let mut out = String::from(PER_SAMPLE_HEADER);
    out.push('\n');
    for (name, preds) in models {
        for ((&w, truth), p) in indices.iter().zip(truths).zip(preds.iter()) {
            let errors: Vec<(f64, f64)> = p
                .modes
                .iter()
                .map(|m| {
                    let d: Vec<f64> = m
                        .positions
                        .iter()
                        .zip(&truth.positions)
                        .map(|(a, b)| a.distance(*b))
                        .collect();
                    let ade = d.iter().sum::<f64>() / d.len().max(1) as f64;
                    (ade, d.last().copied().unwrap_or(f64::NAN))
                })
                .collect();
            let top = p.modes_by_probability()[0];
            let min_ade = errors.iter().map(|e| e.0).fold(f64::INFINITY, f64::min);
            let min_fde = errors.iter().map(|e| e.1).fold(f64::INFINITY, f64::min);
            let nll = mixture_nll_per_step(p, truth)
                .map(|v| format!("{}", v.iter().sum::<f64>() / v.len().max(1) as f64))
                .unwrap_or_default();
            let class = truth.manoeuvre_class().map_or("", Manoeuvre::short_name);
            out.push_str(&format!(
                "{},{w},{},{},{},{class},{},{},{},{},{min_ade},{min_fde},{nll}\n",
                csv_field(name),
                windows.recording[w],
                windows.track_id[w],
                windows.last_observed_frame[w],
                p.modes.len(),
                p.modes[top].probability,
                errors[top].0,
                errors[top].1,
            ));
        }
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
