//! Fast inference (SPEC section 4): the trained weights run on plain slices in eval mode,
//! with no graph, a key/value cache and all modes of all targets decoded as one batch. A test
//! checks it against the autograd forward to 1e-5 (`tests/nn/inference.rs`, 16 configurations).
//!
//! One idea per module:
//!
//! - `plan`: the weights taken from the model's own layers ([`MmntpModel`]: no tensor name
//!   is spelled here) and the folds computed once at load time.
//! - `encoder`: the encoder and the manoeuvre generator, once per target.
//! - `cross`: cross-attention against the fixed memory, folded into per-target tables.
//! - `schedule`: which rows are decoded together at each step, and the two-thread split.
//! - `decoder`: one decoder step of every layer over the rows a step decodes.
//! - [`output`]: the public results, the head's Gaussian and the conversion to metres.
//!
//! Inference does fewer FLOPs than the model, exactly (eval mode has no dropout; only float
//! reassociation differs):
//!
//! 1. The first decoder layer's input is `W_e y + b_e + PE_t` with a 2-wide `y`, so its q/k are
//!    `A y + c[t]` (`A = W_in W_e`, `c[t] = W_in (b_e + PE_t) + b_in`, built at load for every
//!    position) and its values are never formed: the output projection is folded over them,
//!    so the attended output is a product with `2H + tH` rows instead of `d` (`plan`,
//!    `decoder`).
//! 2. Cross-attention against the fixed memory becomes per-target tables: scores
//!    `x G_h + g0_h` with `G_h = Wq_h^T K_h^T`, `g0_h = b_q,h K_h^T` (then the `1/sqrt(d_h)`
//!    scale), output `sum_h P_h U_h + b_o` with `U_h = V_h Wo_h^T`: 120 columns instead of
//!    `d`, no per-step query or output projection. The key side and the value side are built
//!    on separate threads while the manoeuvre generator (one memory-bound 7.7 MB product) runs
//!    beside them (`cross`).
//! 3. Rows with the same memory, first input and manoeuvres before step `t` have the same
//!    decoder state at `t`: each target's modes are sorted by manoeuvre sequence and each such
//!    group is decoded once (all modes share step 0, modes keeping the current manoeuvre share
//!    the steps before their change); a mode leaving its group gets a copy of the group's KV
//!    cache, and the two-thread split of the rows balances these decoded row-steps
//!    (`schedule`).
//!
//! Products with at most 16 rows (every decoder step, one target's encoder and manoeuvre
//! generator) go through `mmntp_tensor::simd::few_rows` instead of faer. [`Decoding::FullPrefix`] keeps an
//! uncached, unshared path for comparison.

mod cross;
mod decoder;
mod encoder;
pub mod output;
mod plan;
mod schedule;
#[cfg(test)]
mod tests;

use faer::Par;

use crate::checkpoint::Checkpoint;
use crate::config::{ModelConfig, Variant};
use crate::manoeuvre::{decode_modes, ManoeuvreVector};
use crate::model::MmntpModel;
use crate::params::ParamStore;
use crate::sample::Normalisation;
use crate::NnError;

pub use output::{check_finite, gaussian_from_head, ModePrediction, Prediction, StepGaussian};
use plan::Plan;

/// How the decoder reuses earlier steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoding {
    /// Keys/values of earlier steps cached; each step processes one token.
    KvCache,
    /// The whole prefix re-run at every step (as the reference code): slow, for checking.
    FullPrefix,
}

/// The model prepared for inference.
pub struct Predictor {
    config: ModelConfig,
    normalisation: Normalisation,
    plan: Plan,
    par: Par,
    threads: usize,
}

