//! Fast inference: eval mode, no graph, a key/value cache, all modes of all targets decoded
//! as one batch (SPEC section 4).
//!
//! The encoder and the manoeuvre generator run once per target. The decoder runs 25 steps;
//! each step embeds only the newest token, appends its keys/values to a per-layer cache and
//! attends over it, while the cross-attention keys/values of the 15 encoder outputs are
//! computed once per target and shared by its `N` modes.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use crate::checkpoint::Checkpoint;
use crate::config::{ModelConfig, TrajNll, Variant, HEAD_OUTPUTS};
use crate::few_rows::{rows_times_kn, rows_times_nk, NkOperands, FEW_ROWS};
use crate::kernels::{
    add_layer_norm, attention, linear, positional_encoding, relu, AttentionInputs,
};
use crate::manoeuvre::{decode_modes, ManoeuvreVector};
use crate::params::{ParamStore, Prefix, HEAD_NAMES};
use crate::sample::Normalisation;
use crate::NnError;

/// One bivariate Gaussian per step, normalised units:
/// `[mu_lat, mu_long, sigma_lat, sigma_long, rho]`.
pub type StepGaussian = [f32; 5];

/// One mode of one target's prediction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModePrediction {
    /// Index of the mode in the model's output (before sorting).
    pub mode: usize,
    /// Softmax probability.
    pub probability: f32,
    /// The decoded manoeuvre vector (`argmax` types, normalised change times).
    pub manoeuvre: ManoeuvreVector,
    /// The manoeuvre of every predicted step (selects the trajectory head).
    pub step_manoeuvres: Vec<u8>,
    /// Per-step displacement Gaussians in normalised units.
    pub gaussians: Vec<StepGaussian>,
    /// Positions `[lat, long]` in metres relative to the last observed position (road frame):
    /// the cumulative sum of the de-normalised mean displacements.
    pub positions_m: Vec<[f32; 2]>,
    /// Per-step sigmas `[lat, long]` in metres (normalised sigma times the range): of the
    /// step's displacement in the `paper` form, of the position in the `position` form.
    pub sigmas_m: Vec<[f32; 2]>,
    /// The position Gaussian's spread at every step in metres, `[sigma_lat, sigma_long, rho]`:
    /// the `position` form's own sigmas, or in the `paper` form the running sums of the step
    /// Gaussians as if independent (SPEC 5: variances and covariances add).
    #[serde(default)]
    pub position_covariances_m: Vec<[f32; 3]>,
}

/// A non-finite output (probability, change time, Gaussian, position or sigma) is an error
/// naming the target, never a `null` in a file: it comes from weights or inputs far out of
/// range, and no downstream number computed from it would mean anything.
pub fn check_finite(predictions: &[Prediction]) -> Result<(), NnError> {
    for (index, p) in predictions.iter().enumerate() {
        for m in &p.modes {
            let what = if !m.probability.is_finite() {
                Some("mode probability")
            } else if m.manoeuvre.change_times.iter().any(|v| !v.is_finite()) {
                Some("manoeuvre change time")
            } else if m.gaussians.iter().flatten().any(|v| !v.is_finite()) {
                Some("Gaussian parameter")
            } else if m.positions_m.iter().flatten().any(|v| !v.is_finite()) {
                Some("position")
            } else if m.sigmas_m.iter().flatten().any(|v| !v.is_finite()) {
                Some("position sigma")
            } else {
                None
            };
            if let Some(what) = what {
                return Err(NnError::InvalidSample {
                    index,
                    reason: format!(
                        "the model's output is not finite (a {what} of mode {}): the \
                         checkpoint's weights or the inputs are far out of range",
                        m.mode
                    ),
                });
            }
        }
    }
    Ok(())
}

/// One target's prediction: its modes, most probable first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// Modes sorted by decreasing probability (ties keep output order).
    pub modes: Vec<ModePrediction>,
}

/// The JSON record of one target written by `mmntp predict` (and read by the PyTorch
/// parity script): every per-mode list is in the same order, most probable first; `modes`
/// gives each entry's index in the model output. Gaussians and change times are normalised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictionRecord {
    /// Output index of each mode.
    pub modes: Vec<usize>,
    /// Probability of each mode.
    pub mode_probabilities: Vec<f32>,
    /// `N x (C+1)` manoeuvre types.
    pub manoeuvre_types: Vec<Vec<u8>>,
    /// `N x C` normalised change times.
    pub change_times: Vec<Vec<f32>>,
    /// `N x pred_len` per-step manoeuvres.
    pub step_manoeuvres: Vec<Vec<u8>>,
    /// `N x pred_len x 5` Gaussians `[mu_lat, mu_long, sigma_lat, sigma_long, rho]`.
    pub gaussians: Vec<Vec<StepGaussian>>,
    /// `N x pred_len` positions in metres (omitted for raw runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub positions_m: Option<Vec<Vec<[f32; 2]>>>,
    /// `N x pred_len` displacement sigmas in metres (omitted for raw runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigmas_m: Option<Vec<Vec<[f32; 2]>>>,
}

impl PredictionRecord {
    /// The record of `p`; `metres` adds the de-normalised positions and sigmas.
    pub fn new(p: &Prediction, metres: bool) -> Self {
        Self {
            modes: p.modes.iter().map(|m| m.mode).collect(),
            mode_probabilities: p.modes.iter().map(|m| m.probability).collect(),
            manoeuvre_types: p.modes.iter().map(|m| m.manoeuvre.types.clone()).collect(),
            change_times: p
                .modes
                .iter()
                .map(|m| m.manoeuvre.change_times.clone())
                .collect(),
            step_manoeuvres: p.modes.iter().map(|m| m.step_manoeuvres.clone()).collect(),
            gaussians: p.modes.iter().map(|m| m.gaussians.clone()).collect(),
            positions_m: metres.then(|| p.modes.iter().map(|m| m.positions_m.clone()).collect()),
            sigmas_m: metres.then(|| p.modes.iter().map(|m| m.sigmas_m.clone()).collect()),
        }
    }
}

/// How the decoder reuses earlier steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoding {
    /// Keys/values of earlier steps cached; each step processes one token.
    KvCache,
    /// The whole prefix re-run at every step (as the reference code): slow, for checking.
    FullPrefix,
}

struct Lin {
    w: Vec<f32>,
    b: Vec<f32>,
    n_out: usize,
    n_in: usize,
}

