//! The linear baseline (`Linear` in the tables): a ridge regression from one window's
//! observed inputs to its future positions, fitted in closed form on the training split.
//!
//! - **Inputs** (one row per window): the `observed x features` raw input features, then the
//!   `observed x 2` history ([`HistoryInput`]: the per-step displacements, or the positions
//!   relative to the last observed one). Each column is standardised with the training
//!   split's mean and standard deviation (a constant column is dropped: its weights are 0).
//! - **Outputs**: the `predicted x 2` future positions `[lat, long]` relative to the last
//!   observed position, centred on their training mean (the intercept, not penalised).
//!   Regressing the per-step displacements and summing them ([`TargetKind`]) gives the
//!   same predictions for one `lambda`: the ridge solution is linear in the targets and
//!   positions are a fixed linear map (a cumulative sum) of displacements.
//! - **Fit**: `W = (Z'Z / n + lambda I)^-1 Z'Y / n` by Cholesky in f64 (the normal equations
//!   of the standardised inputs `Z`), for every `lambda` of a small grid; the one with the
//!   least validation RMSE over all predicted steps (the cumulative minRMSE-1 at the last
//!   horizon) is kept.
//! - **Uncertainty**: the per-step second moment of the validation residuals (truth minus
//!   prediction, positions), as one bivariate Gaussian per step, so meanNLL and the Coverage
//!   table are defined for it. One mode, probability 1, no manoeuvres.
//!
//! [`LinearBaseline::predict`] is a plain function of one window's raw inputs, so it works on
//! any windows with the same layout; the file ([`LinearBaseline::save`], JSON) carries its own
//! statistics, so it does not depend on the dataset it is applied to.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::types::{Covariance, Mode, Position, Prediction};

/// The `format` field of a linear-baseline file.
pub const LINEAR_FORMAT: &str = "mmntp-linear-baseline";
/// The file layout's version; bump on any change of its fields' meaning.
pub const LINEAR_VERSION: u32 = 1;
/// The default `lambda` grid (relative to the standardised inputs' unit variance).
pub const DEFAULT_LAMBDAS: [f64; 8] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0];
/// The least standard deviation of a residual Gaussian (m): a perfect fit would otherwise
/// give a zero sigma, which the metrics reject.
const MIN_SIGMA_M: f64 = 1e-6;
/// Windows per block of the parallel accumulation; blocks are summed in order, so the fit is
/// the same whatever the number of threads.
const BLOCK: usize = 2048;
/// Blocks accumulated at the same time (bounds the memory of the partial normal equations).
const BLOCKS_AT_ONCE: usize = 8;

/// How the observed history enters the regression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HistoryInput {
    /// The per-step displacements `[d_lat, d_long]` into each observed step, as stored.
    #[default]
    Displacements,
    /// The observed positions relative to the last observed one (whose own entry is 0).
    Positions,
}

impl HistoryInput {
    pub fn name(self) -> &'static str {
        match self {
            HistoryInput::Displacements => "displacements",
            HistoryInput::Positions => "positions",
        }
    }
}

/// What the regression's outputs are; both give the same predictions for one `lambda`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    /// The future positions relative to the last observed one.
    #[default]
    Positions,
    /// The per-step future displacements, summed into positions when predicting.
    Displacements,
}

/// The shape of one window and how it is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinearLayout {
    /// Observed steps (15).
    pub observed: usize,
    /// Input features per observed step (18).
    pub features: usize,
    /// Predicted steps (25).
    pub predicted: usize,
    pub history: HistoryInput,
    pub targets: TargetKind,
}

impl LinearLayout {
    /// The SPEC's window (15 x 18 inputs, 25 steps) read the default way.
    pub fn new(observed: usize, features: usize, predicted: usize) -> Self {
        Self {
            observed,
            features,
            predicted,
            history: HistoryInput::default(),
            targets: TargetKind::default(),
        }
    }

    /// Columns of the design matrix (without the intercept).
    pub fn inputs(&self) -> usize {
        self.observed * (self.features + 2)
    }

    /// Regression outputs: two per predicted step.
    pub fn outputs(&self) -> usize {
        self.predicted * 2
    }