impl std::fmt::Debug for Predictor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Predictor")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Predictor {
    /// Prepares a loaded checkpoint. `threads` > 1 lets the matmuls use the rayon pool.
    pub fn new(checkpoint: &Checkpoint, threads: usize) -> Self {
        Self::from_parts(
            &checkpoint.config,
            &checkpoint.normalisation,
            &checkpoint.params,
            threads,
        )
    }

    /// Prepares weights held in a store built for `config` (from [`crate::params::param_specs`]).
    pub fn from_parts(
        config: &ModelConfig,
        normalisation: &Normalisation,
        params: &ParamStore,
        threads: usize,
    ) -> Self {
        Self::from_model(&MmntpModel::new(config, params), normalisation, threads)
    }

    /// Prepares the weights of a built model (the trainer's, for validation).
    pub fn from_model(model: &MmntpModel, normalisation: &Normalisation, threads: usize) -> Self {
        Self {
            config: model.config.clone(),
            normalisation: normalisation.clone(),
            plan: Plan::new(model),
            par: if threads > 1 {
                Par::rayon(threads)
            } else {
                Par::Seq
            },
            threads,
        }
    }

    /// The architecture.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Predicts every target. `windows` holds `B x obs_len x features` normalised inputs
    /// (row-major), `last_displacements` the `B` last observed normalised displacements.
    pub fn predict(
        &self,
        windows: &[f32],
        last_displacements: &[[f32; 2]],
    ) -> Result<Vec<Prediction>, NnError> {
        let predictions = self.predict_with(windows, last_displacements, Decoding::KvCache)?;
        check_finite(&predictions)?;
        Ok(predictions)
    }

    /// [`Self::predict`] with a chosen decoding strategy.
    pub fn predict_with(
        &self,
        windows: &[f32],
        last_displacements: &[[f32; 2]],
        decoding: Decoding,
    ) -> Result<Vec<Prediction>, NnError> {
        let c = &self.config;
        let b = last_displacements.len();
        let per_window = c.obs_len * c.features;
        if windows.len() != b * per_window {
            return Err(NnError::InvalidSample {
                index: 0,
                reason: format!(
                    "{} input values for {b} targets, expected {b} x {} x {}",
                    windows.len(),
                    c.obs_len,
                    c.features
                ),
            });
        }
        if let Some(i) = (0..b).find(|&i| {
            windows[i * per_window..(i + 1) * per_window]
                .iter()
                .chain(&last_displacements[i])
                .any(|v| !v.is_finite())
        }) {
            return Err(NnError::InvalidSample {
                index: i,
                reason: "input holds a non-finite value".into(),
            });
        }
        // No targets, no predictions: the batched kernels below index the first row.
        if b == 0 {
            return Ok(Vec::new());
        }
        let memory = self.encoder_memory(windows, b);
        // The manoeuvre generator (one long, memory-bound product) and the cross-attention
        // tables (compute-bound) only share the memory: on two threads they overlap.
        let (manoeuvre_raw, cross) = self.join(
            || self.manoeuvre_outputs(&memory, b),
            || self.all_cross_tables(&memory, b),
        );
        let n = c.modes;
        let lay_len = c.manoeuvre_outputs();
        // Row r = target r / N, mode r % N.
        let mut rows_modes = Vec::with_capacity(b * n);
        let mut step_manoeuvres = vec![0u8; b * n * c.pred_len];
        for t in 0..b {
            let decoded = decode_modes(c, &manoeuvre_raw[t * lay_len..(t + 1) * lay_len]);
            for (m, mut mode) in decoded.into_iter().enumerate() {
                if c.variant == Variant::Mtp {
                    // MTP: mode n is the trajectory of head n; there is no manoeuvre vector.
                    mode.vector = ManoeuvreVector {
                        types: vec![m as u8; c.type_positions()],
                        change_times: vec![mmntp_vocab::NO_CHANGE; c.change_periods],
                    };
                }
                let r = t * n + m;
                mode.vector
                    .fill_labels(&mut step_manoeuvres[r * c.pred_len..(r + 1) * c.pred_len]);
                rows_modes.push(mode);
            }
        }
        let first: Vec<[f32; 2]> = (0..b * n).map(|r| last_displacements[r / n]).collect();
        let gaussians =
            self.decode_with_tables(&cross, &first, &step_manoeuvres, |r| r / n, decoding);
        let mut out = Vec::with_capacity(b);
        let mut modes_iter = rows_modes.into_iter();
        for t in 0..b {
            let mut modes: Vec<ModePrediction> = (0..n)
                .map(|m| {
                    let r = t * n + m;
                    let dm = modes_iter.next().expect("one decoded mode per row");
                    let g: Vec<StepGaussian> =
                        gaussians[r * c.pred_len..(r + 1) * c.pred_len].to_vec();
                    let (positions_m, sigmas_m, position_covariances_m) =
                        output::to_metres(&self.normalisation, self.config.traj_nll, &g);
                    ModePrediction {
                        mode: m,
                        probability: dm.probability,
                        manoeuvre: dm.vector,
                        step_manoeuvres: step_manoeuvres[r * c.pred_len..(r + 1) * c.pred_len]
                            .to_vec(),
                        gaussians: g,
                        positions_m,
                        sigmas_m,
                        position_covariances_m,
                    }
                })
                .collect();
            modes.sort_by(|a, b| b.probability.total_cmp(&a.probability));
            out.push(Prediction { modes });
        }
        Ok(out)
    }

    /// Encoder (eval mode) and manoeuvre generator: memory `[B*obs_len, d]`, raw manoeuvre
    /// outputs `[B, 12N]`.
    #[cfg(test)]
    pub(crate) fn encode(&self, windows: &[f32], b: usize) -> (Vec<f32>, Vec<f32>) {
        let memory = self.encoder_memory(windows, b);
        let man = self.manoeuvre_outputs(&memory, b);
        (memory, man)
    }

    /// Autoregressive decoding of `first.len()` rows over memory `[B*obs_len, d]`; row `r`
    /// attends to memory `memory_of(r)` and uses head `step_manoeuvres[r * pred_len + t]` at
    /// step `t`. Returns `[rows, pred_len]` Gaussians.
    #[cfg(test)]
    pub(crate) fn decode(
        &self,
        memory: &[f32],
        b: usize,
        first: &[[f32; 2]],
        step_manoeuvres: &[u8],
        memory_of: impl Fn(usize) -> usize + Copy + Send + Sync,
        decoding: Decoding,
    ) -> Vec<StepGaussian> {
        let cross = self.all_cross_tables(memory, b);
        self.decode_with_tables(&cross, first, step_manoeuvres, memory_of, decoding)
    }

    /// `(a(), b())`, on two threads when the predictor has them.
    fn join<A: Send, B: Send>(
        &self,
        a: impl FnOnce() -> A + Send,
        b: impl FnOnce() -> B + Send,
    ) -> (A, B) {
        if self.threads > 1 {
            rayon::join(a, b)
        } else {
            (a(), b())
        }
    }
}
