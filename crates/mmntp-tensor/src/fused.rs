//! Fused ops with hand-written backward kernels: softmax (optionally masked), log-softmax,
//! cross-entropy, layer norm and the bivariate-Gaussian negative log-likelihood.
//!
//! Composing these from `exp`/`sum`/`div` would be slower and numerically worse; each kernel
//! here works row by row on the last axis.

use crate::op::Op;
use crate::ops::{broadcast_zip, Reduction};
use crate::shape::Shape;
use crate::tensor::Tensor;
use rayon::prelude::*;
use std::sync::Arc;

use crate::ops::split_elems;

/// `|rho|` is clamped to this in [`Tensor::bivariate_nll`].
pub const NLL_RHO_MAX: f64 = 1.0 - 1e-6;
/// Standard deviations are clamped from below to this in [`Tensor::bivariate_nll`].
pub const NLL_SIGMA_MIN: f64 = 1e-6;

#[track_caller]
fn last_dim(name: &str, s: &Shape) -> usize {
    assert!(s.rank() >= 1, "{name}: needs rank >= 1, got {s}");
    s[s.rank() - 1]
}

fn for_rows(data: &mut [f32], row: usize, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if row == 0 {
        return;
    }
    if split_elems(data.len()) {
        data.par_chunks_mut(row)
            .enumerate()
            .for_each(|(i, r)| f(i, r));
    } else {
        data.chunks_mut(row).enumerate().for_each(|(i, r)| f(i, r));
    }
}

/// Softmax of one row in place. A row that is entirely `-inf` (fully masked) becomes zeros
/// rather than NaN. The exponentials are [`exp_lanes`] (vectorised) and the sum is taken in
/// eight interleaved partial sums, so the row runs eight lanes wide inside
/// [`crate::vectorised`].
#[inline(always)]
pub(crate) fn softmax_row(r: &mut [f32]) {
    let max = max_lanes(r);
    if max == f32::NEG_INFINITY {
        r.fill(0.0);
        return;
    }
    r.iter_mut().for_each(|v| *v = exp_lanes(*v - max));
    let inv = 1.0 / sum_lanes(r);
    r.iter_mut().for_each(|v| *v *= inv);
}

/// `max(a)` in eight interleaved partial maxima (a NaN anywhere gives NaN, as the strict
/// left-to-right fold would not: a diverged model must not look finite).
#[inline(always)]
fn max_lanes(a: &[f32]) -> f32 {
    let pick = |m: f32, v: f32| if v > m || v.is_nan() { v } else { m };
    let mut acc = [f32::NEG_INFINITY; 8];
    let chunks = a.chunks_exact(8);
    let tail = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &v| pick(m, v));
    for c in chunks {
        for (m, &v) in acc.iter_mut().zip(c) {
            *m = pick(*m, v);
        }
    }
    acc.iter().fold(tail, |m, &v| pick(m, v))
}

/// `e^x` in f32 without a libm call, so a loop over it vectorises: Cephes' `expf`
/// (`x = n ln 2 + r`, `|r| <= ln 2 / 2`, a degree-6 polynomial for `e^r`, `2^n` built from
/// the exponent bits), within 2 ulp of the exact value for `x` in `[-87, 88]`. Below -87 it
/// gives 0 (the softmax's `-inf` for masked keys included; `e^-87` is 1.6e-38, at the edge
/// of the normal range) and above 88 `e^88`; NaN stays NaN.
#[inline(always)]
pub(crate) fn exp_lanes(x: f32) -> f32 {
    // `clamp` keeps NaN.
    let xc = x.clamp(-87.0, 88.0);
    // Round to nearest (ties to even) by the 1.5 * 2^23 shift: exact for |v| < 2^22, and a
    // plain add and subtract, where `round_ties_even` would be a libm call on baseline x86.
    const SHIFT: f32 = 12_582_912.0;
    let n = (xc * std::f32::consts::LOG2_E + SHIFT) - SHIFT;
    // ln 2 in two parts (the first exact in 9 bits), so `n * LN2_HI` has no rounding error.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    // Cephes' 5.0000001201e-1 rounds to 0.5 in f32.
    p = p * r + 0.5;
    let er = p * r * r + r + 1.0;
    let two_n = f32::from_bits(((n as i32 + 127) << 23) as u32);
    if x < -87.0 {
        0.0
    } else {
        er * two_n
    }
}

/// `log(sum(exp(row)))`, stable.
#[inline]
fn logsumexp(r: &[f32]) -> f32 {
    let (max, ln_sum) = shifted_logsumexp(r);
    max + ln_sum
}