    fn check(&self) -> Result<()> {
        if self.observed == 0 || self.predicted == 0 {
            return Err(MetricsError::Linear(format!(
                "a window needs observed and predicted steps, got {} and {}",
                self.observed, self.predicted
            )));
        }
        Ok(())
    }

    /// Checks one window's slices; `at` names it in the error.
    fn check_window(&self, window: &LinearWindow<'_>, at: &dyn Fn() -> String) -> Result<()> {
        let wrong = |what: &str, found: usize, expected: usize| {
            MetricsError::Linear(format!(
                "{}: {what} has {found} values, the baseline takes {expected}",
                at()
            ))
        };
        let o = self.observed;
        if window.features.len() != o * self.features {
            return Err(wrong(
                "the input features",
                window.features.len(),
                o * self.features,
            ));
        }
        if window.history.len() != o * 2 {
            return Err(wrong("the history", window.history.len(), o * 2));
        }
        if let Some(i) = window
            .features
            .iter()
            .chain(window.history)
            .position(|v| !v.is_finite())
        {
            return Err(MetricsError::Linear(format!(
                "{}: input value {i} is not finite",
                at()
            )));
        }
        Ok(())
    }

    /// The design row of a window (checked) into `out` (`inputs()` values).
    fn design_row(&self, window: &LinearWindow<'_>, out: &mut [f64]) {
        let nf = self.observed * self.features;
        for (o, &v) in out[..nf].iter_mut().zip(window.features) {
            *o = v as f64;
        }
        let hist = &mut out[nf..];
        match self.history {
            HistoryInput::Displacements => {
                for (o, &v) in hist.iter_mut().zip(window.history) {
                    *o = v as f64;
                }
            }
            HistoryInput::Positions => {
                // Position of observed step k relative to the last: minus the displacements
                // into the steps after it.
                let (mut lat, mut long) = (0.0, 0.0);
                for k in (0..self.observed).rev() {
                    hist[2 * k] = lat;
                    hist[2 * k + 1] = long;
                    lat -= window.history[2 * k] as f64;
                    long -= window.history[2 * k + 1] as f64;
                }
            }
        }
    }

    /// The regression outputs of a sample (targets checked) into `out` (`outputs()` values).
    fn output_row(&self, targets: &[f32], out: &mut [f64]) {
        match self.targets {
            TargetKind::Displacements => {
                for (o, &v) in out.iter_mut().zip(targets) {
                    *o = v as f64;
                }
            }
            TargetKind::Positions => {
                let (mut lat, mut long) = (0.0, 0.0);
                for (o, d) in out.chunks_exact_mut(2).zip(targets.chunks_exact(2)) {
                    lat += d[0] as f64;
                    long += d[1] as f64;
                    o[0] = lat;
                    o[1] = long;
                }
            }
        }
    }

    /// Regression outputs to positions, in place.
    fn outputs_to_positions(&self, out: &mut [f64]) {
        if self.targets == TargetKind::Displacements {
            let (mut lat, mut long) = (0.0, 0.0);
            for o in out.chunks_exact_mut(2) {
                lat += o[0];
                long += o[1];
                o[0] = lat;
                o[1] = long;
            }
        }
    }
}

/// One window's raw inputs, in the data crate's layout.
#[derive(Debug, Clone, Copy)]
pub struct LinearWindow<'a> {
    /// `observed * features` raw (not normalised) input features, step by step.
    pub features: &'a [f32],
    /// `observed * 2` displacements `[d_lat, d_long]` into each observed step (m).
    pub history: &'a [f32],
}

/// A window with what happened next: `predicted * 2` future displacements
/// `[d_lat, d_long]` (m), as the data crate stores its targets.
#[derive(Debug, Clone, Copy)]
pub struct LinearSample<'a> {
    pub window: LinearWindow<'a>,
    pub targets: &'a [f32],
}

/// The validation score of one `lambda`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LambdaScore {
    pub lambda: f64,
    /// RMSE (m) of the predicted positions over all steps and windows of the validation
    /// split (NaN without validation windows).
    pub rmse_m: f64,
}

