//! `mmntp train --config`: the TOML file's `[model]` and `[training]` sections, their
//! checks, and the settings a run starts from (preset, then file, then flags), which
//! `--print-config` prints back as the effective configuration.

use std::path::Path;

use mmntp_nn::optim::Decay;
use mmntp_nn::{
    Anchor, ChangeTimeDecoding, Distances, ModelConfig, MtpWinner, Prior, TimeLoss, TrainConfig,
    TrajNll, TrajReduction, Variant,
};
use serde::{Deserialize, Serialize};

use super::{Loss, Preset, TrainArgs};

/// `[model]` of the config file; every key optional.
#[derive(Serialize, Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    d_model: Option<usize>,
    heads: Option<usize>,
    ff: Option<usize>,
    layers: Option<usize>,
    modes: Option<usize>,
    man_hidden: Option<usize>,
    dropout: Option<f64>,
    variant: Option<String>,
    traj_nll: Option<String>,
    cv_residual: Option<bool>,
    anchor: Option<String>,
    distances: Option<String>,
    prior: Option<String>,
    time_loss: Option<String>,
    traj_reduction: Option<String>,
    mtp_winner: Option<String>,
    change_time_decoding: Option<String>,
}

/// `[training]` of the config file.
#[derive(Serialize, Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
pub struct TrainingSection {
    epochs: Option<usize>,
    batch_size: Option<usize>,
    lr: Option<f64>,
    warmup_steps: Option<u64>,
    patience: Option<usize>,
    seed: Option<u64>,
    threads: Option<usize>,
    max_train_samples: Option<usize>,
    max_val_samples: Option<usize>,
    max_minutes: Option<f64>,
    max_steps: Option<u64>,
    skip_validation_epochs: Option<usize>,
    #[serde(alias = "lr_schedule")]
    lr_decay: Option<String>,
    final_lr: Option<f64>,
}

/// The config file's form; also what `--print-config` prints and `run.json` records.
#[derive(Serialize, Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    #[serde(default)]
    model: ModelSection,
    #[serde(default)]
    training: TrainingSection,
}

pub(super) struct Settings {
    pub(super) model: ModelConfig,
    pub(super) training: TrainConfig,
    pub(super) max_train_samples: Option<usize>,
    pub(super) max_val_samples: Option<usize>,
    pub(super) max_minutes: Option<f64>,
    /// `[model]` keys of the config file other than `dropout` (not allowed with --init).
    pub(super) model_keys: Vec<&'static str>,
    /// The config file's `model.dropout`, if it has one.
    pub(super) file_dropout: Option<f32>,
    /// The config file's loss and decoding choices (these may change with --init).
    pub(super) file_choices: FileChoices,
}

/// The `[model]` keys that are not the architecture: the losses and the decoding rule.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct FileChoices {
    time_loss: Option<TimeLoss>,
    traj_reduction: Option<TrajReduction>,
    mtp_winner: Option<MtpWinner>,
    change_time_decoding: Option<ChangeTimeDecoding>,
}

impl FileChoices {
    pub(super) fn apply(&self, c: &mut ModelConfig) {
        c.time_loss = self.time_loss.unwrap_or(c.time_loss);
        c.traj_reduction = self.traj_reduction.unwrap_or(c.traj_reduction);
        c.mtp_winner = self.mtp_winner.unwrap_or(c.mtp_winner);
        c.change_time_decoding = self.change_time_decoding.unwrap_or(c.change_time_decoding);
    }
}

/// The named choices of an enum-valued key: (name in the file, value).
type Choices<T> = &'static [(&'static str, T)];
const TIME_LOSSES: Choices<TimeLoss> = &[
    ("paper", TimeLoss::Paper),
    ("reference", TimeLoss::Reference),
    ("normalised_squared", TimeLoss::NormalisedSquared),
];
const TRAJ_REDUCTIONS: Choices<TrajReduction> =
    &[("sum", TrajReduction::Sum), ("mean", TrajReduction::Mean)];
const MTP_WINNERS: Choices<MtpWinner> = &[
    ("metres", MtpWinner::Metres),
    ("normalised", MtpWinner::Normalised),
    ("reference", MtpWinner::Reference),
];
const DECODINGS: Choices<ChangeTimeDecoding> = &[
    ("reference", ChangeTimeDecoding::Reference),
    ("no_change", ChangeTimeDecoding::NoChange),
];

fn parse_choice<T: Copy>(
    path: &Path,
    key: &str,
    value: &str,
    choices: Choices<T>,
) -> Result<T, String> {
    choices
        .iter()
        .find(|(name, _)| *name == value)
        .map(|(_, v)| *v)
        .ok_or_else(|| {
            let names: Vec<String> = choices.iter().map(|(n, _)| format!("`{n}`")).collect();
            format!(
                "{}: `{key}` is `{value}`, expected {}",
                path.display(),
                names.join(" or ")
            )
        })
}