/// `(max, ln sum exp(r - max))`: `x - max - ln_sum` keeps the precision of `x - max` where
/// `x - logsumexp` would round `logsumexp` to f32 first (an error of half an ulp of the
/// logits, 5e-4 at 1e4).
#[inline]
fn shifted_logsumexp(r: &[f32]) -> (f32, f32) {
    let max = r.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if max == f32::NEG_INFINITY {
        return (max, 0.0);
    }
    let s: f32 = r.iter().map(|&v| (v - max).exp()).sum();
    (max, s.ln())
}

impl Tensor {
    /// Softmax over the last axis.
    #[track_caller]
    pub fn softmax(&self) -> Tensor {
        let c = last_dim("softmax", self.shp());
        let mut v = crate::pool::copy_of(self.data());
        for_rows(&mut v, c, |_, r| softmax_row(r));
        Tensor::from_op(v, *self.shp(), self.requires_grad(), || {
            Op::Softmax(self.clone())
        })
    }

    /// `softmax(self + mask)` over the last axis, fused. `mask` is additive (0 to keep,
    /// `-inf` or a large negative to hide), broadcasts to `self` (e.g. a causal `[T, T]`
    /// mask for `[B, H, T, T]` scores) and is a constant. Fully masked rows give zeros.
    #[track_caller]
    pub fn softmax_masked(&self, mask: &Tensor) -> Tensor {
        let s = self.shp();
        let c = last_dim("softmax_masked", s);
        let (mut v, out) = broadcast_zip(
            "softmax_masked",
            self.data(),
            s,
            mask.data(),
            mask.shp(),
            |x, m| x + m,
        );
        assert!(
            out == *s,
            "softmax_masked: mask {} must broadcast to the scores {s}",
            mask.shp()
        );
        for_rows(&mut v, c, |_, r| softmax_row(r));
        Tensor::from_op(v, *s, self.requires_grad(), || Op::Softmax(self.clone()))
    }

    /// `log(softmax(self))` over the last axis, fused and stable.
    #[track_caller]
    pub fn log_softmax(&self) -> Tensor {
        let c = last_dim("log_softmax", self.shp());
        let mut v = crate::pool::copy_of(self.data());
        for_rows(&mut v, c, |_, r| {
            let (max, ln_sum) = shifted_logsumexp(r);
            if max == f32::NEG_INFINITY {
                // All -inf: log-probabilities -inf - (-inf) are NaN, as the unfused form.
                r.iter_mut().for_each(|x| *x = f32::NAN);
            } else {
                r.iter_mut().for_each(|x| *x = (*x - max) - ln_sum);
            }
        });
        Tensor::from_op(v, *self.shp(), self.requires_grad(), || {
            Op::LogSoftmax(self.clone())
        })
    }

    /// Cross-entropy `-log softmax(logits)[target]` over the last axis, fused.
    ///
    /// `self` is logits `[..., C]`; `targets` holds one class per row (`numel / C` values);
    /// `weights` (optional, one per row) scale each row's loss, 0 masks a row out.
    /// `Reduction::None` returns `[...]`, `Sum` and `Mean` a scalar (see [`Reduction`]).
    #[track_caller]
    pub fn cross_entropy(
        &self,
        targets: &[usize],
        weights: Option<&[f32]>,
        reduction: Reduction,
    ) -> Tensor {
        let s = self.shp();
        let c = last_dim("cross_entropy", s);
        let rows = self.numel().checked_div(c).unwrap_or(0);
        assert!(
            targets.len() == rows,
            "cross_entropy: {} targets for logits {s} ({rows} rows)",
            targets.len()
        );
        if let Some(&bad) = targets.iter().find(|&&t| t >= c) {
            panic!("cross_entropy: target class {bad} out of range for logits {s}");
        }
        if let Some(w) = weights {
            assert!(
                w.len() == rows,
                "cross_entropy: {} weights for logits {s} ({rows} rows)",
                w.len()
            );
        }
        let x = self.data();
        let lse: Vec<f32> = x.chunks_exact(c.max(1)).map(logsumexp).collect();
        let per_row: Vec<f32> = (0..rows)
            .map(|i| {
                let (max, ln_sum) = shifted_logsumexp(&x[i * c..(i + 1) * c]);
                let l = ln_sum - (x[i * c + targets[i]] - max);
                weights.map_or(l, |w| l * w[i])
            })
            .collect();
        let (v, out_shape, scale) = match reduction {
            Reduction::None => (per_row, Shape::of(&s[..s.rank() - 1]), 1.0),
            Reduction::Sum => (vec![per_row.iter().sum()], Shape::scalar(), 1.0),
            Reduction::Mean => {
                let denom = weights.map_or(rows as f32, |w| w.iter().sum());
                let scale = if denom == 0.0 { 0.0 } else { 1.0 / denom };
                (
                    vec![per_row.iter().sum::<f32>() * scale],
                    Shape::scalar(),
                    scale,
                )
            }
        };
        Tensor::from_op(v, out_shape, self.requires_grad(), || Op::CrossEntropy {
            logits: self.clone(),
            targets: Arc::from(targets),
            weights: weights.map(Arc::from),
            lse: Arc::from(lse),
            reduction,
            scale,
        })
    }