/// A fitted linear baseline: everything [`LinearBaseline::predict`] needs, and what the file
/// holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearBaseline {
    pub format: String,
    pub version: u32,
    pub layout: LinearLayout,
    /// The chosen ridge penalty.
    pub lambda: f64,
    /// Every `lambda` tried, with its validation RMSE.
    pub validation: Vec<LambdaScore>,
    pub n_train: usize,
    pub n_val: usize,
    /// Per design column: the training mean and standard deviation (0 = constant, unused).
    pub input_mean: Vec<f64>,
    pub input_scale: Vec<f64>,
    /// Per output: the training mean (the intercept).
    pub output_mean: Vec<f64>,
    /// `inputs() x outputs()`, row-major: the weights of the standardised inputs.
    pub weights: Vec<f64>,
    /// Per predicted step: the position residuals' second moment as a Gaussian, measured on
    /// the validation split (on the training split when there is none).
    pub residual: Vec<Covariance>,
}

/// Sums of one block of windows: means (first pass) or centred cross-products (second).
#[derive(Clone)]
struct Moments {
    x: Vec<f64>,
    y: Vec<f64>,
}

/// The training split's normal equations, before `lambda` is chosen.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    layout: LinearLayout,
    n: usize,
    input_mean: Vec<f64>,
    input_scale: Vec<f64>,
    output_mean: Vec<f64>,
    /// `Z'Z / n` of the standardised inputs (`inputs()^2`, full symmetric).
    gram: Vec<f64>,
    /// `Z'(Y - mean) / n` (`inputs() x outputs()`).
    cross: Vec<f64>,
    /// `(Y - mean)'(Y - mean) / n` (`outputs()^2`).
    output_gram: Vec<f64>,
}

/// `f(block)` for consecutive blocks of `BLOCK` indices of `0..n`, a few in parallel, folded
/// into `acc` in block order: the same result whatever the number of threads.
fn blocks_in_order<T: Send>(
    n: usize,
    f: impl Fn(std::ops::Range<usize>) -> Result<T> + Sync,
    mut fold: impl FnMut(T),
) -> Result<()> {
    let blocks: Vec<std::ops::Range<usize>> = (0..n.div_ceil(BLOCK))
        .map(|b| b * BLOCK..((b + 1) * BLOCK).min(n))
        .collect();
    for group in blocks.chunks(BLOCKS_AT_ONCE) {
        let parts: Vec<T> = group
            .par_iter()
            .map(|r| f(r.clone()))
            .collect::<Result<_>>()?;
        parts.into_iter().for_each(&mut fold);
    }
    Ok(())
}

fn checked_sample<'a>(
    layout: &LinearLayout,
    split: &str,
    i: usize,
    sample: LinearSample<'a>,
) -> Result<LinearSample<'a>> {
    let at = || format!("{split} window {i}");
    layout.check_window(&sample.window, &at)?;
    let expected = layout.outputs();
    if sample.targets.len() != expected {
        return Err(MetricsError::Linear(format!(
            "{}: the targets have {} values, the baseline predicts {expected}",
            at(),
            sample.targets.len()
        )));
    }
    if let Some(t) = sample.targets.iter().position(|v| !v.is_finite()) {
        return Err(MetricsError::Linear(format!(
            "{}: target value {t} is not finite",
            at()
        )));
    }
    Ok(sample)
}

