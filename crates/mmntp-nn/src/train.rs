//! The training loop: seeded shuffling, mini-batches split over two threads, Adam with the
//! warm-up / inverse-square-root schedule, validation on minRMSE-1 at 5 s, best and last
//! checkpoints, bit-exact resume and early stopping.
//!
//! Determinism: epoch `e`'s order is a pure function of `(seed, e)` and step `s`'s dropout
//! masks of `(seed, s, half)`, so a run is a pure function of its seed, data and thread count
//! (one thread processes each batch whole, two split it in fixed halves); timing never
//! matters because the halves' gradients are combined in a fixed order.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mmntp_tensor::{GradStore, Tensor};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{
    self, f32_bytes, save_checkpoint_with_prior, CONFIG_KEY, NORMALISATION_KEY,
};
use crate::config::ModelConfig;
use crate::infer::Predictor;
use crate::layers::{splitmix, ForwardCtx};
use crate::loss::{loss, Batch};
use crate::model::MmntpModel;
use crate::optim::{Adam, AdamConfig, Decay, LrSchedule};
use crate::params::ParamStore;
use crate::sample::{Normalisation, TrainingSample};
use crate::NnError;

/// The files the trainer keeps in [`TrainConfig::out_dir`]: the best checkpoint (by
/// validation), the last finished epoch's, and its resume state.
pub use mmntp_vocab::run_dir::{BEST_CHECKPOINT, LAST_CHECKPOINT, TRAIN_STATE};

/// Training hyper-parameters (SPEC section 3 defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Maximum epochs.
    pub epochs: usize,
    /// Mini-batch size (32).
    pub batch_size: usize,
    /// Peak learning rate (1e-3).
    pub lr: f32,
    /// Linear warm-up length in optimiser steps.
    pub warmup_steps: u64,
    /// Stop after this many epochs without a better validation minRMSE-1 at 5 s.
    pub patience: usize,
    /// Seed of the initialisation, shuffling and dropout.
    pub seed: u64,
    /// 1: each batch whole on this thread; 2 or more: two halves on two rayon threads.
    pub threads: usize,
    /// Adam's betas and epsilon.
    pub adam: AdamConfig,
    /// Where `best.safetensors`, `last.safetensors` and `last.train.safetensors` go.
    pub out_dir: Option<PathBuf>,
    /// The learning rate after the warm-up (SPEC 3: inverse square root).
    #[serde(default)]
    pub decay: Decay,
    /// Stop after this many optimiser steps in total (the epoch under way is validated and
    /// counted as done).
    #[serde(default)]
    pub max_steps: Option<u64>,
    /// Parameters whose names start with one of these prefixes are frozen: no Adam update
    /// (e.g. `encoder_embedding` and `transformer_encoder` for `--freeze encoder`).
    #[serde(default)]
    pub freeze: Vec<String>,
    /// The first this many epochs are not validated (no best checkpoint, no patience
    /// counted); the reference code validates an epoch only when its 0-based index is above
    /// 150, so its value is 151. [`Trainer::validate_now`] scores a run stopped before.
    #[serde(default)]
    pub skip_validation_epochs: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 50,
            batch_size: 32,
            lr: 1e-3,
            warmup_steps: 1000,
            patience: 5,
            seed: 0,
            threads: 2,
            adam: AdamConfig::default(),
            out_dir: None,
            decay: Decay::InverseSqrt,
            max_steps: None,
            freeze: Vec::new(),
            skip_validation_epochs: 0,
        }
    }
}

impl TrainConfig {
    /// The paper's protocol, as the reference code ran it (TrajPred `hyperparams.yaml`):
    /// 300 epochs, batch 32, Adam at 1e-3 after a 75,000-batch linear warm-up, patience 300
    /// and no validation in the first 151 epochs. The decay after the warm-up stays this
    /// crate's continuous [`Decay::InverseSqrt`] (the reference's step drop is
    /// [`Decay::Reference`]).
    pub fn paper() -> Self {
        Self {
            epochs: 300,
            batch_size: 32,
            lr: 1e-3,
            warmup_steps: 75_000,
            patience: 300,
            skip_validation_epochs: 151,
            ..Self::default()
        }
    }
}