impl Lin {
    fn load(p: &ParamStore, pre: &Prefix) -> Self {
        let w = p
            .get(&pre.name("weight"))
            .expect("weight present in a validated store");
        Self {
            w: w.data.clone(),
            b: p.values(&pre.name("bias")).to_vec(),
            n_out: w.shape[0],
            n_in: w.shape[1],
        }
    }
    fn apply(&self, out: &mut [f32], x: &[f32], rows: usize, par: Par) {
        linear(out, x, rows, &self.w, &self.b, self.n_out, self.n_in, par);
    }
}

/// `m [rows, cols]` row-major, transposed to `[cols, rows]` row-major.
fn transposed(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; m.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = m[r * cols + c];
        }
    }
    t
}

struct Norm {
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    fn load(p: &ParamStore, pre: &Prefix) -> Self {
        Self {
            g: p.values(&pre.name("weight")).to_vec(),
            b: p.values(&pre.name("bias")).to_vec(),
        }
    }
}

/// Packed `[3d, d]` projection plus output projection, PyTorch `MultiheadAttention` layout.
struct Attn {
    in_w: Vec<f32>,
    in_b: Vec<f32>,
    out: Lin,
}

impl Attn {
    fn load(p: &ParamStore, pre: &Prefix) -> Self {
        Self {
            in_w: p.values(&pre.name("in_proj_weight")).to_vec(),
            in_b: p.values(&pre.name("in_proj_bias")).to_vec(),
            out: Lin::load(p, &pre.pp("out_proj")),
        }
    }
    /// Rows `[part * d, (part + 1) * d)` of the packed projection (0 = q, 1 = k, 2 = v).
    fn part(&self, part: usize, d: usize) -> (&[f32], &[f32]) {
        (
            &self.in_w[part * d * d..(part + 1) * d * d],
            &self.in_b[part * d..(part + 1) * d],
        )
    }
}

struct EncLayer {
    sa: Attn,
    l1: Lin,
    l2: Lin,
    n1: Norm,
    n2: Norm,
}

struct DecLayer {
    sa: Attn,
    ca: Attn,
    l1: Lin,
    l2: Lin,
    n1: Norm,
    n2: Norm,
    n3: Norm,
}

/// The model prepared for inference.
pub struct Predictor {
    config: ModelConfig,
    normalisation: Normalisation,
    enc_emb: Lin,
    enc: Vec<EncLayer>,
    dec: Vec<DecLayer>,
    fc1: Lin,
    fc2: Lin,
    heads: Vec<Lin>,
    pe: Vec<f32>,
    /// The first decoder layer's packed projection folded into the 2-wide embedding:
    /// `qkv = A y + c[t]` with `A = W_in W_emb` `[3d, 2]` and
    /// `c[t] = W_in (b_emb + pe[t]) + b_in` `[max_len, 3d]`.
    first_qkv_c: Vec<f32>,
    /// `A` as two planes `[2, 3d]` (channel-major), and the decoder embedding's weight as
    /// `[2, d]`: the per-step loops then run over contiguous rows.
    first_qkv_a_t: Vec<f32>,
    emb_t: Vec<f32>,
    /// `b_emb + pe[t]`, `[max_len, d]`.
    emb_shift: Vec<f32>,
    /// The first layer's self-attention output projection folded over the values: with
    /// `v_s = A_v y_s + c_v[s]`,
    /// `out = sum_{h,s} a[h,s] Wo_h c_v[s,h] + sum_h Wo_h A_v,h ybar_h + b_o`,
    /// `ybar_h = sum_s a[h,s] y_s`. Rows: `2 H` of `Wo_h A_v,h` (row `2 h + channel`),
    /// then `H * pred_len` of `Wo_h c_v[s,h]` (row `2 H + s H + h`, position-major, so that
    /// the first `t` steps only need the first `2 H + t H` rows); `[2 H + H * pred_len, d]`,
    /// kept transposed (`[d, 2 H + H * pred_len]`: the few-row kernel's weight layout, each
    /// output's row starting with the columns every step uses).
    first_out_t: Vec<f32>,
    par: Par,
    threads: usize,
}

/// Cross-attention of one decoder layer folded into per-target tables (the memory is fixed):
/// `score[h, s] = x . G[h, s] + g0[h, s]` with `G[h, s] = Wq_h^T K[s, h]`, and the attended
/// output projected `sum_{h,s} a[h, s] U[h, s] + b_o` with `U[h, s] = Wo_h V[s, h]`.
struct CrossTables {
    /// `G` per target, `[B, H * S, d]`.
    g: Vec<f32>,
    /// `[B, H * S]`.
    g0: Vec<f32>,
    /// `[B, H * S, d]`.
    u: Vec<f32>,
    /// Output-projection bias `[d]`.
    bo: Vec<f32>,
}

impl std::fmt::Debug for Predictor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Predictor")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

