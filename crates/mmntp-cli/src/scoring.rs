//! Scoring predictions of prepared windows: the one path `mmntp evaluate` (checkpoints,
//! baselines and `--predictions` files, `--data` or `--format`) and the Python package's
//! `mmntp.evaluate` both go through. It makes the ground truths (with every vehicle around a
//! window as the collision check's obstacles where the scene is at hand), scores CV and every
//! model on the whole set and on the balanced subset for Table II, Table III on the
//! validation split where one is scored, and writes the notes; and the per-sample rows of
//! `evaluate --per-sample`.

use clap::ValueEnum;
use mmntp_data::scene::{SceneBox, SceneIndex};
use mmntp_data::store::SvTracks;
use mmntp_data::WindowSet;
use mmntp_metrics::{
    balance_test_set, evaluate, sample::mixture_nll_per_step, BalanceRule, BalancedSubset,
    EvalConfig, Evaluation, GroundTruth, Manoeuvre, PlausibilityModes, Position, Prediction,
    Report, VehicleBox, VehicleSize,
};

use crate::glue;

/// How Table II's test set is balanced (`evaluate --balance`, `mmntp.evaluate(balance=)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum BalanceArg {
    /// Every lane-change window plus lane-keep windows until LK steps = LC steps (the
    /// reference's rule).
    #[default]
    Steps,
    /// As many windows of each class (a window's class is its first predicted lane change,
    /// else LK).
    Classes,
}

impl BalanceArg {
    pub fn rule(self) -> BalanceRule {
        match self {
            BalanceArg::Steps => BalanceRule::Steps,
            BalanceArg::Classes => BalanceRule::Classes,
        }
    }
}

/// The modes CollisionRate and OffroadRate count (`evaluate --plausibility-modes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum PlausibilityArg {
    /// The 3 most probable (the reference's choice).
    #[default]
    #[value(name = "top-3")]
    Top3,
    /// All N (the paper's words).
    All,
}

impl PlausibilityArg {
    pub fn modes(self) -> PlausibilityModes {
        match self {
            PlausibilityArg::Top3 => PlausibilityModes::REFERENCE,
            PlausibilityArg::All => PlausibilityModes::All,
        }
    }
}

/// The seed of Table II's balanced subset unless one is given (`evaluate --balance-seed`).
pub const DEFAULT_BALANCE_SEED: u64 = 42;

/// The scoring choices `mmntp evaluate` takes as options; `Default` is its defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScoreOptions {
    pub balance: BalanceArg,
    pub balance_seed: u64,
    pub plausibility_modes: PlausibilityArg,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        Self {
            balance: BalanceArg::default(),
            balance_seed: DEFAULT_BALANCE_SEED,
            plausibility_modes: PlausibilityArg::default(),
        }
    }
}

/// Where the collision check's obstacles come from: every vehicle around a window, from the
/// recordings (`--format`) or from the dataset's `surroundings.bin` (`--data`, a loaded
/// dataset). Without a scene, the eight SVs a window stores.
#[derive(Debug)]
pub enum Scene<'a> {
    Recordings(SceneIndex<'a>),
    Dataset(&'a SvTracks),
}

impl Scene<'_> {
    fn boxes(&self, windows: &WindowSet, w: usize) -> Option<Vec<Vec<SceneBox>>> {
        match self {
            Scene::Recordings(index) => index.boxes(windows, w),
            Scene::Dataset(table) => table.scene_boxes(windows, w),
        }
    }
}

/// Window `w`'s ground truth; with a scene, every vehicle around it is the collision check's
/// obstacles (see `mmntp_data::scene`) instead of the eight SVs a window stores.
pub fn ground_truth(
    windows: &WindowSet,
    w: usize,
    scene: Option<&Scene<'_>>,
) -> Result<GroundTruth, String> {
    let truth = glue::ground_truth(windows, w)?;
    let Some(boxes) = scene.and_then(|s| s.boxes(windows, w)) else {
        return Ok(truth);
    };
    let boxes = boxes
        .into_iter()
        .map(|step| {
            step.into_iter()
                .map(|b| {
                    VehicleBox::new(
                        Position::new(f64::from(b[0]), f64::from(b[1])),
                        VehicleSize::new(f64::from(b[2]), f64::from(b[3])),
                    )
                })
                .collect()
        })
        .collect();
    let size = VehicleSize::new(
        f64::from(windows.tv_length[w]),
        f64::from(windows.tv_width[w]),
    );
    Ok(truth.with_surrounding(size, boxes))
}

/// The ground truths of windows `indices` (see [`ground_truth`]).
pub fn ground_truths(
    windows: &WindowSet,
    indices: &[usize],
    scene: Option<&Scene<'_>>,
) -> Result<Vec<GroundTruth>, String> {
    indices
        .iter()
        .map(|&w| ground_truth(windows, w, scene))
        .collect()
}

/// A scored set of windows: which ones (`indices` into `windows`), their ground truths and
/// the set's name in `results.json` (`test`, `val`, `recordings`).
#[derive(Debug)]
pub struct ScoredSplit<'a> {
    pub windows: &'a WindowSet,
    pub indices: Vec<usize>,
    pub truths: Vec<GroundTruth>,
    pub name: String,
    /// Whether the collision check saw every vehicle (a scene) or the eight SVs.
    pub every_vehicle: bool,
}

impl<'a> ScoredSplit<'a> {
    /// Windows `indices` of `windows`, their ground truths made with `scene`.
    pub fn new(
        windows: &'a WindowSet,
        indices: Vec<usize>,
        scene: Option<&Scene<'_>>,
        name: &str,
    ) -> Result<Self, String> {
        let truths = ground_truths(windows, &indices, scene)?;
        Ok(Self {
            windows,
            indices,
            truths,
            name: name.to_string(),
            every_vehicle: scene.is_some(),
        })
    }