/// What the progress callback is told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrainEvent {
    /// After every optimiser step.
    Step {
        /// Epoch (0-based).
        epoch: usize,
        /// Global optimiser step (1-based).
        step: u64,
        /// Mean loss of the batch.
        loss: f32,
    },
    /// After every epoch's validation.
    Epoch {
        /// Epoch (0-based).
        epoch: usize,
        /// Mean training loss of the epoch.
        train_loss: f32,
        /// The epoch's mean training loss in its two parts (they sum to `train_loss`).
        train_parts: LossParts,
        /// Validation minRMSE-1 at 5 s in metres.
        val_min_rmse_5s: f32,
    },
}

/// Position of a run, stored with the resume state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Current epoch.
    pub epoch: usize,
    /// Batches of the current epoch already taken.
    pub batch_in_epoch: usize,
    /// Best validation minRMSE-1 at 5 s so far.
    pub best_val: Option<f32>,
    /// Epoch of the best validation.
    pub best_epoch: Option<usize>,
    /// Epochs since the best one.
    pub epochs_since_best: usize,
    /// Sum and count of the current epoch's batch losses.
    pub epoch_loss_sum: f64,
    /// Batches in `epoch_loss_sum`.
    pub epoch_batches: usize,
    /// Sums of the current epoch's batch losses by part (absent in states written before the
    /// parts were kept: the resumed epoch's parts then count its remaining batches only).
    #[serde(default)]
    pub epoch_parts_sum: LossPartSums,
}

/// A batch's mean training loss in its two parts: the trajectory NLL and the manoeuvre part
/// (MMP: mode, type and change-time losses; MTP: the mode loss). They sum to the total.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossParts {
    /// Trajectory NLL.
    pub trajectory: f32,
    /// Manoeuvre part.
    pub manoeuvre: f32,
}

/// Running sums of [`LossParts`] over an epoch's batches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossPartSums {
    /// Sum of the batches' trajectory NLLs.
    pub trajectory: f64,
    /// Sum of the batches' manoeuvre parts.
    pub manoeuvre: f64,
    /// Batches in the sums.
    pub batches: usize,
}

impl LossPartSums {
    fn add(&mut self, parts: LossParts) {
        self.trajectory += parts.trajectory as f64;
        self.manoeuvre += parts.manoeuvre as f64;
        self.batches += 1;
    }

    fn means(&self) -> LossParts {
        let n = self.batches.max(1) as f64;
        LossParts {
            trajectory: (self.trajectory / n) as f32,
            manoeuvre: (self.manoeuvre / n) as f32,
        }
    }
}

/// Outcome of [`Trainer::fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitReport {
    /// Epochs completed in total.
    pub epochs: usize,
    /// Optimiser steps taken in total.
    pub steps: u64,
    /// Best validation minRMSE-1 at 5 s (metres) and its epoch.
    pub best: Option<(f32, usize)>,
    /// Whether the patience ran out.
    pub stopped_early: bool,
}

/// A model being trained, with its optimiser and position.
#[derive(Debug)]
pub struct Trainer {
    /// The model.
    pub model: MmntpModel,
    /// Statistics stored with every checkpoint.
    pub normalisation: Normalisation,
    /// Hyper-parameters.
    pub train_config: TrainConfig,
    /// Adam moments and step count.
    pub adam: Adam,
    /// Epoch and batch position.
    pub state: TrainState,
    /// The prior's JSON stored with every checkpoint ([`crate::Checkpoint::prior`]): set it
    /// after construction where the config names a prior.
    pub prior: Option<String>,
}

const STATE_KEY: &str = "mmntp.train_state";
const TRAIN_CONFIG_KEY: &str = "mmntp.train_config";