/// Scratch buffers of one decoder run, allocated once per call.
struct DecoderScratch {
    x: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    tmp: Vec<f32>,
    hidden: Vec<f32>,
    scores: Vec<f32>,
    /// Decoder inputs seen so far, `[rows, pred_len, 2]`.
    y_cache: Vec<f32>,
    /// First-layer attention features `[tokens, H * pred_len + 2 H]`.
    features: Vec<f32>,
    cache_k: Vec<Vec<f32>>,
    cache_v: Vec<Vec<f32>>,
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
        let root = Prefix::root();
        let enc = (0..config.layers)
            .map(|i| {
                let l = root.pp("transformer_encoder").pp("layers").pp(i);
                EncLayer {
                    sa: Attn::load(params, &l.pp("self_attn")),
                    l1: Lin::load(params, &l.pp("linear1")),
                    l2: Lin::load(params, &l.pp("linear2")),
                    n1: Norm::load(params, &l.pp("norm1")),
                    n2: Norm::load(params, &l.pp("norm2")),
                }
            })
            .collect();
        let mut dec: Vec<DecLayer> = (0..config.layers)
            .map(|i| {
                let l = root.pp("transformer_decoder").pp("layers").pp(i);
                DecLayer {
                    // The first layer's self-attention output is folded into `first_out`
                    // and every layer's cross-attention output into the per-target tables.
                    sa: Attn::load(params, &l.pp("self_attn")),
                    ca: Attn::load(params, &l.pp("multihead_attn")),
                    l1: Lin::load(params, &l.pp("linear1")),
                    l2: Lin::load(params, &l.pp("linear2")),
                    n1: Norm::load(params, &l.pp("norm1")),
                    n2: Norm::load(params, &l.pp("norm2")),
                    n3: Norm::load(params, &l.pp("norm3")),
                }
            })
            .collect();
        let d = config.d_model;
        let max_len = config.obs_len.max(config.pred_len);
        let pe = positional_encoding(max_len, d);
        let dec_emb = Lin::load(params, &root.pp("decoder_embedding"));
        let first: &DecLayer = &dec[0];
        // A^T [2, 3d] = W_emb^T [2, d] W_in^T.
        let emb_t: Vec<f32> = (0..2)
            .flat_map(|c| (0..d).map(move |j| (c, j)))
            .map(|(c, j)| dec_emb.w[j * 2 + c])
            .collect();
        let mut a_t = vec![0.0; 2 * 3 * d];
        linear(
            &mut a_t,
            &emb_t,
            2,
            &first.sa.in_w,
            &vec![0.0; 3 * d],
            3 * d,
            d,
            Par::Seq,
        );
        let first_qkv_a: Vec<f32> = (0..3 * d).flat_map(|o| [a_t[o], a_t[3 * d + o]]).collect();
        let shifted: Vec<f32> = (0..max_len * d).map(|i| pe[i] + dec_emb.b[i % d]).collect();
        let mut first_qkv_c = vec![0.0; max_len * 3 * d];
        linear(
            &mut first_qkv_c,
            &shifted,
            max_len,
            &first.sa.in_w,
            &first.sa.in_b,
            3 * d,
            d,
            Par::Seq,
        );
        let first_out = Self::fold_first_out(config, first, &first_qkv_a, &first_qkv_c);
        let first_out_t = transposed(&first_out, first_out.len() / d, d);
        // Folded into the tables above: the first layer never projects its inputs itself.
        dec[0].sa.in_w = Vec::new();
        Self {
            config: config.clone(),
            normalisation: normalisation.clone(),
            enc_emb: Lin::load(params, &root.pp("encoder_embedding")),
            enc,
            dec,
            first_qkv_c,
            first_qkv_a_t: a_t,
            emb_t,
            emb_shift: shifted,
            first_out_t,
            // 7680 inputs, 7.5 MB: memory-bound for a few targets, where the few-row kernel
            // reads it once for all rows (2-3x faster than faer's matrix-vector path).
            fc1: Lin::load(params, &root.pp("dec_man_fc1")),
            fc2: Lin::load(params, &root.pp("dec_man_fc2")),
            heads: HEAD_NAMES
                .iter()
                .map(|h| Lin::load(params, &root.pp(h)))
                .collect(),
            pe,
            par: if threads > 1 {
                Par::rayon(threads)
            } else {
                Par::Seq
            },
            threads,
        }
    }

    fn fold_first_out(c: &ModelConfig, first: &DecLayer, a: &[f32], cq: &[f32]) -> Vec<f32> {
        let (d, tp, heads, hd) = (c.d_model, c.pred_len, c.heads, c.head_dim());
        let wo = MatRef::from_row_major_slice(&first.sa.out.w, d, d);
        let mut table = vec![0.0; (heads * tp + 2 * heads) * d];
        // c_v [tp, d]: the value part of c at every position; A_v^T [2, d].
        let cv = MatRef::from_row_major_slice_with_stride(&cq[2 * d..], tp, d, 3 * d);
        let av_t: Vec<f32> = (0..2)
            .flat_map(|ch| (0..d).map(move |j| a[(2 * d + j) * 2 + ch]))
            .collect();
        let av_t = MatRef::from_row_major_slice(&av_t, 2, d);
        let (p_rows, q_rows) = table.split_at_mut(2 * heads * d);
        for h in 0..heads {
            let wo_h = wo.subcols(h * hd, hd).transpose();
            // Head h's rows 2H + s H + h for every s, computed contiguously and then spread
            // out (faer 0.24 wrote past the end of a strided destination view here).
            let mut head_rows = vec![0.0f32; tp * d];
            matmul(
                MatMut::from_row_major_slice_mut(&mut head_rows, tp, d),
                Accum::Replace,
                cv.subcols(h * hd, hd),
                wo_h,
                1.0f32,
                Par::Seq,
            );
            for (s_pos, row) in head_rows.chunks_exact(d).enumerate() {
                let dst = (s_pos * heads + h) * d;
                q_rows[dst..dst + d].copy_from_slice(row);
            }
            let dst =
                MatMut::from_row_major_slice_mut(&mut p_rows[h * 2 * d..(h + 1) * 2 * d], 2, d);
            matmul(
                dst,
                Accum::Replace,
                av_t.subcols(h * hd, hd),
                wo_h,
                1.0f32,
                Par::Seq,
            );
        }
        table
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
                        change_times: vec![-1.0; c.change_periods],
                    };
                }
                let r = t * n + m;
                mode.vector.fill_per_step(
                    c,
                    &mut step_manoeuvres[r * c.pred_len..(r + 1) * c.pred_len],
                );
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
                    let (positions_m, sigmas_m, position_covariances_m) = self.to_metres(&g);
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

    /// Positions, per-step sigmas and position spreads in metres (see [`ModePrediction`]).
    #[allow(clippy::needless_range_loop, clippy::type_complexity)]
    fn to_metres(&self, g: &[StepGaussian]) -> (Vec<[f32; 2]>, Vec<[f32; 2]>, Vec<[f32; 3]>) {
        let norm = &self.normalisation;
        let mut pos = [0.0f32; 2];
        let mut positions = Vec::with_capacity(g.len());
        let mut sigmas = Vec::with_capacity(g.len());
        let mut spreads = Vec::with_capacity(g.len());
        // Running variances and covariance (paper form), in f64.
        let (mut var_lat, mut var_long, mut cov) = (0.0f64, 0.0f64, 0.0f64);
        for s in g {
            for ch in 0..2 {
                pos[ch] += norm.denormalise_target(ch, s[ch]);
            }
            positions.push(pos);
            let sigma = [s[2] * norm.target_range(0), s[3] * norm.target_range(1)];
            sigmas.push(sigma);
            spreads.push(match self.config.traj_nll {
                TrajNll::Position => [sigma[0], sigma[1], s[4]],
                TrajNll::Paper => {
                    let (a, b) = (sigma[0] as f64, sigma[1] as f64);
                    var_lat += a * a;
                    var_long += b * b;
                    cov += s[4] as f64 * a * b;
                    let (sa, sb) = (var_lat.sqrt(), var_long.sqrt());
                    let rho = if sa > 0.0 && sb > 0.0 {
                        cov / (sa * sb)
                    } else {
                        0.0
                    };
                    [sa as f32, sb as f32, rho as f32]
                }
            });
        }
        (positions, sigmas, spreads)
    }

    /// Encoder (eval mode) and manoeuvre generator: memory `[B*obs_len, d]`, raw manoeuvre
    /// outputs `[B, 12N]`.
    #[cfg(test)]
    pub(crate) fn encode(&self, windows: &[f32], b: usize) -> (Vec<f32>, Vec<f32>) {
        let memory = self.encoder_memory(windows, b);
        let man = self.manoeuvre_outputs(&memory, b);
        (memory, man)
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

    /// The encoder (eval mode): memory `[B*obs_len, d]`.
    fn encoder_memory(&self, windows: &[f32], b: usize) -> Vec<f32> {
        let c = &self.config;
        let (d, t) = (c.d_model, c.obs_len);
        let rows = b * t;
        let mut x = vec![0.0; rows * d];
        self.enc_emb.apply(&mut x, windows, rows, self.par);
        for (i, row) in x.chunks_exact_mut(d).enumerate() {
            let p = &self.pe[(i % t) * d..(i % t + 1) * d];
            for (v, pe) in row.iter_mut().zip(p) {
                *v += pe;
            }
        }
        let mut qkv = vec![0.0; rows * 3 * d];
        let mut att = vec![0.0; rows * d];
        let mut tmp = vec![0.0; rows * d];
        let mut hidden = vec![0.0; rows * c.ff];
        let mut scores = vec![0.0; t];
        for layer in &self.enc {
            linear(
                &mut qkv,
                &x,
                rows,
                &layer.sa.in_w,
                &layer.sa.in_b,
                3 * d,
                d,
                self.par,
            );
            let inp = AttentionInputs {
                q: &qkv,
                q_stride: 3 * d,
                k: &qkv[d..],
                v: &qkv[2 * d..],
                kv_stride: 3 * d,
                kv_len: t,
            };
            attention(
                &mut att,
                &inp,
                b,
                t,
                0,
                false,
                |r| r,
                c.heads,
                c.head_dim(),
                &mut scores,
            );
            layer.sa.out.apply(&mut tmp, &att, rows, self.par);
            add_layer_norm(&mut x, &tmp, &layer.n1.g, &layer.n1.b, d, c.layer_norm_eps);
            layer.l1.apply(&mut hidden, &x, rows, self.par);
            relu(&mut hidden);
            layer.l2.apply(&mut tmp, &hidden, rows, self.par);
            add_layer_norm(&mut x, &tmp, &layer.n2.g, &layer.n2.b, d, c.layer_norm_eps);
        }
        x
    }

    /// The manoeuvre generator on the flattened memory: raw outputs `[B, 12N]`. Runs beside
    /// the cross-attention tables, so its products stay on one thread.
    fn manoeuvre_outputs(&self, memory: &[f32], b: usize) -> Vec<f32> {
        let c = &self.config;
        let par = if self.threads > 1 { Par::Seq } else { self.par };
        let mut h = vec![0.0; b * c.man_hidden];
        self.fc1.apply(&mut h, memory, b, par);
        relu(&mut h);
        let mut man = vec![0.0; b * self.fc2.n_out];
        self.fc2.apply(&mut man, &h, b, par);
        man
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

    /// Cross-attention tables of the memory: once per target and layer.
    fn all_cross_tables(&self, memory: &[f32], b: usize) -> Vec<CrossTables> {
        self.dec
            .iter()
            .map(|layer| self.cross_tables(layer, memory, b))
            .collect()
    }

    /// [`Self::decode`] with the memory's cross-attention tables already built.
    ///
    /// Rows with the same memory, first input and manoeuvres before step `t` have the same
    /// decoder state at step `t` (each fed-back mean comes from the same state through the
    /// same head), so with the KV cache each such group is decoded once: all modes of a
    /// target share step 0, and modes that keep the current manoeuvre share the steps before
    /// they change. Each target's rows are sorted by their manoeuvre sequence so that every
    /// group is a run of adjacent rows.
    fn decode_with_tables(
        &self,
        cross: &[CrossTables],
        first: &[[f32; 2]],
        step_manoeuvres: &[u8],
        memory_of: impl Fn(usize) -> usize + Copy + Send + Sync,
        decoding: Decoding,
    ) -> Vec<StepGaussian> {
        let tp = self.config.pred_len;
        let rows = first.len();
        let manoeuvres = |r: usize| &step_manoeuvres[r * tp..(r + 1) * tp];
        let mut order: Vec<usize> = (0..rows).collect();
        if decoding == Decoding::KvCache {
            order.sort_by(|&a, &b| {
                (memory_of(a), first[a][0].to_bits(), first[a][1].to_bits())
                    .cmp(&(memory_of(b), first[b][0].to_bits(), first[b][1].to_bits()))
                    .then_with(|| manoeuvres(a).cmp(manoeuvres(b)))
            });
        }
        let memories: Vec<usize> = order.iter().map(|&r| memory_of(r)).collect();
        let firsts: Vec<[f32; 2]> = order.iter().map(|&r| first[r]).collect();
        let sorted_manoeuvres: Vec<u8> =
            order.iter().flat_map(|&r| manoeuvres(r)).copied().collect();
        // parts[i]: the first step at which sorted rows i - 1 and i are decoded apart (a row
        // whose manoeuvres first differ at step j gets a different input at step j + 1; in
        // the position form the inputs never differ).
        let parts: Vec<usize> = (0..rows)
            .map(|i| {
                let (a, b) = (i.wrapping_sub(1), i);
                if i == 0
                    || decoding == Decoding::FullPrefix
                    || memories[a] != memories[b]
                    || firsts[a].map(f32::to_bits) != firsts[b].map(f32::to_bits)
                {
                    return 0;
                }
                if self.config.traj_nll == TrajNll::Position {
                    // Every input is the first: the rows never part.
                    return tp;
                }
                let (ma, mb) = (
                    &sorted_manoeuvres[a * tp..b * tp],
                    &sorted_manoeuvres[b * tp..],
                );
                ma.iter()
                    .zip(mb)
                    .position(|(x, y)| x != y)
                    .map_or(tp, |j| j + 1)
            })
            .collect();
        let sorted = if self.threads > 1 && rows >= 2 {
            // Two threads, each decoding a fixed range of rows: the result cannot depend on
            // timing. The split balances the decoded row-steps: a range's first row costs
            // `tp`, each further row `tp - parts[i]`.
            let mut prefix = vec![0usize; rows];
            for i in 1..rows {
                prefix[i] = prefix[i - 1] + tp - parts[i];
            }
            let cost = |lo: usize, hi: usize| tp + prefix[hi - 1] - prefix[lo];
            let split = (1..rows)
                .min_by_key(|&m| cost(0, m).max(cost(m, rows)))
                .expect("at least two rows");
            let (a, b) = rayon::join(
                || {
                    self.decode_rows(
                        cross,
                        &firsts[..split],
                        &sorted_manoeuvres[..split * tp],
                        &parts[..split],
                        |r| memories[r],
                        decoding,
                        Par::Seq,
                    )
                },
                || {
                    self.decode_rows(
                        cross,
                        &firsts[split..],
                        &sorted_manoeuvres[split * tp..],
                        &parts[split..],
                        |r| memories[r + split],
                        decoding,
                        Par::Seq,
                    )
                },
            );
            a.into_iter().chain(b).collect()
        } else {
            self.decode_rows(
                cross,
                &firsts,
                &sorted_manoeuvres,
                &parts,
                |r| memories[r],
                decoding,
                self.par,
            )
        };
        let mut out = vec![[0.0f32; 5]; rows * tp];
        for (k, &r) in order.iter().enumerate() {
            out[r * tp..(r + 1) * tp].copy_from_slice(&sorted[k * tp..(k + 1) * tp]);
        }
        out
    }

    /// Decodes `first.len()` rows; row `r` joins the group of row `r - 1` until step
    /// `parts[r]` (the first row of a range always leads its own group).
    #[allow(clippy::too_many_arguments)]
    fn decode_rows(
        &self,
        cross: &[CrossTables],
        first: &[[f32; 2]],
        step_manoeuvres: &[u8],
        parts: &[usize],
        memory_of: impl Fn(usize) -> usize + Copy + Send + Sync,
        decoding: Decoding,
        par: Par,
    ) -> Vec<StepGaussian> {
        let c = &self.config;
        let (d, tp, to) = (c.d_model, c.pred_len, c.obs_len);
        let rows = first.len();
        let max_tokens = match decoding {
            Decoding::KvCache => rows,
            Decoding::FullPrefix => rows * tp,
        };
        let mut s = DecoderScratch {
            x: vec![0.0; max_tokens * d],
            qkv: vec![0.0; max_tokens * 3 * d],
            att: vec![0.0; max_tokens * d],
            tmp: vec![0.0; max_tokens * d],
            hidden: vec![0.0; max_tokens * c.ff],
            scores: vec![0.0; (tp.max(to)).max(max_tokens * c.heads * to)],
            y_cache: vec![0.0; rows * tp * 2],
            features: vec![0.0; max_tokens * c.heads * (tp + 2)],
            cache_k: vec![vec![0.0; rows * tp * d]; self.dec.len()],
            cache_v: vec![vec![0.0; rows * tp * d]; self.dec.len()],
        };
        // Decoder inputs of every row and step: the first is given, the rest fed back.
        let mut tokens = vec![0.0f32; rows * tp * 2];
        for (r, f) in first.iter().enumerate() {
            tokens[r * tp * 2..r * tp * 2 + 2].copy_from_slice(f);
        }
        let mut out = vec![[0.0f32; 5]; rows * tp];
        let mut input = vec![0.0f32; max_tokens * 2];
        let mut head_out = [0.0f32; HEAD_OUTPUTS];
        // `leaders`: the rows decoded at this step; `leader[r]`: the group row `r` is in;
        // `slot[r]`: that leader's index in `leaders`.
        let mut leaders: Vec<usize> = Vec::with_capacity(rows);
        let mut leader = vec![0usize; rows];
        let mut slot = vec![0usize; rows];
        for t in 0..tp {
            let (t0, tq) = match decoding {
                Decoding::KvCache => (t, 1),
                Decoding::FullPrefix => (0, t + 1),
            };
            leaders.clear();
            for r in 0..rows {
                if r == 0 || parts[r] <= t {
                    if r > 0 && parts[r] == t && t > 0 {
                        // Leaving its group: until now the group's leader held its cache.
                        let from = leader[r];
                        let span = |row: usize, w: usize| row * tp * w..(row * tp + t) * w;
                        for cache in s.cache_k.iter_mut().chain(s.cache_v.iter_mut()) {
                            cache.copy_within(span(from, d), r * tp * d);
                        }
                        s.y_cache.copy_within(span(from, 2), r * tp * 2);
                    }
                    leader[r] = r;
                    leaders.push(r);
                } else {
                    leader[r] = leader[r - 1];
                }
                slot[r] = leaders.len() - 1;
            }
            for (k, &r) in leaders.iter().enumerate() {
                for i in 0..tq {
                    let src = (r * tp + t0 + i) * 2;
                    input[(k * tq + i) * 2..(k * tq + i) * 2 + 2]
                        .copy_from_slice(&tokens[src..src + 2]);
                }
            }
            self.decoder_layers(&mut s, &input, cross, &leaders, t0, tq, memory_of, par);
            for r in 0..rows {
                let man = step_manoeuvres[r * tp + t] as usize;
                let k = slot[r];
                let last = &s.x[(k * tq + tq - 1) * d..(k * tq + tq) * d];
                let head = &self.heads[man];
                for (o, v) in head_out.iter_mut().enumerate() {
                    *v = crate::kernels::dot(&head.w[o * d..(o + 1) * d], last) + head.b[o];
                }
                let mut g = gaussian_from_head(&head_out);
                let here = (r * tp + t) * 2;
                if c.cv_residual {
                    // The mean is an offset from this step's input.
                    g[0] += tokens[here];
                    g[1] += tokens[here + 1];
                }
                out[r * tp + t] = g;
                if t + 1 < tp {
                    // Paper: feed back the mean; position form: every input is the first.
                    let next = match c.traj_nll {
                        TrajNll::Paper => [g[0], g[1]],
                        TrajNll::Position => [tokens[here], tokens[here + 1]],
                    };
                    tokens[here + 2..here + 4].copy_from_slice(&next);
                }
            }
        }
        out
    }

    /// Folds one layer's cross-attention projections into per-target tables.
    fn cross_tables(&self, layer: &DecLayer, memory: &[f32], b: usize) -> CrossTables {
        let c = &self.config;
        let (d, s_len, heads, hd) = (c.d_model, c.obs_len, c.heads, c.head_dim());
        let hs = heads * s_len;
        let (wq, bq) = layer.ca.part(0, d);
        let (wk, bk) = layer.ca.part(1, d);
        let (wv, bv) = layer.ca.part(2, d);
        let wo = MatRef::from_row_major_slice(&layer.ca.out.w, d, d);
        // The score side (keys, G, g0) and the output side (values, U) are independent: one
        // per thread, each with sequential products.
        let par = if self.threads > 1 { Par::Seq } else { self.par };
        let score_side = || {
            let mut k = vec![0.0; b * s_len * d];
            linear(&mut k, memory, b * s_len, wk, bk, d, d, par);
            let mut g = vec![0.0; hs * d];
            let mut gs = Vec::with_capacity(b * hs * d);
            let mut g0 = vec![0.0; b * hs];
            for t in 0..b {
                let kt = &k[t * s_len * d..(t + 1) * s_len * d];
                let k_mat = MatRef::from_row_major_slice(kt, s_len, d);
                for h in 0..heads {
                    // G_h [S, d] = K[:, h] [S, hd] x Wq[h rows] [hd, d].
                    let wq_h =
                        MatRef::from_row_major_slice(&wq[h * hd * d..(h + 1) * hd * d], hd, d);
                    let rows = h * s_len * d..(h + 1) * s_len * d;
                    matmul(
                        MatMut::from_row_major_slice_mut(&mut g[rows], s_len, d),
                        Accum::Replace,
                        k_mat.subcols(h * hd, hd),
                        wq_h,
                        1.0f32,
                        Par::Seq,
                    );
                    for (s, key) in kt.chunks_exact(d).enumerate() {
                        g0[t * hs + h * s_len + s] =
                            crate::kernels::dot(&bq[h * hd..(h + 1) * hd], &key[h * hd..][..hd]);
                    }
                }
                gs.extend_from_slice(&g);
            }
            (gs, g0)
        };
        let output_side = || {
            let mut v = vec![0.0; b * s_len * d];
            linear(&mut v, memory, b * s_len, wv, bv, d, d, par);
            let mut u = vec![0.0; b * hs * d];
            for t in 0..b {
                let vt =
                    MatRef::from_row_major_slice(&v[t * s_len * d..(t + 1) * s_len * d], s_len, d);
                for h in 0..heads {
                    // U_h [S, d] = V[:, h] [S, hd] x Wo[:, h]^T [hd, d].
                    let rows = (t * hs + h * s_len) * d..(t * hs + (h + 1) * s_len) * d;
                    matmul(
                        MatMut::from_row_major_slice_mut(&mut u[rows], s_len, d),
                        Accum::Replace,
                        vt.subcols(h * hd, hd),
                        wo.subcols(h * hd, hd).transpose(),
                        1.0f32,
                        Par::Seq,
                    );
                }
            }
            u
        };
        let ((g, g0), u) = self.join(score_side, output_side);
        CrossTables {
            g,
            g0,
            u,
            bo: layer.ca.out.b.clone(),
        }
    }

    /// Cross-attention of `rows x tq` tokens `x` through the folded tables into `out`
    /// (output projection and its bias included). Rows sharing a memory must be adjacent.
    #[allow(clippy::too_many_arguments)]
    fn cross_attend(
        &self,
        out: &mut [f32],
        x: &[f32],
        scores: &mut [f32],
        tables: &CrossTables,
        rows: usize,
        tq: usize,
        memory_of: impl Fn(usize) -> usize,
        par: Par,
    ) {
        let c = &self.config;
        let (d, s_len, heads) = (c.d_model, c.obs_len, c.heads);
        let hs = heads * s_len;
        let scale = 1.0 / (c.head_dim() as f32).sqrt();
        let bo = &tables.bo;
        let mut r0 = 0;
        while r0 < rows {
            let t = memory_of(r0);
            let mut r1 = r0 + 1;
            while r1 < rows && memory_of(r1) == t {
                r1 += 1;
            }
            let n = (r1 - r0) * tq;
            let xs = &x[r0 * tq * d..r1 * tq * d];
            let g = &tables.g[t * hs * d..(t + 1) * hs * d];
            let sc = &mut scores[..n * hs];
            if n <= FEW_ROWS {
                let operands = NkOperands {
                    x: xs,
                    x_stride: d,
                    w: g,
                    w_stride: d,
                    n_in: d,
                };
                rows_times_nk(sc, n, hs, operands, None);
            } else {
                matmul(
                    MatMut::from_row_major_slice_mut(sc, n, hs),
                    Accum::Replace,
                    MatRef::from_row_major_slice(xs, n, d),
                    MatRef::from_row_major_slice(g, hs, d).transpose(),
                    1.0f32,
                    par,
                );
            }
            let g0 = &tables.g0[t * hs..(t + 1) * hs];
            for row in sc.chunks_exact_mut(hs) {
                for (head, z) in row.chunks_exact_mut(s_len).zip(g0.chunks_exact(s_len)) {
                    let mut max = f32::NEG_INFINITY;
                    for (v, z0) in head.iter_mut().zip(z) {
                        *v = (*v + z0) * scale;
                        max = max.max(*v);
                    }
                    let mut total = 0.0;
                    for v in head.iter_mut() {
                        *v = (*v - max).exp();
                        total += *v;
                    }
                    for v in head.iter_mut() {
                        *v /= total;
                    }
                }
            }
            let u = &tables.u[t * hs * d..(t + 1) * hs * d];
            let dst = &mut out[r0 * tq * d..r1 * tq * d];
            if n <= FEW_ROWS {
                rows_times_kn(dst, sc, hs, n, u, hs, d, Some(bo));
            } else {
                matmul(
                    MatMut::from_row_major_slice_mut(dst, n, d),
                    Accum::Replace,
                    MatRef::from_row_major_slice(sc, n, hs),
                    MatRef::from_row_major_slice(u, hs, d),
                    1.0f32,
                    par,
                );
                for row in dst.chunks_exact_mut(d) {
                    for (v, b) in row.iter_mut().zip(bo) {
                        *v += b;
                    }
                }
            }
            r0 = r1;
        }
    }

    /// Causal self-attention of the first decoder layer through [`Self::first_out`]: the
    /// attention weights and the weighted inputs `ybar` replace the `d`-wide attended values,
    /// so the output projection is a `[H * (pred_len + 2), d]` product. Result in `out`.
    #[allow(clippy::too_many_arguments)]
    fn first_self_attention(
        &self,
        qkv: &[f32],
        cache_k: &[f32],
        y_cache: &[f32],
        features: &mut [f32],
        out: &mut [f32],
        rows: &[usize],
        tq: usize,
        t0: usize,
        par: Par,
    ) {
        let c = &self.config;
        let (d, tp, heads, hd) = (c.d_model, c.pred_len, c.heads, c.head_dim());
        let width = heads * (tp + 2);
        let scale = 1.0 / (hd as f32).sqrt();
        let n_tok = rows.len() * tq;
        // No token of this call sees a key past position t0 + tq - 1: the feature columns from
        // `used` on are zero for all of them, so the product skips them and their table rows.
        let used = 2 * heads + (t0 + tq) * heads;
        for (r, &row) in rows.iter().enumerate() {
            for i in 0..tq {
                let tok = r * tq + i;
                let n_keys = t0 + i + 1;
                let q = &qkv[tok * 3 * d..tok * 3 * d + d];
                let f = &mut features[tok * width..tok * width + used];
                f.fill(0.0);
                let (ybar_cols, weight_cols) = f.split_at_mut(2 * heads);
                for h in 0..heads {
                    // Head h's weight of key sk sits at column sk H + h.
                    let mut max = f32::NEG_INFINITY;
                    for sk in 0..n_keys {
                        let k = &cache_k[(row * tp + sk) * d + h * hd..][..hd];
                        let w = crate::kernels::dot(&q[h * hd..(h + 1) * hd], k) * scale;
                        weight_cols[sk * heads + h] = w;
                        max = max.max(w);
                    }
                    let mut total = 0.0;
                    for sk in 0..n_keys {
                        let w = &mut weight_cols[sk * heads + h];
                        *w = (*w - max).exp();
                        total += *w;
                    }
                    let mut ybar = [0.0f32; 2];
                    for sk in 0..n_keys {
                        let w = &mut weight_cols[sk * heads + h];
                        *w /= total;
                        ybar[0] += *w * y_cache[(row * tp + sk) * 2];
                        ybar[1] += *w * y_cache[(row * tp + sk) * 2 + 1];
                    }
                    ybar_cols[2 * h] = ybar[0];
                    ybar_cols[2 * h + 1] = ybar[1];
                }
            }
        }
        let bo = &self.dec[0].sa.out.b;
        let out = &mut out[..n_tok * d];
        if n_tok <= FEW_ROWS {
            let operands = NkOperands {
                x: features,
                x_stride: width,
                w: &self.first_out_t,
                w_stride: width,
                n_in: used,
            };
            rows_times_nk(out, n_tok, d, operands, Some(bo));
            return;
        }
        let lhs =
            MatRef::from_row_major_slice(&features[..n_tok * width], n_tok, width).subcols(0, used);
        let rhs = MatRef::from_row_major_slice(&self.first_out_t, d, width)
            .subcols(0, used)
            .transpose();
        matmul(
            MatMut::from_row_major_slice_mut(out, n_tok, d),
            Accum::Replace,
            lhs,
            rhs,
            1.0f32,
            par,
        );
        for row in out.chunks_exact_mut(d) {
            for (v, b) in row.iter_mut().zip(bo) {
                *v += b;
            }
        }
    }

    /// Runs every decoder layer on `rows.len() x tq` new tokens at positions `t0..t0+tq`,
    /// token row `i` being decoder row `rows[i]` (whose keys, values and inputs the caches
    /// hold); writes their keys/values into the cache and leaves the result in `s.x`.
    #[allow(clippy::too_many_arguments)]
    fn decoder_layers(
        &self,
        s: &mut DecoderScratch,
        input: &[f32],
        cross: &[CrossTables],
        rows: &[usize],
        t0: usize,
        tq: usize,
        memory_of: impl Fn(usize) -> usize + Copy,
        par: Par,
    ) {
        let c = &self.config;
        let (d, tp) = (c.d_model, c.pred_len);
        let n_tok = rows.len() * tq;
        let (a0, a1) = self.first_qkv_a_t.split_at(3 * d);
        let (e0, e1) = self.emb_t.split_at(d);
        for (r, &row) in rows.iter().enumerate() {
            for i in 0..tq {
                let tok = r * tq + i;
                let (y0, y1) = (input[tok * 2], input[tok * 2 + 1]);
                let yc = (row * tp + t0 + i) * 2;
                s.y_cache[yc] = y0;
                s.y_cache[yc + 1] = y1;
                let shift = &self.emb_shift[(t0 + i) * d..(t0 + i + 1) * d];
                let x = &mut s.x[tok * d..(tok + 1) * d];
                for (((v, w0), w1), sh) in x.iter_mut().zip(e0).zip(e1).zip(shift) {
                    *v = w0 * y0 + w1 * y1 + sh;
                }
                // The first layer's q and k straight from the 2-wide input (its values are
                // folded into `first_out`).
                let c = &self.first_qkv_c[(t0 + i) * 3 * d..][..2 * d];
                let qk = &mut s.qkv[tok * 3 * d..][..2 * d];
                for (((v, w0), w1), cc) in qk.iter_mut().zip(a0).zip(a1).zip(c) {
                    *v = w0 * y0 + w1 * y1 + cc;
                }
            }
        }
        for (l, layer) in self.dec.iter().enumerate() {
            let x = &mut s.x[..n_tok * d];
            if l > 0 {
                linear(
                    &mut s.qkv,
                    x,
                    n_tok,
                    &layer.sa.in_w,
                    &layer.sa.in_b,
                    3 * d,
                    d,
                    par,
                );
            }
            for (r, &row) in rows.iter().enumerate() {
                for i in 0..tq {
                    let src = &s.qkv[(r * tq + i) * 3 * d..(r * tq + i + 1) * 3 * d];
                    let dst = (row * tp + t0 + i) * d;
                    s.cache_k[l][dst..dst + d].copy_from_slice(&src[d..2 * d]);
                    if l > 0 {
                        s.cache_v[l][dst..dst + d].copy_from_slice(&src[2 * d..]);
                    }
                }
            }
            let inp = AttentionInputs {
                q: &s.qkv,
                q_stride: 3 * d,
                k: &s.cache_k[l],
                v: &s.cache_v[l],
                kv_stride: d,
                kv_len: tp,
            };
            if l == 0 {
                self.first_self_attention(
                    &s.qkv,
                    &s.cache_k[0],
                    &s.y_cache,
                    &mut s.features,
                    &mut s.tmp,
                    rows,
                    tq,
                    t0,
                    par,
                );
            } else {
                attention(
                    &mut s.att,
                    &inp,
                    rows.len(),
                    tq,
                    t0,
                    true,
                    |r| rows[r],
                    c.heads,
                    c.head_dim(),
                    &mut s.scores,
                );
                layer.sa.out.apply(&mut s.tmp, &s.att, n_tok, par);
            }
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n1.g,
                &layer.n1.b,
                d,
                c.layer_norm_eps,
            );

            self.cross_attend(
                &mut s.tmp,
                x,
                &mut s.scores,
                &cross[l],
                rows.len(),
                tq,
                |r| memory_of(rows[r]),
                par,
            );
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n2.g,
                &layer.n2.b,
                d,
                c.layer_norm_eps,
            );

            layer.l1.apply(&mut s.hidden, x, n_tok, par);
            relu(&mut s.hidden[..n_tok * c.ff]);
            layer.l2.apply(&mut s.tmp, &s.hidden, n_tok, par);
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n3.g,
                &layer.n3.b,
                d,
                c.layer_norm_eps,
            );
        }
    }
}