/// `x` as the shortest decimal that reads back as the same `f32` (0.1, not 0.10000000149).
fn decimal(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(x as f64)
}

/// [`parse_choice`] of a key the file may leave out.
fn parse_key<T: Copy>(
    path: &Path,
    key: &str,
    value: &Option<String>,
    choices: Choices<T>,
) -> Result<Option<T>, String> {
    value
        .as_deref()
        .map(|v| parse_choice(path, key, v, choices))
        .transpose()
}

fn choice_name<T: Copy + PartialEq>(value: T, choices: Choices<T>) -> String {
    choices
        .iter()
        .find(|(_, v)| *v == value)
        .map_or("?", |(n, _)| n)
        .to_string()
}

/// The effective configuration in the config file's form: every key the file can set (the
/// sample limits and the clock from `s`).
pub(super) fn effective_config(m: &ModelConfig, t: &TrainConfig, s: &Settings) -> ConfigFile {
    let (lr_decay, final_lr, max_steps) = match t.decay {
        Decay::InverseSqrt => ("inverse_sqrt", None, t.max_steps),
        Decay::Reference => ("reference", None, t.max_steps),
        Decay::Cosine {
            total_steps,
            final_lr,
        } => ("cosine", Some(decimal(final_lr)), Some(total_steps)),
    };
    ConfigFile {
        model: ModelSection {
            d_model: Some(m.d_model),
            heads: Some(m.heads),
            ff: Some(m.ff),
            layers: Some(m.layers),
            modes: Some(m.modes),
            man_hidden: Some(m.man_hidden),
            dropout: Some(decimal(m.dropout)),
            variant: Some(
                match m.variant {
                    Variant::Mmntp => "mmntp",
                    Variant::Mtp => "mtp",
                }
                .into(),
            ),
            traj_nll: Some(
                match m.traj_nll {
                    TrajNll::Paper => "paper",
                    TrajNll::Position => "position",
                }
                .into(),
            ),
            cv_residual: Some(m.cv_residual),
            anchor: Some(
                match m.anchor {
                    Anchor::Displacement => "displacement",
                    Anchor::Velocity => "velocity",
                }
                .into(),
            ),
            distances: Some(
                match m.distances {
                    Distances::Metres => "metres",
                    Distances::Proximity => "proximity",
                }
                .into(),
            ),
            prior: Some(
                match m.prior {
                    Prior::None => "none",
                    Prior::Linear => "linear",
                }
                .into(),
            ),
            time_loss: Some(choice_name(m.time_loss, TIME_LOSSES)),
            traj_reduction: Some(choice_name(m.traj_reduction, TRAJ_REDUCTIONS)),
            mtp_winner: Some(choice_name(m.mtp_winner, MTP_WINNERS)),
            change_time_decoding: Some(choice_name(m.change_time_decoding, DECODINGS)),
        },
        training: TrainingSection {
            epochs: Some(t.epochs),
            batch_size: Some(t.batch_size),
            lr: Some(decimal(t.lr)),
            warmup_steps: Some(t.warmup_steps),
            patience: Some(t.patience),
            seed: Some(t.seed),
            threads: Some(t.threads),
            max_train_samples: s.max_train_samples,
            max_val_samples: s.max_val_samples,
            max_minutes: s.max_minutes,
            max_steps,
            skip_validation_epochs: Some(t.skip_validation_epochs),
            lr_decay: Some(lr_decay.into()),
            final_lr,
        },
    }
}

/// [`effective_config`] as the TOML `--print-config` prints, with the preset in a comment.
pub(super) fn config_toml(preset: Preset, config: &ConfigFile) -> Result<String, String> {
    let body =
        toml::to_string(config).map_err(|e| format!("cannot print the configuration: {e}"))?;
    Ok(format!(
        "# mmntp train: the effective configuration (--preset {}, then --config, then the options).\n\
         # Given back as --config it sets every key; the window layout comes from the dataset.\n\n{body}",
        preset.name()
    ))
}

fn positive(file: &Path, key: &str, value: Option<usize>) -> Result<(), String> {
    match value {
        Some(0) => Err(format!("{}: `{key}` must be positive", file.display())),
        _ => Ok(()),
    }
}