impl Trainer {
    /// A fresh model initialised from `train_config.seed`.
    pub fn new(
        config: &ModelConfig,
        normalisation: Normalisation,
        train_config: TrainConfig,
    ) -> Result<Self, NnError> {
        config.validate()?;
        normalisation.validate(config)?;
        if train_config.batch_size == 0 {
            return Err(NnError::Config("batch_size must be positive".into()));
        }
        let store = ParamStore::init(config, train_config.seed);
        Ok(Self::from_store(
            config,
            normalisation,
            train_config,
            &store,
        ))
    }

    /// A trainer starting from given weights.
    pub fn from_store(
        config: &ModelConfig,
        normalisation: Normalisation,
        train_config: TrainConfig,
        store: &ParamStore,
    ) -> Self {
        let model = MmntpModel::new(config, store);
        let adam = Adam::new(train_config.adam, store.iter().map(|p| p.data.len()));
        Self {
            model,
            normalisation,
            train_config,
            adam,
            state: TrainState::default(),
            prior: None,
        }
    }

    /// Optimiser steps taken.
    pub fn step(&self) -> u64 {
        self.adam.step
    }

    /// The learning-rate schedule.
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            base_lr: self.train_config.lr,
            warmup_steps: self.train_config.warmup_steps,
            decay: self.train_config.decay,
        }
    }

    /// Whether each parameter (in [`MmntpModel::params`] order) is frozen.
    pub fn frozen(&self) -> Vec<bool> {
        let prefixes = &self.train_config.freeze;
        self.model
            .params()
            .iter()
            .map(|(name, _)| prefixes.iter().any(|p| name.starts_with(p.as_str())))
            .collect()
    }

    /// Whether the step budget (`max_steps`) is spent.
    pub fn steps_exhausted(&self) -> bool {
        self.train_config
            .max_steps
            .is_some_and(|m| self.adam.step >= m)
    }

    fn epoch_order(&self, n: usize, epoch: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(splitmix(
            self.train_config.seed ^ splitmix(epoch as u64 + 1),
        )));
        order
    }

    fn half_loss(&self, samples: &[&TrainingSample], seed: u64) -> (f32, LossParts, GradStore) {
        let batch = Batch::new(&self.model.config, samples).with_normalisation(&self.normalisation);
        let ctx = ForwardCtx::train(self.model.config.dropout, seed);
        let l = loss(&self.model, &batch, &ctx);
        let parts = LossParts {
            trajectory: l.trajectory,
            manoeuvre: l.manoeuvre,
        };
        (l.total.item(), parts, l.total.backward())
    }

    /// One optimiser step on `samples`; returns the mean loss. A non-finite loss or gradient
    /// leaves the weights untouched and returns [`NnError::Diverged`].
    pub fn train_step(&mut self, samples: &[&TrainingSample]) -> Result<f32, NnError> {
        self.train_step_parts(samples).map(|(loss, _)| loss)
    }

    /// [`Trainer::train_step`], also returning the batch's loss in its parts.
    pub fn train_step_parts(
        &mut self,
        samples: &[&TrainingSample],
    ) -> Result<(f32, LossParts), NnError> {
        let step = self.adam.step + 1;
        let seed = splitmix(self.train_config.seed ^ splitmix(step.wrapping_mul(0x9E37)));
        let n = samples.len();
        let params = self.model.params();
        let (loss_value, parts, grads, finite): (f32, LossParts, Vec<Option<Tensor>>, Vec<bool>) =
            if self.train_config.threads > 1 && n >= 2 {
                let (a, b) = samples.split_at(n / 2);
                // Each half keeps one core busy on its own: splitting its products and kernels
                // across the pool as well would only add hand-offs and barrier waits.
                let ((la, pa, mut ga), (lb, pb, mut gb)) = rayon::join(
                    || mmntp_tensor::sequential(|| self.half_loss(a, splitmix(seed ^ 1))),
                    || mmntp_tensor::sequential(|| self.half_loss(b, splitmix(seed ^ 2))),
                );
                // Both halves report means: weight them by their sizes for the full-batch mean.
                let (wa, wb) = (a.len() as f32 / n as f32, b.len() as f32 / n as f32);
                let halves: Vec<(Option<Tensor>, Option<Tensor>)> = params
                    .iter()
                    .map(|(_, t)| (ga.remove(t), gb.remove(t)))
                    .collect();
                let (grads, finite) = combine_halves(halves, wa, wb).into_iter().unzip();
                let parts = LossParts {
                    trajectory: pa.trajectory * wa + pb.trajectory * wb,
                    manoeuvre: pa.manoeuvre * wa + pb.manoeuvre * wb,
                };
                (la * wa + lb * wb, parts, grads, finite)
            } else {
                let (l, parts, mut g) = self.half_loss(samples, splitmix(seed ^ 1));
                let grads: Vec<Option<Tensor>> = params.iter().map(|(_, t)| g.remove(t)).collect();
                let finite = grads
                    .par_iter()
                    .map(|g| g.as_ref().is_none_or(|g| all_finite(g.data())))
                    .collect();
                (l, parts, grads, finite)
            };
        let diverged = |what: String| NnError::Diverged {
            epoch: self.state.epoch,
            step,
            what,
        };
        if !loss_value.is_finite() {
            return Err(diverged("loss".into()));
        }
        if let Some(i) = finite.iter().position(|&ok| !ok) {
            return Err(diverged(format!("gradient of {}", params[i].0)));
        }
        drop(params);
        let lr = self.schedule().lr(step);
        let frozen = if self.train_config.freeze.is_empty() {
            Vec::new()
        } else {
            self.frozen()
        };
        self.adam.begin_step();
        let grad_data: Vec<Option<&[f32]>> =
            grads.iter().map(|g| g.as_ref().map(|g| g.data())).collect();
        self.adam
            .update_selected(self.model.params_mut(), &grad_data, &frozen, lr);
        Ok((loss_value, parts))
    }

    fn check_samples(&self, samples: &[TrainingSample]) -> Result<(), NnError> {
        if samples.is_empty() {
            return Err(NnError::Config("no training samples".into()));
        }
        samples
            .iter()
            .enumerate()
            .try_for_each(|(i, s)| s.validate(&self.model.config, i))
    }

    /// Takes the next batch of the seeded epoch walk and trains on it; rolls the epoch over
    /// when it is exhausted. Returns `(epoch, loss, epoch_finished)`.
    fn next_batch(&mut self, samples: &[TrainingSample]) -> Result<(usize, f32, bool), NnError> {
        let bs = self.train_config.batch_size;
        let batches = samples.len().div_ceil(bs);
        let epoch = self.state.epoch;
        let order = self.epoch_order(samples.len(), epoch);
        let k = self.state.batch_in_epoch;
        let chosen: Vec<&TrainingSample> = order[k * bs..((k + 1) * bs).min(samples.len())]
            .iter()
            .map(|&i| &samples[i])
            .collect();
        let (loss, parts) = self.train_step_parts(&chosen)?;
        self.state.batch_in_epoch += 1;
        self.state.epoch_loss_sum += loss as f64;
        self.state.epoch_batches += 1;
        self.state.epoch_parts_sum.add(parts);
        Ok((epoch, loss, self.state.batch_in_epoch == batches))
    }

    /// `steps` optimiser steps along the seeded epoch walk, without validation.
    pub fn run_steps(
        &mut self,
        samples: &[TrainingSample],
        steps: u64,
        progress: &mut dyn FnMut(TrainEvent),
    ) -> Result<(), NnError> {
        self.check_samples(samples)?;
        for _ in 0..steps {
            let (epoch, loss, finished) = self.next_batch(samples)?;
            progress(TrainEvent::Step {
                epoch,
                step: self.adam.step,
                loss,
            });
            if finished {
                self.finish_epoch();
            }
        }
        Ok(())
    }

    fn finish_epoch(&mut self) {
        self.state.epoch += 1;
        self.state.batch_in_epoch = 0;
        self.state.epoch_loss_sum = 0.0;
        self.state.epoch_batches = 0;
        self.state.epoch_parts_sum = LossPartSums::default();
    }

    /// Trains until `epochs` or the patience runs out, validating after every epoch. With an
    /// `out_dir`, keeps `best.safetensors` (best validation) and, after every epoch,
    /// `last.safetensors` plus the resume state `last.train.safetensors`.
    pub fn fit(
        &mut self,
        train: &[TrainingSample],
        val: &[TrainingSample],
        progress: &mut dyn FnMut(TrainEvent),
    ) -> Result<FitReport, NnError> {
        self.check_samples(train)?;
        val.iter()
            .enumerate()
            .try_for_each(|(i, s)| s.validate(&self.model.config, i))?;
        let mut stopped_early = false;
        while self.state.epoch < self.train_config.epochs && !self.steps_exhausted() {
            if self.state.epochs_since_best >= self.train_config.patience
                && self.state.best_val.is_some()
            {
                stopped_early = true;
                break;
            }
            loop {
                let (epoch, loss, finished) = self.next_batch(train)?;
                progress(TrainEvent::Step {
                    epoch,
                    step: self.adam.step,
                    loss,
                });
                if finished || self.steps_exhausted() {
                    break;
                }
            }
            let epoch = self.state.epoch;
            let train_loss =
                (self.state.epoch_loss_sum / self.state.epoch_batches.max(1) as f64) as f32;
            let validated = epoch >= self.train_config.skip_validation_epochs;
            let val_rmse = if val.is_empty() || !validated {
                f32::NAN
            } else {
                self.validate(val)?
            };
            progress(TrainEvent::Epoch {
                epoch,
                train_loss,
                train_parts: self.state.epoch_parts_sum.means(),
                val_min_rmse_5s: val_rmse,
            });
            let improved = validated && self.record_validation(epoch, val_rmse);
            self.finish_epoch();
            self.save_checkpoints(improved)?;
        }
        Ok(FitReport {
            epochs: self.state.epoch,
            steps: self.adam.step,
            best: self.state.best_val.zip(self.state.best_epoch),
            stopped_early,
        })
    }

    /// Counts a validation of `epoch` towards the best score and the patience; whether it is
    /// the best so far.
    fn record_validation(&mut self, epoch: usize, val_rmse: f32) -> bool {
        let improved = val_rmse.is_finite() && self.state.best_val.is_none_or(|b| val_rmse < b);
        if improved {
            self.state.best_val = Some(val_rmse);
            self.state.best_epoch = Some(epoch);
            self.state.epochs_since_best = 0;
        } else {
            self.state.epochs_since_best += 1;
        }
        improved
    }

    /// With an `out_dir`: `best.safetensors` if `improved`, and always `last.safetensors` and
    /// the resume state.
    fn save_checkpoints(&self, improved: bool) -> Result<(), NnError> {
        let Some(dir) = self.train_config.out_dir.clone() else {
            return Ok(());
        };
        std::fs::create_dir_all(&dir).map_err(|source| NnError::Io {
            path: dir.clone(),
            source,
        })?;
        let store = self.model.to_store();
        if improved {
            save_checkpoint_with_prior(
                &dir.join(BEST_CHECKPOINT),
                &self.model.config,
                &self.normalisation,
                self.prior.as_deref(),
                &store,
            )?;
        }
        save_checkpoint_with_prior(
            &dir.join(LAST_CHECKPOINT),
            &self.model.config,
            &self.normalisation,
            self.prior.as_deref(),
            &store,
        )?;
        self.save_state(&dir.join(TRAIN_STATE))
    }

    /// Validates the model as it is now, as the last finished epoch, when that epoch was not
    /// validated (a run stopped by its clock or step budget inside `skip_validation_epochs`,
    /// which would otherwise end without a best checkpoint). Returns the score, or `None` when
    /// there is nothing to do (no epoch finished, or the last one was validated, or no
    /// validation windows).
    pub fn validate_now(&mut self, val: &[TrainingSample]) -> Result<Option<f32>, NnError> {
        let Some(epoch) = self.state.epoch.checked_sub(1) else {
            return Ok(None);
        };
        if val.is_empty() || epoch >= self.train_config.skip_validation_epochs {
            return Ok(None);
        }
        let val_rmse = self.validate(val)?;
        let improved = self.record_validation(epoch, val_rmse);
        self.save_checkpoints(improved)?;
        Ok(Some(val_rmse))
    }

    /// minRMSE-1 at 5 s in metres (reference convention: squared 2-D errors of the most
    /// probable mode pooled over all samples and all steps up to the horizon, then the root).
    pub fn validate(&self, val: &[TrainingSample]) -> Result<f32, NnError> {
        let predictor =
            Predictor::from_model(&self.model, &self.normalisation, self.train_config.threads);
        min_rmse_1(&predictor, &self.normalisation, val)
    }

    /// Writes weights, Adam moments and the run position atomically.
    pub fn save_state(&self, path: &Path) -> Result<(), NnError> {
        let mut tensors = Vec::new();
        for (i, (name, t)) in self.model.params().into_iter().enumerate() {
            let shape = t.shape().to_vec();
            tensors.push((
                format!("adam.m.{name}"),
                shape.clone(),
                f32_bytes(&self.adam.m[i]),
            ));
            tensors.push((
                format!("adam.v.{name}"),
                shape.clone(),
                f32_bytes(&self.adam.v[i]),
            ));
            tensors.push((name, shape, f32_bytes(t.data())));
        }
        let json = |v: &dyn erased::Json| v.to_json();
        let mut metadata = HashMap::from([
            (CONFIG_KEY.to_string(), self.model.config.to_json()),
            (NORMALISATION_KEY.to_string(), json(&self.normalisation)),
            (TRAIN_CONFIG_KEY.to_string(), json(&self.train_config)),
            (
                STATE_KEY.to_string(),
                json(&StoredState {
                    step: self.adam.step,
                    state: self.state.clone(),
                }),
            ),
        ]);
        if let Some(prior) = &self.prior {
            metadata.insert(checkpoint::PRIOR_KEY.to_string(), prior.clone());
        }
        checkpoint::write_atomically(path, &checkpoint::serialise(&tensors, metadata)?)
    }

    /// Continues a run from [`Self::save_state`]'s file.
    pub fn resume(path: &Path) -> Result<Self, NnError> {
        let bytes = checkpoint::read_file(path)?;
        let (tensors, metadata) = checkpoint::parse(path, &bytes)?;
        let meta = |key: &str| {
            metadata.get(key).ok_or_else(|| NnError::Metadata {
                path: path.to_path_buf(),
                key: key.into(),
                reason: "absent".into(),
            })
        };
        let bad = |key: &str, e: serde_json::Error| NnError::Metadata {
            path: path.to_path_buf(),
            key: key.into(),
            reason: e.to_string(),
        };
        let config: ModelConfig =
            serde_json::from_str(meta(CONFIG_KEY)?).map_err(|e| bad(CONFIG_KEY, e))?;
        let normalisation: Normalisation = serde_json::from_str(meta(NORMALISATION_KEY)?)
            .map_err(|e| bad(NORMALISATION_KEY, e))?;
        let train_config: TrainConfig =
            serde_json::from_str(meta(TRAIN_CONFIG_KEY)?).map_err(|e| bad(TRAIN_CONFIG_KEY, e))?;
        let stored: StoredState =
            serde_json::from_str(meta(STATE_KEY)?).map_err(|e| bad(STATE_KEY, e))?;
        config.validate()?;
        let store = checkpoint::read_params(path, &tensors, &config, &["adam.m.", "adam.v."])?;
        let mut trainer = Self::from_store(&config, normalisation, train_config, &store);
        for (i, p) in store.iter().enumerate() {
            trainer.adam.m[i] =
                checkpoint::read_f32(path, &tensors, &format!("adam.m.{}", p.name), &p.shape)?;
            trainer.adam.v[i] =
                checkpoint::read_f32(path, &tensors, &format!("adam.v.{}", p.name), &p.shape)?;
        }
        trainer.adam.step = stored.step;
        trainer.state = stored.state;
        trainer.prior = metadata.get(checkpoint::PRIOR_KEY).cloned();
        checkpoint::check_prior(&config, trainer.prior.as_deref()).map_err(|reason| {
            NnError::Metadata {
                path: path.to_path_buf(),
                key: checkpoint::PRIOR_KEY.into(),
                reason,
            }
        })?;
        Ok(trainer)
    }
}