/// The reference's channel order: `mu_lat = r1, mu_long = r0, sigma_lat = exp(r3),
/// sigma_long = exp(r2), rho = tanh(r4)`.
pub fn gaussian_from_head(r: &[f32; HEAD_OUTPUTS]) -> StepGaussian {
    [r[1], r[0], r[3].exp(), r[2].exp(), r[4].tanh()]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> (ModelConfig, ParamStore) {
        let c = ModelConfig {
            d_model: 16,
            heads: 2,
            ff: 12,
            layers: 2,
            man_hidden: 10,
            modes: 3,
            ..ModelConfig::small()
        };
        let p = ParamStore::init(&c, 11);
        (c, p)
    }

    fn inputs(b: usize, c: &ModelConfig) -> (Vec<f32>, Vec<[f32; 2]>) {
        let w = (0..b * c.obs_len * c.features)
            .map(|i| ((i * 37 % 101) as f32) / 101.0)
            .collect();
        let l = (0..b).map(|i| [0.3 + 0.1 * i as f32, 0.6]).collect();
        (w, l)
    }

    fn max_diff(a: &[Prediction], b: &[Prediction]) -> f32 {
        let mut m = 0.0f32;
        for (pa, pb) in a.iter().zip(b) {
            for (ma, mb) in pa.modes.iter().zip(&pb.modes) {
                assert_eq!(ma.mode, mb.mode);
                for (ga, gb) in ma.gaussians.iter().zip(&mb.gaussians) {
                    for k in 0..5 {
                        m = m.max((ga[k] - gb[k]).abs());
                    }
                }
            }
        }
        m
    }

    #[test]
    fn kv_cache_equals_full_prefix_recomputation() {
        let (c, p) = tiny();
        let pred = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1);
        let (w, l) = inputs(2, &c);
        let cached = pred.predict_with(&w, &l, Decoding::KvCache).unwrap();
        let full = pred.predict_with(&w, &l, Decoding::FullPrefix).unwrap();
        let diff = max_diff(&cached, &full);
        assert!(diff < 1e-5, "max difference {diff}");
        assert_eq!(cached[0].modes.len(), 3);
        assert!(cached[0]
            .modes
            .windows(2)
            .all(|m| m[0].probability >= m[1].probability));
    }

    #[test]
    fn two_threads_give_the_same_predictions() {
        let (c, p) = tiny();
        let (w, l) = inputs(3, &c);
        let one = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1)
            .predict(&w, &l)
            .unwrap();
        let two = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 2)
            .predict(&w, &l)
            .unwrap();
        assert!(max_diff(&one, &two) < 1e-6);
    }

    #[test]
    fn batched_modes_and_targets_equal_one_at_a_time() {
        let (c, p) = tiny();
        let pred = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1);
        let (w, l) = inputs(3, &c);
        let (memory, man) = pred.encode(&w, 3);
        let per = c.modes;
        let mut manoeuvres = vec![0u8; 3 * per * c.pred_len];
        for (r, m) in manoeuvres.chunks_exact_mut(c.pred_len).enumerate() {
            // Distinct per-row manoeuvres so that mixing rows up would show.
            for (t, v) in m.iter_mut().enumerate() {
                *v = ((r + t / 9) % 3) as u8;
            }
        }
        let first: Vec<_> = (0..3 * per).map(|r| l[r / per]).collect();
        let together = pred.decode(
            &memory,
            3,
            &first,
            &manoeuvres,
            |r| r / per,
            Decoding::KvCache,
        );
        for r in 0..3 * per {
            let alone = pred.decode(
                &memory,
                3,
                &first[r..r + 1],
                &manoeuvres[r * c.pred_len..(r + 1) * c.pred_len],
                |_| r / per,
                Decoding::KvCache,
            );
            for (a, b) in alone.iter().zip(&together[r * c.pred_len..]) {
                for k in 0..5 {
                    assert!((a[k] - b[k]).abs() < 1e-6, "row {r}: {a:?} vs {b:?}");
                }
            }
        }
        // And the encoder: target 1 alone gives the same manoeuvre output as in the batch.
        let (_, man1) = pred.encode(&w[c.obs_len * c.features..2 * c.obs_len * c.features], 1);
        let lay = c.manoeuvre_outputs();
        for (a, b) in man1.iter().zip(&man[lay..2 * lay]) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn positions_are_cumulative_denormalised_displacements() {
        let (c, p) = tiny();
        let norm = Normalisation {
            target_min: [-1.0, 0.5],
            target_max: [1.0, 4.5],
            ..Normalisation::identity(18)
        };
        let pred = Predictor::from_parts(&c, &norm, &p, 1);
        let (w, l) = inputs(1, &c);
        let out = pred.predict(&w, &l).unwrap();
        let m = &out[0].modes[0];
        // Step 0 lat: mu * 2 - 1; long: mu * 4 + 0.5; step 1 adds its own displacement.
        let g0 = m.gaussians[0];
        let g1 = m.gaussians[1];
        assert!((m.positions_m[0][0] - (g0[0] * 2.0 - 1.0)).abs() < 1e-6);
        assert!((m.positions_m[1][1] - (g0[1] * 4.0 + 0.5 + g1[1] * 4.0 + 0.5)).abs() < 1e-5);
        assert!((m.sigmas_m[1][0] - g1[2] * 2.0).abs() < 1e-6);
        assert!(pred.predict(&w[1..], &l).is_err());
    }
}