impl NormalEquations {
    /// Accumulates the normal equations of `n` training windows, `sample(i)` giving window
    /// `i` (two passes: means and scales, then centred cross-products).
    pub fn accumulate<'a, F>(layout: LinearLayout, n: usize, sample: F) -> Result<Self>
    where
        F: Fn(usize) -> LinearSample<'a> + Sync,
    {
        layout.check()?;
        if n == 0 {
            return Err(MetricsError::Linear("no training windows to fit on".into()));
        }
        let (ni, no) = (layout.inputs(), layout.outputs());
        let get = |i: usize| checked_sample(&layout, "training", i, sample(i));

        // Pass 1: means.
        let mut sums = Moments {
            x: vec![0.0; ni],
            y: vec![0.0; no],
        };
        blocks_in_order(
            n,
            |range| {
                let mut m = Moments {
                    x: vec![0.0; ni],
                    y: vec![0.0; no],
                };
                let (mut x, mut y) = (vec![0.0; ni], vec![0.0; no]);
                for i in range {
                    let s = get(i)?;
                    layout.design_row(&s.window, &mut x);
                    layout.output_row(s.targets, &mut y);
                    m.x.iter_mut().zip(&x).for_each(|(a, b)| *a += b);
                    m.y.iter_mut().zip(&y).for_each(|(a, b)| *a += b);
                }
                Ok(m)
            },
            |m| {
                sums.x.iter_mut().zip(&m.x).for_each(|(a, b)| *a += b);
                sums.y.iter_mut().zip(&m.y).for_each(|(a, b)| *a += b);
            },
        )?;
        let nf = n as f64;
        let input_mean: Vec<f64> = sums.x.iter().map(|s| s / nf).collect();
        let output_mean: Vec<f64> = sums.y.iter().map(|s| s / nf).collect();

        // Pass 2: centred cross-products (upper triangle of X'X, all of X'Y).
        let mut xx = vec![0.0; ni * ni];
        let mut xy = vec![0.0; ni * no];
        let mut yy = vec![0.0; no * no];
        blocks_in_order(
            n,
            |range| {
                let mut a = vec![0.0; ni * ni];
                let mut b = vec![0.0; ni * no];
                let mut c = vec![0.0; no * no];
                let (mut x, mut y) = (vec![0.0; ni], vec![0.0; no]);
                for i in range {
                    let s = get(i)?;
                    layout.design_row(&s.window, &mut x);
                    layout.output_row(s.targets, &mut y);
                    x.iter_mut().zip(&input_mean).for_each(|(v, m)| *v -= m);
                    y.iter_mut().zip(&output_mean).for_each(|(v, m)| *v -= m);
                    for (r, &yr) in y.iter().enumerate() {
                        for (o, &yc) in c[r * no..(r + 1) * no].iter_mut().zip(&y) {
                            *o += yr * yc;
                        }
                    }
                    for r in 0..ni {
                        let xr = x[r];
                        if xr == 0.0 {
                            continue;
                        }
                        let row = &mut a[r * ni..(r + 1) * ni];
                        for (c, &xc) in row[r..].iter_mut().zip(&x[r..]) {
                            *c += xr * xc;
                        }
                        for (c, &yc) in b[r * no..(r + 1) * no].iter_mut().zip(&y) {
                            *c += xr * yc;
                        }
                    }
                }
                Ok((a, b, c))
            },
            |(a, b, c)| {
                xx.iter_mut().zip(&a).for_each(|(s, v)| *s += v);
                xy.iter_mut().zip(&b).for_each(|(s, v)| *s += v);
                yy.iter_mut().zip(&c).for_each(|(s, v)| *s += v);
            },
        )?;
        // Scales; a column whose spread is negligible against its size is constant.
        let input_scale: Vec<f64> = (0..ni)
            .map(|r| {
                let sd = (xx[r * ni + r] / nf).max(0.0).sqrt();
                if sd <= 1e-9 * input_mean[r].abs().max(1.0) {
                    0.0
                } else {
                    sd
                }
            })
            .collect();
        let mut gram = vec![0.0; ni * ni];
        let mut cross = vec![0.0; ni * no];
        for r in 0..ni {
            let sr = input_scale[r];
            if sr == 0.0 {
                // A constant column: Z is 0 there, so its weights solve to 0.
                gram[r * ni + r] = 1.0;
                continue;
            }
            for c in r..ni {
                let sc = input_scale[c];
                if sc == 0.0 {
                    continue;
                }
                let v = xx[r * ni + c] / (nf * sr * sc);
                gram[r * ni + c] = v;
                gram[c * ni + r] = v;
            }
            for k in 0..no {
                cross[r * no + k] = xy[r * no + k] / (nf * sr);
            }
        }
        Ok(Self {
            layout,
            n,
            input_mean,
            input_scale,
            output_mean,
            gram,
            cross,
            output_gram: yy.iter().map(|v| v / nf).collect(),
        })
    }