/// `wa * a + wb * b` per parameter (either half may lack a gradient), in place in one
/// half's buffer and in parallel over the tensors: the same values as scaling both stores and
/// adding them, in one pass instead of three.
/// `wa a + wb b` per parameter (a missing half counts as zero) and whether every summed
/// value is finite, in one pass over the gradients.
fn combine_halves(
    halves: Vec<(Option<Tensor>, Option<Tensor>)>,
    wa: f32,
    wb: f32,
) -> Vec<(Option<Tensor>, bool)> {
    const CHUNK: usize = 1 << 15;
    halves
        .into_par_iter()
        .map(|pair| match pair {
            (Some(mut a), Some(b)) => {
                let mut finite = true;
                a.update_data(|d| {
                    finite = d
                        .par_chunks_mut(CHUNK)
                        .zip(b.data().par_chunks(CHUNK))
                        .map(|(d, b)| {
                            mmntp_tensor::vectorised(|| {
                                for (x, &y) in d.iter_mut().zip(b) {
                                    *x = *x * wa + y * wb;
                                }
                            });
                            all_finite(d)
                        })
                        .reduce(|| true, |p, q| p && q)
                });
                (Some(a), finite)
            }
            (Some(g), None) => finite_pair(scaled(g, wa)),
            (None, Some(g)) => finite_pair(scaled(g, wb)),
            (None, None) => (None, true),
        })
        .collect()
}

