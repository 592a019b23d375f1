//! `mmntp train`: fit a model on a prepared dataset directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use mmntp_data::{Dataset, Split, WindowSet};
use mmntp_metrics::{LinearBaseline, NormalEquations, DEFAULT_LAMBDAS};
use mmntp_nn::train::FitReport;
use mmntp_nn::{ModelConfig, TrainConfig, TrainEvent, Trainer, Variant};
use serde::{Deserialize, Serialize};

use mmntp_cli::glue;
use mmntp_cli::run_dir::{
    self, LINEAR, LOCK, METRICS, METRICS_HEADER, RUN_FILES, RUN_INFO, TRAIN_STATE,
};

use crate::output::write_atomic;

mod config_file;

use config_file::{config_toml, effective_config, settings, ConfigFile, Layout, Settings};

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
pub enum Preset {
    /// The paper's highD/NGSIM model (d 512, 8 heads, ff 128, 1 layer, N 6; 5.4 M
    /// parameters) and its whole training protocol (300 epochs, batch 32, Adam 1e-3 after a
    /// 75,000-batch warm-up, patience 300, no validation in the first 151 epochs).
    Paper,
    /// The paper's exiD model: `paper` with 2 encoder and 2 decoder layers, same protocol.
    PaperExid,
    /// d 64, 4 heads, ff 128, N 6 (350 k parameters, for CPUs), 50 epochs, 1,000-step
    /// warm-up, patience 5, validation every epoch.
    Small,
}