    /// Layer norm over the last axis with affine parameters `gamma`, `beta` (both `[D]`):
    /// `(x - mean) / sqrt(var + eps) * gamma + beta`, biased variance as in PyTorch.
    #[track_caller]
    pub fn layer_norm(&self, gamma: &Tensor, beta: &Tensor, eps: f32) -> Tensor {
        let s = self.shp();
        let d = last_dim("layer_norm", s);
        assert!(
            gamma.shape() == [d] && beta.shape() == [d],
            "layer_norm: gamma {:?} and beta {:?} must be [{d}] for input {s}",
            gamma.shape(),
            beta.shape()
        );
        let rows = self.numel().checked_div(d).unwrap_or(0);
        let x = self.data();
        // Every row is written by the kernel (and there are no values when d is 0).
        let mut v = crate::pool::take(x.len());
        let mut stats = vec![0.0f32; 2 * rows];
        let (g, b) = (gamma.data(), beta.data());
        let kernel = |xr: &[f32], r: &mut [f32], st: &mut [f32]| {
            let mean = sum_lanes(xr) / d as f32;
            let var = centred_square_sum(xr, mean) / d as f32;
            let rstd = 1.0 / (var + eps).sqrt();
            for (((o, &xv), gj), bj) in r.iter_mut().zip(xr).zip(g).zip(b) {
                *o = (xv - mean) * rstd * gj + bj;
            }
            st[0] = mean;
            st[1] = rstd;
        };
        if d > 0 {
            if split_elems(v.len()) {
                v.par_chunks_mut(d)
                    .zip(x.par_chunks(d))
                    .zip(stats.par_chunks_mut(2))
                    .for_each(|((r, xr), st)| crate::vectorised(|| kernel(xr, r, st)));
            } else {
                crate::vectorised(|| {
                    v.chunks_mut(d)
                        .zip(x.chunks(d))
                        .zip(stats.chunks_mut(2))
                        .for_each(|((r, xr), st)| kernel(xr, r, st))
                });
            }
        }
        let needs = self.requires_grad() || gamma.requires_grad() || beta.requires_grad();
        Tensor::from_op(v, *s, needs, || Op::LayerNorm {
            input: self.clone(),
            gamma: gamma.clone(),
            beta: beta.clone(),
            stats: Arc::from(stats),
        })
    }

    /// Per-element bivariate-Gaussian negative log-likelihood (SPEC section 3).
    ///
    /// `self` is `[..., 5]` with channels `(mu_x, mu_y, sigma_x, sigma_y, rho)` (sigmas
    /// already positive, rho already in (-1, 1)); `targets` is `[..., 2]` `(x, y)`, a
    /// constant. Returns `[...]` (reduction none), so callers can mask and average:
    /// `nll = log(2 pi sx sy sqrt(1 - rho^2)) + z / (2 (1 - rho^2))`,
    /// `z = dx^2/sx^2 + dy^2/sy^2 - 2 rho dx dy / (sx sy)`.
    ///
    /// Numerical guard: each element is computed in f64, with `1 - rho^2` as
    /// `(1 - rho)(1 + rho)`, after clamping `rho` to `[-NLL_RHO_MAX, NLL_RHO_MAX]`
    /// (`1 - 1e-6`) and each sigma to at least `NLL_SIGMA_MIN` (`1e-6`). So the output stays
    /// finite for tiny sigmas and `|rho| -> 1` (and for `rho = ±1` or `sigma <= 0` exactly).
    /// NaN inputs stay NaN (the guard never hides a diverged model).
    /// Gradient at a clamp: straight-through. The derivative is evaluated at the clamped
    /// value and passed to the raw input unchanged (not zeroed as `clamp` would), so a
    /// parameter pushed past a bound still feels the pull back into range.
    #[track_caller]
    pub fn bivariate_nll(&self, targets: &Tensor) -> Tensor {
        let s = self.shp();
        let t = targets.shp();
        assert!(
            s.rank() >= 1
                && s[s.rank() - 1] == 5
                && t.rank() == s.rank()
                && t[t.rank() - 1] == 2
                && s[..s.rank() - 1] == t[..t.rank() - 1],
            "bivariate_nll: params {s} must be [..., 5] and targets {t} the matching [..., 2]"
        );
        let p = self.data();
        let y = targets.data();
        let n = p.len() / 5;
        let v: Vec<f32> = (0..n)
            .map(|i| nll_terms(&p[i * 5..i * 5 + 5], &y[i * 2..i * 2 + 2]).0 as f32)
            .collect();
        Tensor::from_op(
            v,
            Shape::of(&s[..s.rank() - 1]),
            self.requires_grad(),
            || Op::BivariateNll {
                params: self.clone(),
                targets: targets.detach(),
            },
        )
    }
}