fn apply_file(path: &Path, s: &mut Settings) -> Result<(), String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let file: ConfigFile = toml::from_str(&text).map_err(|e| {
        // toml's message spans several lines (it quotes the source); keep one sentence.
        let first = e.message().lines().next().unwrap_or("").to_string();
        format!("{}: {first}", path.display())
    })?;
    let m = &file.model;
    for (key, v) in [
        ("model.d_model", m.d_model),
        ("model.heads", m.heads),
        ("model.ff", m.ff),
        ("model.layers", m.layers),
        ("model.modes", m.modes),
        ("model.man_hidden", m.man_hidden),
        ("training.epochs", file.training.epochs),
        ("training.batch_size", file.training.batch_size),
        ("training.threads", file.training.threads),
        (
            "training.max_train_samples",
            file.training.max_train_samples,
        ),
        ("training.max_val_samples", file.training.max_val_samples),
    ] {
        positive(path, key, v)?;
    }
    let given = [
        ("d_model", m.d_model.is_some()),
        ("heads", m.heads.is_some()),
        ("ff", m.ff.is_some()),
        ("layers", m.layers.is_some()),
        ("modes", m.modes.is_some()),
        ("man_hidden", m.man_hidden.is_some()),
        ("variant", m.variant.is_some()),
        ("traj_nll", m.traj_nll.is_some()),
        ("cv_residual", m.cv_residual.is_some()),
        ("anchor", m.anchor.is_some()),
        ("distances", m.distances.is_some()),
        ("prior", m.prior.is_some()),
    ];
    s.model_keys = given.iter().filter(|(_, g)| *g).map(|(k, _)| *k).collect();
    let c = &mut s.model;
    c.d_model = m.d_model.unwrap_or(c.d_model);
    c.heads = m.heads.unwrap_or(c.heads);
    if c.d_model % c.heads != 0 {
        return Err(format!(
            "{}: `model.d_model` {} is not divisible by `model.heads` {}",
            path.display(),
            c.d_model,
            c.heads
        ));
    }
    c.ff = m.ff.unwrap_or(c.ff);
    c.layers = m.layers.unwrap_or(c.layers);
    c.modes = m.modes.unwrap_or(c.modes);
    c.man_hidden = m.man_hidden.unwrap_or(c.man_hidden);
    if let Some(p) = m.dropout.map(|p| p as f32) {
        if !(0.0..1.0).contains(&p) {
            return Err(format!(
                "{}: `model.dropout` {p} must be in [0, 1)",
                path.display()
            ));
        }
        c.dropout = p;
        s.file_dropout = Some(p);
    }
    if let Some(v) = &m.variant {
        c.variant = match v.as_str() {
            "mmntp" | "mmp" => Variant::Mmntp,
            "mtp" => Variant::Mtp,
            other => {
                return Err(format!(
                    "{}: `model.variant` is `{other}`, expected `mmntp` or `mtp`",
                    path.display()
                ))
            }
        };
    }
    if let Some(v) = &m.traj_nll {
        c.traj_nll = match v.as_str() {
            "paper" => TrajNll::Paper,
            "position" => TrajNll::Position,
            other => {
                return Err(format!(
                    "{}: `model.traj_nll` is `{other}`, expected `paper` or `position`",
                    path.display()
                ))
            }
        };
    }
    c.cv_residual = m.cv_residual.unwrap_or(c.cv_residual);
    if let Some(v) = &m.anchor {
        c.anchor = match v.as_str() {
            "displacement" => Anchor::Displacement,
            "velocity" => Anchor::Velocity,
            other => {
                return Err(format!(
                    "{}: `model.anchor` is `{other}`, expected `displacement` or `velocity`",
                    path.display()
                ))
            }
        };
    }
    if let Some(v) = &m.prior {
        c.prior = match v.as_str() {
            "none" => Prior::None,
            "linear" => Prior::Linear,
            other => {
                return Err(format!(
                    "{}: `model.prior` is `{other}`, expected `none` or `linear`",
                    path.display()
                ))
            }
        };
    }
    if let Some(v) = &m.distances {
        c.distances = match v.as_str() {
            "metres" => Distances::Metres,
            "proximity" => Distances::Proximity,
            other => {
                return Err(format!(
                    "{}: `model.distances` is `{other}`, expected `metres` or `proximity`",
                    path.display()
                ))
            }
        };
    }
    let f = &mut s.file_choices;
    f.time_loss = parse_key(path, "model.time_loss", &m.time_loss, TIME_LOSSES)?;
    f.traj_reduction = parse_key(
        path,
        "model.traj_reduction",
        &m.traj_reduction,
        TRAJ_REDUCTIONS,
    )?;
    f.mtp_winner = parse_key(path, "model.mtp_winner", &m.mtp_winner, MTP_WINNERS)?;
    f.change_time_decoding = parse_key(
        path,
        "model.change_time_decoding",
        &m.change_time_decoding,
        DECODINGS,
    )?;
    f.apply(c);
    let t = &file.training;
    let tc = &mut s.training;
    tc.epochs = t.epochs.unwrap_or(tc.epochs);
    tc.batch_size = t.batch_size.unwrap_or(tc.batch_size);
    if let Some(lr) = t.lr.map(|lr| lr as f32) {
        if !(lr.is_finite() && lr > 0.0) {
            return Err(format!(
                "{}: `training.lr` {lr} must be positive",
                path.display()
            ));
        }
        tc.lr = lr;
    }
    tc.warmup_steps = t.warmup_steps.unwrap_or(tc.warmup_steps);
    tc.patience = t.patience.unwrap_or(tc.patience);
    tc.seed = t.seed.unwrap_or(tc.seed);
    tc.threads = t.threads.unwrap_or(tc.threads);
    s.max_train_samples = t.max_train_samples.or(s.max_train_samples);
    s.max_val_samples = t.max_val_samples.or(s.max_val_samples);
    if let Some(m) = t.max_minutes {
        if !(m.is_finite() && m > 0.0) {
            return Err(format!(
                "{}: `training.max_minutes` {m} must be positive",
                path.display()
            ));
        }
        s.max_minutes = Some(m);
    }
    if t.max_steps == Some(0) {
        return Err(format!(
            "{}: `training.max_steps` must be positive",
            path.display()
        ));
    }
    tc.max_steps = t.max_steps.or(tc.max_steps);
    tc.skip_validation_epochs = t
        .skip_validation_epochs
        .unwrap_or(tc.skip_validation_epochs);
    let final_lr = t.final_lr.map_or(tc.lr * 0.01, |v| v as f32);
    if !(final_lr.is_finite() && final_lr >= 0.0) {
        return Err(format!(
            "{}: `training.final_lr` {final_lr} must be non-negative",
            path.display()
        ));
    }
    match t.lr_decay.as_deref() {
        None | Some("inverse_sqrt") | Some("reference") => {
            if t.lr_decay.is_some() {
                tc.decay = if t.lr_decay.as_deref() == Some("reference") {
                    Decay::Reference
                } else {
                    Decay::InverseSqrt
                };
            }
            if t.final_lr.is_some() {
                return Err(format!(
                    "{}: `training.final_lr` needs `lr_decay = \"cosine\"`",
                    path.display()
                ));
            }
        }
        Some("cosine") => {
            let total_steps = tc.max_steps.ok_or_else(|| {
                format!(
                    "{}: `lr_decay = \"cosine\"` needs `training.max_steps` (the length of the decay)",
                    path.display()
                )
            })?;
            tc.decay = Decay::Cosine {
                total_steps,
                final_lr,
            };
        }
        Some(other) => {
            return Err(format!(
                "{}: `training.lr_decay` is `{other}`, expected `inverse_sqrt`, `reference` or `cosine`",
                path.display()
            ))
        }
    }
    Ok(())
}