fn finite_pair(g: Tensor) -> (Option<Tensor>, bool) {
    let finite = all_finite(g.data());
    (Some(g), finite)
}

/// Whether every value is finite: `|x| <= f32::MAX` is false for infinities and NaN, and
/// folding it with `&` (no early exit) lets the loop vectorise.
fn all_finite(d: &[f32]) -> bool {
    mmntp_tensor::vectorised(|| d.iter().fold(true, |ok, x| ok & (x.abs() <= f32::MAX)))
}

fn scaled(mut g: Tensor, w: f32) -> Tensor {
    g.update_data(|d| d.iter_mut().for_each(|x| *x *= w));
    g
}

#[derive(Serialize, Deserialize)]
struct StoredState {
    step: u64,
    state: TrainState,
}

mod erased {
    /// JSON of any serialisable value (lets the metadata map take mixed types).
    pub trait Json {
        fn to_json(&self) -> String;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> String {
            serde_json::to_string(self).expect("plain structs serialise")
        }
    }
}

/// minRMSE-1 at the last predicted step (5 s), reference convention, in metres.
#[allow(clippy::needless_range_loop)]
pub fn min_rmse_1(
    predictor: &Predictor,
    norm: &Normalisation,
    samples: &[TrainingSample],
) -> Result<f32, NnError> {
    let c = predictor.config().clone();
    let mut sq = 0.0f64;
    let mut count = 0usize;
    for chunk in samples.chunks(256) {
        let windows: Vec<f32> = chunk
            .iter()
            .flat_map(|s| s.inputs.iter().copied())
            .collect();
        let last: Vec<[f32; 2]> = chunk.iter().map(|s| s.history_last).collect();
        let preds = predictor.predict(&windows, &last)?;
        for (s, p) in chunk.iter().zip(&preds) {
            let best = &p.modes[0];
            let mut truth = [0.0f32; 2];
            for t in 0..c.pred_len {
                for ch in 0..2 {
                    truth[ch] += norm.denormalise_target(ch, s.targets[t * 2 + ch]);
                }
                let e = [
                    best.positions_m[t][0] - truth[0],
                    best.positions_m[t][1] - truth[1],
                ];
                sq += (e[0] * e[0] + e[1] * e[1]) as f64;
                count += 1;
            }
        }
    }
    Ok((sq / count.max(1) as f64).sqrt() as f32)
}