/// NLL of one element and its gradient w.r.t. `(mu_x, mu_y, sigma_x, sigma_y, rho)`.
pub(crate) fn nll_terms(p: &[f32], y: &[f32]) -> (f64, [f64; 5]) {
    let (mx, my) = (p[0] as f64, p[1] as f64);
    // `f64::max` would turn a NaN sigma into the bound and hide a diverged model: keep NaN.
    let floor = |s: f64| if s.is_nan() { s } else { s.max(NLL_SIGMA_MIN) };
    let sx = floor(p[2] as f64);
    let sy = floor(p[3] as f64);
    let rho = (p[4] as f64).clamp(-NLL_RHO_MAX, NLL_RHO_MAX);
    let nx = (y[0] as f64 - mx) / sx;
    let ny = (y[1] as f64 - my) / sy;
    let q = (1.0 - rho) * (1.0 + rho);
    let z = nx * nx + ny * ny - 2.0 * rho * nx * ny;
    let nll = (2.0 * std::f64::consts::PI).ln() + sx.ln() + sy.ln() + 0.5 * q.ln() + z / (2.0 * q);
    // d/dmu_x: dx = y - mu, dz/dnx = 2 (nx - rho ny), dnx/dmu_x = -1/sx.
    let g_mx = -(nx - rho * ny) / (sx * q);
    let g_my = -(ny - rho * nx) / (sy * q);
    // d/dsx: 1/sx + (dz/dsx) / (2q), dz/dsx = (-2 nx^2 + 2 rho nx ny) / sx.
    let g_sx = (1.0 - (nx * nx - rho * nx * ny) / q) / sx;
    let g_sy = (1.0 - (ny * ny - rho * nx * ny) / q) / sy;
    // d/drho: -rho/q (log term) - nx ny / q + rho z / q^2 (quadratic term).
    let g_rho = -rho / q - nx * ny / q + rho * z / (q * q);
    (nll, [g_mx, g_my, g_sx, g_sy, g_rho])
}

pub(crate) fn softmax_backward(y: &[f32], g: &[f32], c: usize) -> Vec<f32> {
    // Every row is written below (and there are no values when c is 0).
    let mut out = crate::pool::take(y.len());
    if c == 0 {
        return out;
    }
    for ((o, yr), gr) in out.chunks_mut(c).zip(y.chunks(c)).zip(g.chunks(c)) {
        let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
        for ((o, &yv), &gv) in o.iter_mut().zip(yr).zip(gr) {
            *o = yv * (gv - dot);
        }
    }
    out
}