impl Preset {
    fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::PaperExid => "paper-exid",
            Preset::Small => "small",
        }
    }

    /// The preset's model and training protocol.
    fn configs(self) -> (ModelConfig, TrainConfig) {
        match self {
            Preset::Paper => (ModelConfig::paper(), TrainConfig::paper()),
            Preset::PaperExid => (ModelConfig::paper_exid(), TrainConfig::paper()),
            Preset::Small => (ModelConfig::small(), TrainConfig::default()),
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Loss {
    /// Multimodal manoeuvre prediction (MMnTP).
    Mmp,
    /// Multiple-trajectory prediction (the ablation without manoeuvres, N <= 3).
    Mtp,
}

#[derive(Args, Debug)]
#[command(after_help = "\
Writes into RUN_DIR: best.safetensors (best validation minRMSE-1 at 5 s), last.safetensors \
(after the last epoch), last.train.safetensors (weights + Adam state, for --resume), \
linear.json (the linear baseline: a ridge regression fitted on the whole training split, lambda \
chosen on the validation split, before training; `mmntp evaluate --baseline` scores it), \
metrics.csv (epoch, step, train_loss and its parts train_trajectory_nll and \
train_manoeuvre_loss, val_min_rmse_1_5s_m, lr, seconds) and run.json \
(name, model and training configuration).

--config FILE.toml overrides the preset; keys (all optional):
  [model]    d_model, heads, ff, layers, modes, man_hidden, dropout, variant (\"mmntp\"|\"mtp\"),
             traj_nll (\"paper\": per-step displacement Gaussians, teacher forcing;
               \"position\": every decoder input is the last observed displacement and the
               Gaussians are over positions), cv_residual (true: each mean displacement is
               the decoder input plus the head's output), anchor (\"displacement\": the decoder
               input is the last observed displacement; \"velocity\": the recorded velocity
               times 0.2 s where the format has one), distances (\"metres\" | \"proximity\":
               the longitudinal gaps as 10 / (10 + d)), prior (\"none\" | \"linear\": the
               network predicts the residual of the run's linear baseline, which its
               checkpoints store and every prediction adds back),
             time_loss (\"paper\": ||V - V^||_2 on the normalised times, eq. 7;
               \"reference\": squared error in frames, 144-169 times \"normalised_squared\";
               \"normalised_squared\": squared error on the normalised times),
             traj_reduction (\"sum\" over the 25 steps, the paper's eq. 3 | \"mean\", the
               reference's), mtp_winner (\"metres\": L1 of the final position in metres, eq. 8 |
               \"normalised\": on the normalised sums | \"reference\": L1 of the last step's
               normalised displacement, TrajPred's), change_time_decoding (\"reference\": a
               predicted tau < 0 is 0, U_(i+1) for the whole period | \"no_change\": U_i)
  [training] epochs, batch_size, lr, warmup_steps, patience, seed, threads,
             skip_validation_epochs (the first E epochs are not validated),
             max_train_samples, max_val_samples, max_minutes, max_steps,
             lr_decay, also spelt lr_schedule (\"inverse_sqrt\": continuous after the warm-up |
               \"reference\": the reference code's drop to lr / sqrt(step + 1) | \"cosine\": to
               final_lr at max_steps), final_lr
Command-line options override the file. --print-config prints the result (preset, file and \
options merged) as such a file and exits; run.json records the same under `config`.

--init CHECKPOINT starts from that model's weights and architecture (the [model] keys and \
--modes/--loss must agree with it; dropout may change) and keeps its normalisation: the \
dataset's windows are normalised with the checkpoint's statistics. --freeze encoder leaves \
the encoder's parameters (encoder_embedding, transformer_encoder.*) as they are.")]
pub struct TrainArgs {
    /// Prepared dataset directory (`mmntp prepare`).
    #[arg(long)]
    data: PathBuf,
    /// Run directory for checkpoints and metrics.csv.
    #[arg(long)]
    out: PathBuf,
    /// Model and training protocol to start from.
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Print the effective configuration (preset, --config file and options merged) as
    /// TOML and exit without training.
    #[arg(long)]
    print_config: bool,
    /// TOML file overriding model and training settings.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Number of modes N.
    #[arg(long)]
    modes: Option<usize>,
    /// Training loss (MMP for MMnTP, MTP for the ablation).
    #[arg(long, value_enum)]
    loss: Option<Loss>,
    /// Maximum epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of initialisation, shuffling and dropout.
    #[arg(long)]
    seed: Option<u64>,
    /// Continue the run in RUN_DIR from last.train.safetensors.
    #[arg(long)]
    resume: bool,
    /// Start a new run in a RUN_DIR that already holds one, replacing its files.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Name of the model in tables (default from the configuration, e.g. MMnTP-N6).
    #[arg(long)]
    name: Option<String>,
    /// Stop after this many epochs without a better validation minRMSE-1 at 5 s.
    #[arg(long)]
    patience: Option<usize>,
    /// Stop after the epoch during which this many minutes have passed.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Threads (1: single; 2 or more: each batch split over two threads).
    #[arg(long)]
    threads: Option<usize>,
    /// Start from this checkpoint's weights and normalisation (fine-tuning).
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Parts to leave untrained (with --init): `encoder`.
    #[arg(long, value_enum, requires = "init")]
    freeze: Vec<Freeze>,
}

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
pub enum Freeze {
    /// The input embedding and the transformer encoder layers.
    Encoder,
}

impl Freeze {
    fn prefixes(self) -> &'static [&'static str] {
        match self {
            Freeze::Encoder => &["encoder_embedding.", "transformer_encoder."],
        }
    }
}

/// What `run.json` records about a run; `evaluate` takes the model's name from it.
#[derive(Serialize, Deserialize, Debug)]
pub struct RunInfo {
    pub name: String,
    pub model: ModelConfig,
    pub training: TrainConfig,
    pub data: PathBuf,
    pub max_train_samples: Option<usize>,
    pub max_val_samples: Option<usize>,
    /// The `--preset` the run started from (absent in runs written before it was recorded).
    #[serde(default)]
    pub preset: Option<String>,
    /// The effective configuration, as `--print-config` prints it.
    #[serde(default)]
    pub config: Option<ConfigFile>,
}

/// The run name stored beside a checkpoint, if its directory holds a `run.json`.
pub fn run_name(checkpoint: &Path) -> Option<String> {
    let dir = checkpoint.parent()?;
    let text = std::fs::read_to_string(dir.join(RUN_INFO)).ok()?;
    let info: RunInfo = serde_json::from_str(&text).ok()?;
    Some(info.name)
}

/// Options of a resumed run must not contradict the run: the model and its normalisation
/// stay as stored, so another dataset, mode count or loss is refused instead of ignored.
fn check_resume(
    args: &TrainArgs,
    trainer: &Trainer,
    normalisation: &mmntp_nn::Normalisation,
    state: &Path,
) -> Result<(), String> {
    let config = &trainer.model.config;
    if let Some(n) = args.modes.filter(|&n| n != config.modes) {
        return Err(format!(
            "--resume --modes {n}: the run in {} has {} modes; a resumed run keeps its model",
            state.display(),
            config.modes
        ));
    }
    let variant = args.loss.map(|l| match l {
        Loss::Mmp => Variant::Mmntp,
        Loss::Mtp => Variant::Mtp,
    });
    if variant.is_some_and(|v| v != config.variant) {
        return Err(format!(
            "--resume --loss: the run in {} was trained with the other loss",
            state.display()
        ));
    }
    if trainer.normalisation != *normalisation {
        return Err(format!(
            "--resume --data {}: this is not the dataset the run in {} was trained on (its \
             normalisation statistics differ)",
            args.data.display(),
            state.display()
        ));
    }
    Ok(())
}

pub fn run(args: &TrainArgs) -> Result<(), String> {
    let started = Instant::now();
    mmntp_io::protect(&args.data);
    if let Some(config) = &args.config {
        mmntp_io::protect(config);
    }
    // One split in memory at a time, each dropped once its samples are built: the in-memory
    // windows are about 20 times the files, and the test split is never needed here.
    let load = |split: Split| Dataset::load_splits(&args.data, &[split]).map_err(|e| e.to_string());
    if args.print_config {
        let meta = Dataset::load_meta(&args.data).map_err(|e| e.to_string())?;
        let w = &meta.config.windows;
        let layout = Layout {
            observed: w.observed,
            predicted: w.predicted,
            change_periods: w.change_periods,
        };
        let s = settings(args, layout)?;
        print!(
            "{}",
            config_toml(args.preset, &effective_config(&s.model, &s.training, &s))?
        );
        return Ok(());
    }
    let mut dataset = load(Split::Train)?;
    let layout = Layout {
        observed: dataset.train.observed,
        predicted: dataset.train.predicted,
        change_periods: dataset.train.change_periods,
    };
    let mut s = settings(args, layout)?;
    if dataset.train.is_empty() {
        return Err(format!(
            "{}: the training split holds no windows",
            args.data.display()
        ));
    }
    let init = args
        .init
        .as_ref()
        .map(|path| start_from(path, args, &mut s))
        .transpose()?;
    mmntp_io::create_dir(&args.out)
        .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    // One process per run directory; the kernel drops the lock of a killed one.
    let _lock = mmntp_io::RunLock::acquire(&args.out, LOCK)
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    if !args.resume && !args.force {
        if let Some(file) = RUN_FILES.iter().find(|f| args.out.join(f).exists()) {
            return Err(format!(
                "{} already holds a run ({file}); continue it with --resume, replace it with \
                 --force, or choose another --out",
                args.out.display()
            ));
        }
    }
    if args.force {
        // The old run's files go, so that none of them (a best.safetensors the new run never
        // beats) is mistaken for the new run's.
        for file in RUN_FILES.iter().chain(&[METRICS]) {
            let path = args.out.join(file);
            if std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
                std::fs::remove_file(&path)
                    .map_err(|e| format!("cannot remove {}: {e}", path.display()))?;
            }
        }
    }
    // A fine-tuned model keeps its normalisation: the windows are normalised with the
    // checkpoint's statistics, not the dataset's.
    let statistics = match &init {
        Some(ckpt) => {
            let stats = glue::checkpoint_statistics(&ckpt.normalisation)
                .map_err(|e| format!("{}: {e}", args.init.clone().unwrap_or_default().display()))?;
            stats.normalise_inputs(&mut dataset.train);
            stats
        }
        None => dataset.statistics.clone(),
    };
    let stats = &statistics;
    let layout = dataset.train.select(&[]);
    let linear_path = args.out.join(LINEAR);
    // The linear baseline beside the model (its normal equations from the whole training
    // split, its lambda from the whole validation split); kept when resuming. A model with
    // `prior = "linear"` is trained on top of it (the same fit, stored in its checkpoints).
    let linear = if args.resume && linear_path.is_file() {
        None
    } else {
        Some(linear_normal_equations(&dataset.train)?)
    };
    let mut val_split = load(Split::Val)?.val;
    let fitted = match &linear {
        Some(normal) => Some(fit_linear(normal, &val_split, &linear_path)?),
        None => None,
    };
    if init.is_some() {
        stats.normalise_inputs(&mut val_split);
    }
    let resume_file = args.out.join(TRAIN_STATE);
    let metrics_path = args.out.join(METRICS);
    let (mut trainer, mut csv_text) = if args.resume {
        let mut trainer = Trainer::resume(&resume_file).map_err(|e| e.to_string())?;
        glue::check_layout(&trainer.model.config, &layout)?;
        check_resume(args, &trainer, &glue::normalisation(stats), &resume_file)?;
        // Options given now extend or shorten the resumed run; the model stays as it was.
        // The stored state's `epochs` is the one-epoch limit of the `fit` call that wrote it
        // (see the loop below), so the run's own total comes from its run.json.
        let planned = std::fs::read_to_string(args.out.join(RUN_INFO))
            .ok()
            .and_then(|text| serde_json::from_str::<RunInfo>(&text).ok())
            .map(|info| info.training.epochs);
        if let Some(e) = args.epochs.or(planned) {
            trainer.train_config.epochs = e;
        }
        if let Some(p) = args.patience {
            trainer.train_config.patience = p;
        }
        trainer.train_config.out_dir = Some(args.out.clone());
        let text =
            std::fs::read_to_string(&metrics_path).unwrap_or_else(|_| METRICS_HEADER.to_string());
        // A run killed after metrics.csv but before the resume state of the same epoch
        // repeats that epoch: keep only the lines of epochs the state has finished.
        let done = trainer.state.epoch;
        let text = run_dir::current_metrics(&text)
            .map_err(|e| format!("{}: {e}", metrics_path.display()))?;
        let text: String = text
            .lines()
            .enumerate()
            .filter(|(i, line)| {
                *i == 0
                    || line
                        .split(',')
                        .next()
                        .and_then(|e| e.parse::<usize>().ok())
                        .is_some_and(|e| e <= done)
            })
            .map(|(_, line)| format!("{line}\n"))
            .collect();
        (trainer, text)
    } else if let Some(ckpt) = &init {
        glue::check_layout(&s.model, &layout)?;
        let mut trainer = Trainer::from_store(
            &s.model,
            ckpt.normalisation.clone(),
            s.training.clone(),
            &ckpt.params,
        );
        // A fine-tuned model keeps its prior, like its normalisation.
        trainer.prior = ckpt.prior.clone();
        (trainer, METRICS_HEADER.to_string())
    } else {
        let mut trainer = Trainer::new(&s.model, glue::normalisation(stats), s.training.clone())
            .map_err(|e| e.to_string())?;
        if s.model.prior == mmntp_nn::Prior::Linear {
            let baseline = fitted
                .as_ref()
                .ok_or("a new run with a linear prior fits its linear baseline")?;
            trainer.prior = Some(baseline.to_json().map_err(|e| e.to_string())?);
        }
        (trainer, METRICS_HEADER.to_string())
    };
    let model = trainer.model.config.clone();
    let prior = glue::parse_prior(&model, trainer.prior.as_deref())
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    let train = glue::training_samples(
        &dataset.train,
        stats,
        &model,
        prior.as_ref(),
        s.max_train_samples,
    )
    .map_err(|e| format!("{} (training split): {e}", args.data.display()))?;
    drop(dataset);
    let val = glue::training_samples(&val_split, stats, &model, prior.as_ref(), s.max_val_samples)
        .map_err(|e| format!("{} (validation split): {e}", args.data.display()))?;
    let val_windows = val.len();
    drop(val_split);
    let name = args
        .name
        .clone()
        .unwrap_or_else(|| glue::model_name(&trainer.model.config));
    let info = RunInfo {
        name: name.clone(),
        model: trainer.model.config.clone(),
        training: trainer.train_config.clone(),
        data: args.data.clone(),
        max_train_samples: s.max_train_samples,
        max_val_samples: s.max_val_samples,
        preset: Some(args.preset.name().to_string()),
        config: Some(effective_config(
            &trainer.model.config,
            &trainer.train_config,
            &s,
        )),
    };
    write_atomic(
        &args.out.join(RUN_INFO),
        serde_json::to_string_pretty(&info)
            .map_err(|e| e.to_string())?
            .as_bytes(),
    )?;
    let epochs = trainer.train_config.epochs;
    let batches = train.len().div_ceil(trainer.train_config.batch_size) as u64;
    crate::log::note!(
        "training {name}: {} parameters, {} training and {} validation windows, {batches} batches per epoch",
        trainer.model.config.parameter_count(),
        train.len(),
        val.len()
    );
    let style =
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} loss {msg} ETA {eta}")
            .map_err(|e| e.to_string())?
            .progress_chars("=> ");
    // A resumed run continues the clock of the earlier ones in metrics.csv.
    let seconds_before: f64 = csv_text
        .lines()
        .last()
        .and_then(|l| l.rsplit(',').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let mut last_report: Option<FitReport> = None;
    let skip_validation = trainer.train_config.skip_validation_epochs;
    // One `fit` call per epoch keeps the trainer's own checkpointing and early stopping and
    // lets the CLI stop on the clock between epochs.
    while trainer.state.epoch < epochs {
        let epoch = trainer.state.epoch;
        if trainer.steps_exhausted() {
            crate::log::note!(
                "stopping: max_steps {} reached after {epoch} epochs",
                trainer.step()
            );
            break;
        }
        if let Some(m) = s.max_minutes {
            if started.elapsed().as_secs_f64() / 60.0 >= m {
                crate::log::note!("stopping: --max-minutes {m} reached after {epoch} epochs");
                break;
            }
        }
        trainer.train_config.epochs = epoch + 1;
        let bar = if crate::log::shows(crate::log::Level::Normal) {
            ProgressBar::new(batches.saturating_sub(trainer.state.batch_in_epoch as u64))
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(style.clone());
        bar.set_prefix(format!("epoch {}/{epochs}", epoch + 1));
        let mut last_step = 0;
        let mut written: Result<(), String> = Ok(());
        let schedule = trainer.schedule();
        // metrics.csv gets the epoch's line as soon as the epoch is validated, before the
        // trainer writes that epoch's checkpoints: a run killed in between repeats the epoch
        // on --resume, and the resume drops lines of epochs past its state, so every line
        // stays once (killing it after the checkpoints but before the line would lose it).
        let report = trainer
            .fit(&train, &val, &mut |event| match event {
                TrainEvent::Step { step, loss, .. } => {
                    last_step = step;
                    abort_hook("step", step);
                    bar.set_message(format!("{loss:.3}"));
                    bar.inc(1);
                }
                TrainEvent::Epoch {
                    epoch,
                    train_loss: loss,
                    train_parts: parts,
                    val_min_rmse_5s: val_rmse,
                } => {
                    let lr = schedule.lr(last_step);
                    let seconds = seconds_before + started.elapsed().as_secs_f64();
                    let val_text = if epoch < skip_validation {
                        format!("not validated (the first {skip_validation} epochs are not)")
                    } else {
                        format!("val minRMSE-1 @5s {val_rmse:.3} m")
                    };
                    bar.suspend(|| {
                        crate::log::note!(
                            "epoch {}/{epochs}: train loss {loss:.4}, {val_text}, lr {lr:.2e}, {seconds:.0} s",
                            epoch + 1
                        )
                    });
                    csv_text.push_str(&format!(
                        "{},{last_step},{loss},{},{},{val_rmse},{lr},{seconds:.3}\n",
                        epoch + 1,
                        parts.trajectory,
                        parts.manoeuvre
                    ));
                    if written.is_ok() {
                        written = write_atomic(&metrics_path, csv_text.as_bytes());
                    }
                    abort_hook("epoch", epoch as u64 + 1);
                }
            })
            .map_err(|e| e.to_string())?;
        written?;
        bar.finish_and_clear();
        let stopped = report.stopped_early;
        last_report = Some(report);
        if stopped {
            crate::log::note!(
                "stopping early: no better validation for {} epochs",
                trainer.train_config.patience
            );
            break;
        }
    }
    trainer.train_config.epochs = epochs;
    // A run that stops (clock, step budget or epochs) before its first validated epoch is
    // scored once at its end, so that it has a best checkpoint.
    if let Some(v) = trainer.validate_now(&val).map_err(|e| e.to_string())? {
        crate::log::note!(
            "stopped inside the {skip_validation} epochs without validation: validated once at the end, minRMSE-1 @5s {v:.3} m"
        );
    }
    if trainer.state.epoch == 0 {
        // No epoch ran (--epochs 0): the starting weights are the run's last checkpoint.
        mmntp_nn::save_checkpoint(
            &args.out.join(run_dir::LAST_CHECKPOINT),
            &trainer.model.config,
            &trainer.normalisation,
            &trainer.model.to_store(),
        )
        .map_err(|e| e.to_string())?;
    }
    let best = trainer
        .state
        .best_val
        .zip(trainer.state.best_epoch)
        .or(last_report.and_then(|r| r.best));
    match best {
        Some((v, e)) => crate::log::note!(
            "done in {:.1} s: best val minRMSE-1 @5s {v:.3} m at epoch {}; checkpoints in {}",
            started.elapsed().as_secs_f64(),
            e + 1,
            args.out.display()
        ),
        None if val_windows == 0 => {
            crate::log::note!("done: no validation windows, only last.safetensors is written")
        }
        None if epochs == 0 => crate::log::note!(
            "done: no epoch (--epochs 0), last.safetensors is the starting model; {}",
            args.out.display()
        ),
        None => {
            return Err(format!(
                "the validation minRMSE-1 @5s was never finite on the {val_windows} validation \
                 windows (the model diverged or the data holds extreme values); only \
                 last.safetensors is written, see {}",
                metrics_path.display()
            ))
        }
    }
    Ok(())
}

/// Loads the `--init` checkpoint and makes its architecture the run's: `[model]` keys of the
/// config file (but `dropout`) and a `--modes` / `--loss` that disagree are errors.
fn start_from(
    path: &Path,
    args: &TrainArgs,
    s: &mut Settings,
) -> Result<mmntp_nn::Checkpoint, String> {
    let ckpt = mmntp_nn::load_checkpoint(path).map_err(|e| e.to_string())?;
    if let Some(key) = s.model_keys.first() {
        return Err(format!(
            "--init {} takes the model from the checkpoint: remove `model.{key}` from the \
             config file (only `model.dropout` may change)",
            path.display()
        ));
    }
    if args.modes.is_some_and(|n| n != ckpt.config.modes) {
        return Err(format!(
            "--modes {} disagrees with --init {} ({} modes)",
            args.modes.unwrap_or(0),
            path.display(),
            ckpt.config.modes
        ));
    }
    let variant = match args.loss {
        Some(Loss::Mmp) => Some(Variant::Mmntp),
        Some(Loss::Mtp) => Some(Variant::Mtp),
        None => None,
    };
    if variant.is_some_and(|v| v != ckpt.config.variant) {
        return Err(format!(
            "--loss disagrees with --init {} (variant {:?})",
            path.display(),
            ckpt.config.variant
        ));
    }
    s.model = ckpt.config.clone();
    // The file's dropout, losses and decoding, if it set them; otherwise the checkpoint's.
    if let Some(p) = s.file_dropout {
        s.model.dropout = p;
    }
    s.file_choices.apply(&mut s.model);
    s.training.freeze = args
        .freeze
        .iter()
        .flat_map(|f| f.prefixes().iter().map(|p| p.to_string()))
        .collect();
    Ok(ckpt)
}

/// The linear baseline's normal equations over every window of `train`.
fn linear_normal_equations(train: &WindowSet) -> Result<NormalEquations, String> {
    NormalEquations::accumulate(glue::linear_layout(train), train.len(), |w| {
        glue::linear_sample(train, w)
    })
    .map_err(|e| format!("training split: {e}"))
}

/// Chooses the linear baseline's lambda on `val`, writes it to `path`, says so and returns it.
fn fit_linear(
    normal: &NormalEquations,
    val: &WindowSet,
    path: &Path,
) -> Result<LinearBaseline, String> {
    let started = Instant::now();
    let baseline = normal
        .select(&DEFAULT_LAMBDAS, val.len(), |w| glue::linear_sample(val, w))
        .map_err(|e| format!("validation split: {e}"))?;
    baseline.save(path).map_err(|e| e.to_string())?;
    let rmse = baseline
        .validation
        .iter()
        .find(|s| s.lambda == baseline.lambda)
        .map_or(f64::NAN, |s| s.rmse_m);
    crate::log::note!(
        "linear baseline: lambda {:e}, validation RMSE {rmse:.3} m over all steps, fitted on {} windows in {:.1} s; {}",
        baseline.lambda,
        baseline.n_train,
        started.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(baseline)
}

impl TrainArgs {
    /// What the command reads: the dataset and the config file (the run directory is its own).
    pub fn inputs(&self) -> Vec<PathBuf> {
        std::iter::once(self.data.as_path())
            .chain(self.config.as_deref())
            .map(Path::to_path_buf)
            .collect()
    }
}

/// Test hook for the resume tests: `MMNTP_TEST_ABORT=step:N` aborts the process right after
/// optimiser step N, `MMNTP_TEST_ABORT=epoch:N` right after epoch N's metrics.csv line and
/// before that epoch's checkpoints, as a kill landing there would. The tests interrupt a run
/// at a fixed point instead of racing a timer. Unset, it costs one comparison per step.
fn abort_hook(kind: &str, n: u64) {
    static AT: std::sync::OnceLock<Option<(String, u64)>> = std::sync::OnceLock::new();
    let at = AT.get_or_init(|| {
        let value = std::env::var("MMNTP_TEST_ABORT").ok()?;
        let (k, n) = value.split_once(':')?;
        Some((k.to_owned(), n.parse().ok()?))
    });
    if at.as_ref().is_some_and(|(k, m)| k == kind && *m == n) {
        std::process::abort();
    }
}