    /// The constant-velocity baseline's predictions of these windows.
    pub fn constant_velocity(&self) -> Vec<Prediction> {
        self.indices
            .iter()
            .map(|&w| glue::constant_velocity(self.windows, w))
            .collect()
    }
}

/// One scored model: its predictions of the scored windows (`test[i]` is window
/// `indices[i]`), of the validation windows for Table III where it has them, and a line for
/// the notes saying what it is.
#[derive(Debug)]
pub struct ModelPredictions {
    pub name: String,
    pub test: Vec<Prediction>,
    pub validation: Option<Vec<Prediction>>,
    pub note: Option<String>,
}

/// What [`score`] scores.
#[derive(Debug)]
pub struct ScoreInput<'a> {
    /// The scored set (Tables I, II, IV, ...).
    pub test: &'a ScoredSplit<'a>,
    /// The validation split for Table III (the paper's ablation is on it), where one is
    /// scored; models without validation predictions have no Table III rows then.
    pub validation: Option<&'a ScoredSplit<'a>>,
    /// CV is scored first by [`score`]; these after it, in order.
    pub models: &'a [ModelPredictions],
    pub options: ScoreOptions,
    /// What the scored set is, for the heading line (`test split of DIR`, ...).
    pub what: String,
    /// Why Table III is on the scored set, when `validation` is `None`.
    pub no_validation_note: Option<String>,
}

/// What [`score`] returns.
#[derive(Debug)]
pub struct Scored {
    /// The tables and `results.json`.
    pub report: Report,
    pub balanced: BalancedSubset,
    /// CV's predictions of the scored set (for `--per-sample`).
    pub cv: Vec<Prediction>,
    /// The text `mmntp evaluate` prints: the heading line, then the tables.
    pub text: String,
}

/// Scores CV and every model of `input`: on the whole set and on the subset balanced by
/// `options.balance` (Table II), Table III on the validation split where given, CollisionRate
/// and OffroadRate over `options.plausibility_modes`: the numbers `mmntp evaluate` prints.
pub fn score(input: &ScoreInput<'_>) -> Result<Scored, String> {
    let test = input.test;
    let config = EvalConfig {
        plausibility_modes: input.options.plausibility_modes.modes(),
        ..EvalConfig::default()
    };
    let balanced = balance_test_set(
        &test.truths,
        input.options.balance.rule(),
        input.options.balance_seed,
    )
    .map_err(|e| e.to_string())?;
    let balanced_truths = balanced.select(&test.truths);
    let one = |name: &str, preds: &[Prediction]| -> Result<(Evaluation, Evaluation), String> {
        if preds.len() != test.truths.len() {
            return Err(format!(
                "{name}: {} predictions for {} windows",
                preds.len(),
                test.truths.len()
            ));
        }
        let all =
            evaluate(name, preds, &test.truths, &config).map_err(|e| format!("{name}: {e}"))?;
        let bal = evaluate(name, &balanced.select(preds), &balanced_truths, &config)
            .map_err(|e| format!("{name}: {e}"))?;
        Ok((all, bal))
    };
    let on_val = |name: &str, preds: &[Prediction]| -> Result<Option<Evaluation>, String> {
        let Some(val) = input.validation else {
            return Ok(None);
        };
        if preds.len() != val.truths.len() {
            return Err(format!(
                "{name}: {} predictions for {} {} windows",
                preds.len(),
                val.truths.len(),
                val.name
            ));
        }
        evaluate(name, preds, &val.truths, &config)
            .map(Some)
            .map_err(|e| format!("{name} on the {} split: {e}", val.name))
    };
    let cv = test.constant_velocity();
    let (cv_all, cv_bal) = one("CV", &cv)?;
    let mut evaluations = vec![cv_all];
    let mut balanced_evals = vec![cv_bal];
    let mut ablation = Vec::new();
    if let Some(val) = input.validation {
        ablation.extend(on_val("CV", &val.constant_velocity())?);
    }
    let mut notes = vec![glue::constant_velocity_note(test.windows, &test.indices)];
    for (k, model) in input.models.iter().enumerate() {
        let name = model.name.as_str();
        if name == "CV" {
            return Err("the name CV is the constant-velocity baseline's".into());
        }
        if input.models[..k].iter().any(|m| m.name == name) {
            return Err(format!("two models are named {name}"));
        }
        let (all, bal) = one(name, &model.test)?;
        evaluations.push(all);
        balanced_evals.push(bal);
        if let Some(preds) = &model.validation {
            ablation.extend(on_val(name, preds)?);
        }
        notes.extend(model.note.clone());
    }
    notes.push(if test.every_vehicle {
        format!(
            "CollisionRate: against every vehicle of the recording present at each predicted \
             step (within {} m along the road of the target's true position; from the \
             recordings with --format, from the dataset's surroundings.bin with --data)",
            mmntp_data::scene::SCENE_RANGE_M
        )
    } else {
        "CollisionRate: against the eight surrounding vehicles chosen at the last observed \
         step"
            .into()
    });
    if input.validation.is_none() {
        notes.extend(input.no_validation_note.clone());
    }
    let mut report = Report::new(evaluations)
        .with_balanced(balanced_evals)
        .with_notes(notes)
        .with_split(&test.name)
        .with_balance_rule(balanced.describe());
    if let Some(val) = input.validation {
        report = report.with_ablation(&val.name, ablation);
    }
    let text = format!(
        "{}: {} windows ({} in the subset for Table II, {})\n\n{}",
        input.what,
        test.indices.len(),
        balanced.indices.len(),
        balanced.describe(),
        report.render_text()
    );
    Ok(Scored {
        report,
        balanced,
        cv,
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