pub(crate) fn log_softmax_backward(y: &[f32], g: &[f32], c: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; y.len()];
    if c == 0 {
        return out;
    }
    for ((o, yr), gr) in out.chunks_mut(c).zip(y.chunks(c)).zip(g.chunks(c)) {
        let gsum: f32 = gr.iter().sum();
        for ((o, &yv), &gv) in o.iter_mut().zip(yr).zip(gr) {
            *o = gv - yv.exp() * gsum;
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn cross_entropy_backward(
    x: &[f32],
    c: usize,
    targets: &[usize],
    weights: Option<&[f32]>,
    lse: &[f32],
    reduction: Reduction,
    scale: f32,
    g: &[f32],
) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    for (i, (o, xr)) in out.chunks_mut(c.max(1)).zip(x.chunks(c.max(1))).enumerate() {
        let gi = match reduction {
            Reduction::None => g[i],
            Reduction::Sum => g[0],
            Reduction::Mean => g[0] * scale,
        };
        let coef = weights.map_or(gi, |w| gi * w[i]);
        if coef == 0.0 {
            continue;
        }
        for (o, &xv) in o.iter_mut().zip(xr) {
            *o = coef * (xv - lse[i]).exp();
        }
        o[targets[i]] -= coef;
    }
    out
}

/// `sum(a)` in eight interleaved partial sums, which vectorise (a strict left-to-right f32
/// sum cannot be reordered by the compiler).
#[inline(always)]
fn sum_lanes(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = a.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for (s, &v) in acc.iter_mut().zip(c) {
            *s += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum((a - mean)^2)` in eight interleaved partial sums (see [`sum_lanes`]).
#[inline(always)]
fn centred_square_sum(a: &[f32], mean: f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = a.chunks_exact(8);
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|x| (x - mean) * (x - mean))
        .sum();
    for c in chunks {
        for (s, &v) in acc.iter_mut().zip(c) {
            *s += (v - mean) * (v - mean);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum(a * b)` in eight interleaved partial sums (see [`sum_lanes`]).
#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for ((s, &u), &v) in acc.iter_mut().zip(x).zip(y) {
            *s += u * v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Gradients of layer norm w.r.t. input, gamma and beta.
pub(crate) fn layer_norm_backward(
    x: &[f32],
    gamma: &[f32],
    stats: &[f32],
    g: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = gamma.len();
    // Every row is overwritten below (and there are no rows when d is 0).
    let mut dx = crate::pool::take(x.len());
    let mut dgamma = vec![0.0f32; d];
    let mut dbeta = vec![0.0f32; d];
    if d == 0 {
        return (dx, dgamma, dbeta);
    }
    let mut xhat = vec![0.0f32; d];
    let mut dxhat = vec![0.0f32; d];
    crate::vectorised(|| {
        for (row, ((dxr, xr), gr)) in dx
            .chunks_mut(d)
            .zip(x.chunks(d))
            .zip(g.chunks(d))
            .enumerate()
        {
            let (mean, rstd) = (stats[2 * row], stats[2 * row + 1]);
            for (((((xh, dxh), (&xv, &gv)), &gm), dg), db) in xhat
                .iter_mut()
                .zip(dxhat.iter_mut())
                .zip(xr.iter().zip(gr))
                .zip(gamma)
                .zip(dgamma.iter_mut())
                .zip(dbeta.iter_mut())
            {
                *xh = (xv - mean) * rstd;
                *dxh = gv * gm;
                *dg += gv * *xh;
                *db += gv;
            }
            let m1 = sum_lanes(&dxhat) / d as f32;
            let m2 = dot_lanes(&dxhat, &xhat) / d as f32;
            for ((o, &dxh), &xh) in dxr.iter_mut().zip(&dxhat).zip(&xhat) {
                *o = rstd * (dxh - m1 - xh * m2);
            }
        }
    });
    (dx, dgamma, dbeta)
}

#[cfg(test)]
mod tests {
    use super::{exp_lanes, softmax_row};

    #[test]
    fn exp_lanes_is_within_two_ulp_and_keeps_the_edges() {
        // Relative error against f64 `exp` on a dense grid of [-87, 88] (steps of 1/1024
        // plus an offset so the points are not all dyadic): 2 ulp of f32 is 2 * 2^-23.
        let mut worst = 0.0f64;
        let mut x = -87.0f64 + 1e-4;
        while x < 88.0 {
            let exact = (x as f32 as f64).exp();
            let got = exp_lanes(x as f32) as f64;
            worst = worst.max((got - exact).abs() / exact);
            x += 1.0 / 1024.0;
        }
        assert!(
            worst <= 2.0 * f32::EPSILON as f64,
            "worst relative error {worst}"
        );
        assert_eq!(exp_lanes(0.0), 1.0);
        assert_eq!(exp_lanes(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_lanes(-100.0), 0.0);
        assert!(exp_lanes(f32::NAN).is_nan());
    }

    #[test]
    fn softmax_row_sums_to_one_and_keeps_nan() {
        // [0, ln 2, ln 4] -> weights 1:2:4 -> [1/7, 2/7, 4/7].
        let mut r = [0.0f32, std::f32::consts::LN_2, 2.0 * std::f32::consts::LN_2];
        softmax_row(&mut r);
        for (got, want) in r.iter().zip([1.0f32 / 7.0, 2.0 / 7.0, 4.0 / 7.0]) {
            assert!((got - want).abs() < 1e-6, "{r:?}");
        }
        // A NaN score (a diverged model) must not turn into a finite weight.
        let mut bad = [0.0f32, f32::NAN, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        softmax_row(&mut bad);
        assert!(bad.iter().all(|v| v.is_nan()), "{bad:?}");
    }
}