/// The dataset's window layout: observed and predicted steps, change periods.
#[derive(Clone, Copy, Debug)]
pub(super) struct Layout {
    pub(super) observed: usize,
    pub(super) predicted: usize,
    pub(super) change_periods: usize,
}

pub(super) fn settings(args: &TrainArgs, layout: Layout) -> Result<Settings, String> {
    let (mut model, training) = args.preset.configs();
    // The window layout is the dataset's, not a setting.
    model.features = mmntp_data::FEATURES;
    model.obs_len = layout.observed;
    model.pred_len = layout.predicted;
    model.change_periods = layout.change_periods;
    let mut s = Settings {
        model,
        training,
        file_choices: FileChoices::default(),
        max_train_samples: None,
        max_val_samples: None,
        max_minutes: None,
        model_keys: Vec::new(),
        file_dropout: None,
    };
    if let Some(path) = &args.config {
        apply_file(path, &mut s)?;
    }
    if let Some(n) = args.modes {
        if n == 0 {
            return Err("--modes must be positive".into());
        }
        s.model.modes = n;
    }
    match args.loss {
        Some(Loss::Mmp) => s.model.variant = Variant::Mmntp,
        Some(Loss::Mtp) => s.model.variant = Variant::Mtp,
        None => {}
    }
    if let Some(e) = args.epochs {
        // With --init, no epoch is meaningful: the starting model becomes the run's checkpoint
        // (with the run's files), which is how a fine-tuning is checked against its start.
        if e == 0 && args.init.is_none() {
            return Err(
                "--epochs must be positive (0 only with --init: the starting model as the run's checkpoint)"
                    .into(),
            );
        }
        s.training.epochs = e;
    }
    if let Some(seed) = args.seed {
        s.training.seed = seed;
    }
    if let Some(p) = args.patience {
        s.training.patience = p;
    }
    if let Some(t) = args.threads {
        if t == 0 {
            return Err("--threads must be positive".into());
        }
        s.training.threads = t;
    }
    if let Some(m) = args.max_minutes {
        if !(m.is_finite() && m > 0.0) {
            return Err(format!("--max-minutes {m} must be positive"));
        }
        s.max_minutes = Some(m);
    }
    s.model.validate().map_err(|e| e.to_string())?;
    s.training.out_dir = Some(args.out.clone());
    Ok(s)
}