    /// Per predicted step, the training residuals' mean second moments of the positions
    /// `(lat^2, long^2, lat * long)` under `weights`, from the normal equations:
    /// `R = Cyy - W'C - C'W + W'GW` in output space (all per window), mapped to positions by
    /// the cumulative sum when the outputs are displacements.
    fn training_residual_moments(&self, weights: &[f64]) -> Vec<[f64; 3]> {
        let (ni, no) = (self.layout.inputs(), self.layout.outputs());
        // G W, then R.
        let mut gw = vec![0.0; ni * no];
        for r in 0..ni {
            for c in 0..ni {
                let g = self.gram[r * ni + c];
                if g != 0.0 {
                    for (o, w) in gw[r * no..(r + 1) * no]
                        .iter_mut()
                        .zip(&weights[c * no..(c + 1) * no])
                    {
                        *o += g * w;
                    }
                }
            }
        }
        let mut res = self.output_gram.clone();
        for a in 0..no {
            for b in 0..no {
                let mut v = 0.0;
                for r in 0..ni {
                    let wa = weights[r * no + a];
                    v += wa * gw[r * no + b]
                        - wa * self.cross[r * no + b]
                        - self.cross[r * no + a] * weights[r * no + b];
                }
                res[a * no + b] += v;
            }
        }
        let p = self.layout.predicted;
        if self.layout.targets == TargetKind::Displacements {
            // Positions are cumulative sums per coordinate: P = L R L'.
            let mut rows = vec![0.0; no * no];
            for b in 0..no {
                let mut acc = [0.0; 2];
                for t in 0..p {
                    for c in 0..2 {
                        acc[c] += res[(2 * t + c) * no + b];
                        rows[(2 * t + c) * no + b] = acc[c];
                    }
                }
            }
            for a in 0..no {
                let mut acc = [0.0; 2];
                for t in 0..p {
                    for c in 0..2 {
                        acc[c] += rows[a * no + 2 * t + c];
                        res[a * no + 2 * t + c] = acc[c];
                    }
                }
            }
        }
        (0..p)
            .map(|t| {
                let (l, g) = (2 * t, 2 * t + 1);
                [
                    res[l * no + l].max(0.0),
                    res[g * no + g].max(0.0),
                    res[l * no + g],
                ]
            })
            .collect()
    }

    /// The weights for one `lambda` (`inputs() x outputs()`).
    pub fn weights(&self, lambda: f64) -> Result<Vec<f64>> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(MetricsError::Linear(format!(
                "lambda must be a finite number >= 0, got {lambda}"
            )));
        }
        let ni = self.layout.inputs();
        let mut a = self.gram.clone();
        for r in 0..ni {
            a[r * ni + r] += lambda;
        }
        cholesky(&mut a, ni).map_err(|col| {
            MetricsError::Linear(format!(
                "the normal equations are singular at column {col} with lambda = {lambda} \
                 (inputs linearly dependent; use lambda > 0)"
            ))
        })?;
        let mut w = self.cross.clone();
        cholesky_solve(&a, ni, &mut w, self.layout.outputs());
        Ok(w)
    }

    /// A baseline with `lambda` fixed and no residual spread measured yet.
    fn baseline(&self, lambda: f64, weights: Vec<f64>) -> LinearBaseline {
        LinearBaseline {
            format: LINEAR_FORMAT.into(),
            version: LINEAR_VERSION,
            layout: self.layout,
            lambda,
            validation: Vec::new(),
            n_train: self.n,
            n_val: 0,
            input_mean: self.input_mean.clone(),
            input_scale: self.input_scale.clone(),
            output_mean: self.output_mean.clone(),
            weights,
            residual: Vec::new(),
        }
    }

    /// Fits every `lambda` of `lambdas`, keeps the one with the least RMSE on the `n_val`
    /// validation windows `val(i)`, and measures the residual spread there. Without
    /// validation windows the first `lambda` is kept and the spread is that of the training
    /// residuals (from the normal equations, no pass over the data).
    pub fn select<'a, F>(&self, lambdas: &[f64], n_val: usize, val: F) -> Result<LinearBaseline>
    where
        F: Fn(usize) -> LinearSample<'a> + Sync,
    {
        if lambdas.is_empty() {
            return Err(MetricsError::Linear("no lambda to try".into()));
        }
        let candidates: Vec<LinearBaseline> = lambdas
            .iter()
            .map(|&l| Ok(self.baseline(l, self.weights(l)?)))
            .collect::<Result<_>>()?;
        let p = self.layout.predicted;
        let (chosen, moments, n_moments, scores) = if n_val > 0 {
            let totals = residual_sums(&self.layout, "validation", n_val, &val, &candidates)?;
            let scores: Vec<LambdaScore> = lambdas
                .iter()
                .zip(&totals)
                .map(|(&lambda, (sse, _))| LambdaScore {
                    lambda,
                    rmse_m: (sse / (n_val * p) as f64).sqrt(),
                })
                .collect();
            // The least RMSE; on a tie the first (smaller lambdas come first in the grid).
            let best = (0..scores.len())
                .min_by(|&a, &b| scores[a].rmse_m.total_cmp(&scores[b].rmse_m))
                .unwrap_or(0);
            (best, totals[best].1.clone(), n_val, scores)
        } else {
            let scores = vec![LambdaScore {
                lambda: lambdas[0],
                rmse_m: f64::NAN,
            }];
            let moments = self.training_residual_moments(&candidates[0].weights);
            (0, moments, 1, scores)
        };
        let mut baseline = candidates.into_iter().nth(chosen).expect("chosen exists");
        let nm = n_moments as f64;
        baseline.residual = moments
            .iter()
            .map(|m| {
                let sl = (m[0] / nm).sqrt().max(MIN_SIGMA_M);
                let sg = (m[1] / nm).sqrt().max(MIN_SIGMA_M);
                // Keep |rho| < 1 so the Gaussian stays proper.
                let rho = (m[2] / nm / (sl * sg)).clamp(-0.999_999, 0.999_999);
                Covariance::new(sl, sg, rho)
            })
            .collect();
        baseline.validation = scores;
        baseline.n_val = n_val;
        Ok(baseline)
    }
}

