//! The training split's normal equations: accumulated block by block in a fixed order (the
//! same sums whatever the number of threads), solved for every `lambda` of the grid, and the
//! one with the least validation error kept.

use rayon::prelude::*;

use super::cholesky::{cholesky, cholesky_solve};
use super::{
    LambdaScore, LinearBaseline, LinearLayout, LinearSample, TargetKind, BLOCK, BLOCKS_AT_ONCE,
    LINEAR_FORMAT, LINEAR_VERSION, MIN_SIGMA_M,
};
use crate::error::{MetricsError, Result};
use crate::types::Covariance;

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