impl LinearBaseline {
    /// [`NormalEquations::accumulate`] then [`NormalEquations::select`] in one call.
    pub fn fit<'a, 'b, F, G>(
        layout: LinearLayout,
        lambdas: &[f64],
        n_train: usize,
        train: F,
        n_val: usize,
        val: G,
    ) -> Result<Self>
    where
        F: Fn(usize) -> LinearSample<'a> + Sync,
        G: Fn(usize) -> LinearSample<'b> + Sync,
    {
        let normal = NormalEquations::accumulate(layout, n_train, train)?;
        normal.select(lambdas, n_val, val)
    }

    /// The regression outputs as positions for a design row `x` into `out`.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        let no = self.layout.outputs();
        out.copy_from_slice(&self.output_mean);
        for (r, &v) in x.iter().enumerate() {
            let s = self.input_scale[r];
            if s == 0.0 {
                continue;
            }
            let z = (v - self.input_mean[r]) / s;
            for (o, w) in out.iter_mut().zip(&self.weights[r * no..(r + 1) * no]) {
                *o += z * w;
            }
        }
        self.layout.outputs_to_positions(out);
    }

    /// The predicted future positions of one window, `[lat, long]` per step.
    pub fn predict_positions(&self, window: LinearWindow<'_>) -> Result<Vec<Position>> {
        self.layout
            .check_window(&window, &|| "the window".to_string())?;
        let mut x = vec![0.0; self.layout.inputs()];
        self.layout.design_row(&window, &mut x);
        let mut out = vec![0.0; self.layout.outputs()];
        self.apply(&x, &mut out);
        Ok(out
            .chunks_exact(2)
            .map(|p| Position::new(p[0], p[1]))
            .collect())
    }

    /// One window's prediction for the metrics: one mode of probability 1 with the fitted
    /// residual Gaussian at every step, no manoeuvres.
    pub fn predict(&self, window: LinearWindow<'_>) -> Result<Prediction> {
        let positions = self.predict_positions(window)?;
        let mut mode = Mode::from_positions(1.0, positions);
        mode.position_covariances = Some(self.residual.clone());
        Ok(Prediction::new(vec![mode]))
    }

    /// Checks that windows of `observed x features` inputs and `predicted` steps fit.
    pub fn check_layout(&self, observed: usize, features: usize, predicted: usize) -> Result<()> {
        let l = &self.layout;
        if (l.observed, l.features, l.predicted) != (observed, features, predicted) {
            return Err(MetricsError::Linear(format!(
                "fitted on windows of {} x {} inputs and {} predicted steps, these have {} x {} \
                 and {}",
                l.observed, l.features, l.predicted, observed, features, predicted
            )));
        }
        Ok(())
    }

    /// Whether every array has the length the layout implies and every number is usable.
    fn consistency(&self) -> std::result::Result<(), String> {
        if self.format != LINEAR_FORMAT {
            return Err(format!(
                "not a linear-baseline file (format {:?}, expected {LINEAR_FORMAT:?})",
                self.format
            ));
        }
        if self.version != LINEAR_VERSION {
            return Err(format!(
                "linear-baseline file version {}, this program reads version {LINEAR_VERSION}",
                self.version
            ));
        }
        let l = &self.layout;
        if l.observed == 0 || l.predicted == 0 {
            return Err("the layout has no observed or no predicted steps".into());
        }
        let (ni, no) = (l.inputs(), l.outputs());
        for (name, found, wanted) in [
            ("input_mean", self.input_mean.len(), ni),
            ("input_scale", self.input_scale.len(), ni),
            ("output_mean", self.output_mean.len(), no),
            ("weights", self.weights.len(), ni * no),
            ("residual", self.residual.len(), l.predicted),
        ] {
            if found != wanted {
                return Err(format!(
                    "{name} has {found} values, the layout needs {wanted}"
                ));
            }
        }
        let mut numbers = self
            .input_mean
            .iter()
            .chain(&self.input_scale)
            .chain(&self.output_mean)
            .chain(&self.weights);
        if numbers.any(|v| !v.is_finite()) || self.input_scale.iter().any(|&s| s < 0.0) {
            return Err("a weight or statistic is not a finite number (or a scale < 0)".into());
        }
        if let Some(t) = self.residual.iter().position(|c| {
            !(c.sigma_lat.is_finite()
                && c.sigma_lat > 0.0
                && c.sigma_long.is_finite()
                && c.sigma_long > 0.0
                && c.rho.abs() < 1.0)
        }) {
            return Err(format!("the residual Gaussian of step {t} is not proper"));
        }
        Ok(())
    }

    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string(self)?)
    }

    /// Writes the baseline as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::report::write_atomic(path, self.to_json()?.as_bytes())
    }

    /// Reads a file written by [`LinearBaseline::save`], checking it is one and consistent.
    pub fn load(path: &Path) -> Result<Self> {
        let bad = |reason: String| MetricsError::LinearFile {
            path: path.to_path_buf(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| bad(format!("not a linear-baseline file (JSON: {e})")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(LINEAR_FORMAT) {
            return Err(bad(format!(
                "not a linear-baseline file (no \"format\": {LINEAR_FORMAT:?})"
            )));
        }
        let baseline: LinearBaseline =
            serde_json::from_value(value).map_err(|e| bad(format!("malformed: {e}")))?;
        baseline.consistency().map_err(bad)?;
        Ok(baseline)
    }
}

/// Per model: the squared position errors summed over `n` windows `get(i)` and steps, and
/// per step the residuals' summed second moments `(lat^2, long^2, lat * long)`.
fn residual_sums<'a, F>(
    layout: &LinearLayout,
    split: &str,
    n: usize,
    get: &F,
    models: &[LinearBaseline],
) -> Result<Vec<(f64, Vec<[f64; 3]>)>>
where
    F: Fn(usize) -> LinearSample<'a> + Sync,
{
    let p = layout.predicted;
    let truth_layout = LinearLayout {
        targets: TargetKind::Positions,
        ..*layout
    };
    let mut total: Vec<(f64, Vec<[f64; 3]>)> = vec![(0.0, vec![[0.0; 3]; p]); models.len()];
    blocks_in_order(
        n,
        |range| {
            let mut part = vec![(0.0, vec![[0.0; 3]; p]); models.len()];
            let mut truth = vec![0.0; layout.outputs()];
            let mut pred = vec![0.0; layout.outputs()];
            let mut x = vec![0.0; layout.inputs()];
            for i in range {
                let s = checked_sample(layout, split, i, get(i))?;
                truth_layout.output_row(s.targets, &mut truth);
                layout.design_row(&s.window, &mut x);
                for (m, (sse, moments)) in models.iter().zip(part.iter_mut()) {
                    m.apply(&x, &mut pred);
                    for (t, mo) in moments.iter_mut().enumerate() {
                        let dl = truth[2 * t] - pred[2 * t];
                        let dg = truth[2 * t + 1] - pred[2 * t + 1];
                        *sse += dl * dl + dg * dg;
                        mo[0] += dl * dl;
                        mo[1] += dg * dg;
                        mo[2] += dl * dg;
                    }
                }
            }
            Ok(part)
        },
        |part| {
            for ((a, ma), (b, mb)) in total.iter_mut().zip(part) {
                *a += b;
                for (x, y) in ma.iter_mut().zip(mb) {
                    x.iter_mut().zip(y).for_each(|(u, v)| *u += v);
                }
            }
        },
    )?;
    Ok(total)
}

/// In-place Cholesky factorisation `A = L L'` of a symmetric positive definite `n x n`
/// row-major matrix (only the lower triangle is read and written). On failure, the column
/// whose pivot is not positive.
fn cholesky(a: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    for j in 0..n {
        let lj: Vec<f64> = a[j * n..j * n + j].to_vec();
        let d = a[j * n + j] - lj.iter().map(|v| v * v).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let djj = d.sqrt();
        a[j * n + j] = djj;
        for i in j + 1..n {
            let row_i = &mut a[i * n..i * n + j + 1];
            let s: f64 = row_i[..j].iter().zip(&lj).map(|(x, y)| x * y).sum();
            row_i[j] = (row_i[j] - s) / djj;
        }
    }
    Ok(())
}

/// Solves `L L' X = B` for `X` in place, `L` from [`cholesky`], `B` `n x m` row-major.
fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64], m: usize) {
    for i in 0..n {
        for k in 0..i {
            let f = l[i * n + k];
            if f != 0.0 {
                let (head, tail) = b.split_at_mut(i * m);
                let (src, dst) = (&head[k * m..(k + 1) * m], &mut tail[..m]);
                dst.iter_mut().zip(src).for_each(|(d, s)| *d -= f * s);
            }
        }
        let d = l[i * n + i];
        b[i * m..(i + 1) * m].iter_mut().for_each(|v| *v /= d);
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            let f = l[k * n + i];
            if f != 0.0 {
                let (head, tail) = b.split_at_mut(k * m);
                let (dst, src) = (&mut head[i * m..(i + 1) * m], &tail[..m]);
                dst.iter_mut().zip(src).for_each(|(d, s)| *d -= f * s);
            }
        }
        let d = l[i * n + i];
        b[i * m..(i + 1) * m].iter_mut().for_each(|v| *v /= d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_system() {
        // A = [[4, 2], [2, 3]], b = [[2], [1]] -> x = [0.5, 0].
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        cholesky(&mut a, 2).unwrap();
        assert!((a[0] - 2.0).abs() < 1e-15 && (a[2] - 1.0).abs() < 1e-15);
        let mut b = vec![2.0, 1.0];
        cholesky_solve(&a, 2, &mut b, 1);
        assert!((b[0] - 0.5).abs() < 1e-15 && b[1].abs() < 1e-15, "{b:?}");
        let mut singular = vec![1.0, 1.0, 1.0, 1.0];
        assert_eq!(cholesky(&mut singular, 2), Err(1));
    }

    #[test]
    fn history_positions_are_relative_to_the_last_observed_step() {
        let layout = LinearLayout {
            history: HistoryInput::Positions,
            ..LinearLayout::new(3, 0, 1)
        };
        // Displacements into steps 0, 1, 2: the positions relative to step 2 are
        // step 1 = -(d2), step 0 = -(d1 + d2).
        let history = [9.0, 9.0, 1.0, 2.0, 3.0, 5.0];
        let mut x = vec![0.0; layout.inputs()];
        layout.design_row(
            &LinearWindow {
                features: &[],
                history: &history,
            },
            &mut x,
        );
        assert_eq!(x, vec![-4.0, -7.0, -3.0, -5.0, 0.0, 0.0]);
    }
}
