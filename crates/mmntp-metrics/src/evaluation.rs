//! One pass over a test set computing every metric of one model: [`evaluate`] returns an
//! [`Evaluation`].
//!
//! Samples are scored in parallel in fixed-size chunks whose partial sums are added in chunk
//! order, so the result is bit-for-bit the same whatever the number of threads.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::sample::{
    diversity_of, first_collision_step, first_offroad_step, manoeuvre_accuracy,
    mixture_nll_per_step, OverlapThresholds,
};
use crate::types::{GroundTruth, Manoeuvre, Prediction, TimeGrid};
use crate::validate::{validate, Available};

/// Samples per parallel work item; large enough to amortise scheduling, small enough to
/// balance two cores on a few thousand samples.
const CHUNK: usize = 256;

/// Which error a minRMSE-K value is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Convention {
    /// The reference's (TrajPred, the paper's tables): squared 2-D errors pooled over all
    /// samples and **all steps up to** the horizon, then the root. Headed "< h s".
    Cumulative,
    /// CS-LSTM / STDAN: squared 2-D errors at **exactly** the horizon step, pooled over
    /// samples, then the root. Headed "@ h s".
    AtHorizon,
}

impl Convention {
    pub const ALL: [Convention; 2] = [Convention::Cumulative, Convention::AtHorizon];

    /// The name used in tables and in `results.json`.
    pub fn name(self) -> &'static str {
        match self {
            Convention::Cumulative => "cumulative",
            Convention::AtHorizon => "at_horizon",
        }
    }

    /// Column heading of a horizon, telling the conventions apart at a glance.
    pub fn horizon_heading(self, horizon_s: f64) -> String {
        match self {
            Convention::Cumulative => format!("< {horizon_s} s"),
            Convention::AtHorizon => format!("@ {horizon_s} s"),
        }
    }

    pub fn description(self) -> &'static str {
        match self {
            Convention::Cumulative => {
                "cumulative: RMSE pooled over every step up to the horizon (reference, paper tables)"
            }
            Convention::AtHorizon => {
                "at horizon: RMSE of the position exactly at the horizon (CS-LSTM/STDAN)"
            }
        }
    }
}

/// How the best of the K most probable modes is picked for the displacement metrics
/// (minRMSE, minADE, minFDE, miss rate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ModeChoice {
    /// SPEC 5: per sample, per horizon and per metric, the mode with the lowest value of
    /// that very metric: cumulative minRMSE takes the mode with the least squared error summed
    /// over steps `1..=h`, at-horizon minRMSE and minFDE the mode closest at step `h`, minADE
    /// the mode with the least mean distance over `1..=h`. Every value is then a true
    /// minimum, so it never increases with K.
    #[default]
    PerHorizon,
    /// The reference code's choice (TrajPred `calc_minRMSE`): one mode per sample, the one
    /// with the least squared error summed over **all** predicted steps, used for every
    /// horizon and metric. Reproduces the reference's numbers; short-horizon values need not
    /// decrease with K.
    WholeTrajectory,
}

impl ModeChoice {
    /// The name used in reports (the same as in serialised configs).
    pub fn name(self) -> &'static str {
        match self {
            ModeChoice::PerHorizon => "per_horizon",
            ModeChoice::WholeTrajectory => "whole_trajectory",
        }
    }
}

/// Which modes CollisionRate and OffroadRate count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlausibilityModes {
    /// The `K` most probable modes (all of them when a model has fewer); the reference
    /// (TrajPredVis) counts the top 3.
    Top(usize),
    /// Every mode (the paper's words: "averaged over all modes").
    All,
}

impl PlausibilityModes {
    /// The reference's choice, the default.
    pub const REFERENCE: PlausibilityModes = PlausibilityModes::Top(3);

    /// How many of `n_modes` modes are counted.
    pub fn count(self, n_modes: usize) -> usize {
        match self {
            PlausibilityModes::Top(k) => k.clamp(1, n_modes.max(1)),
            PlausibilityModes::All => n_modes,
        }
    }

    /// A phrase for the tables: "the 3 most probable modes", "all modes".
    pub fn describe(self) -> String {
        match self {
            PlausibilityModes::Top(k) => format!("the {k} most probable modes"),
            PlausibilityModes::All => "all modes".into(),
        }
    }

    fn all() -> Self {
        PlausibilityModes::All
    }
}

/// What to compute: the time grid, the horizons and the thresholds. Deserialising fills
/// absent fields from [`Default`], so a config file need only name what it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EvalConfig {
    pub time: TimeGrid,
    /// Horizons in seconds, each a whole number of steps of `time` (default 1..5 s).
    pub horizons_s: Vec<f64>,
    /// A sample is a miss when its minFDE is strictly greater than this (default 2 m).
    pub miss_threshold_m: f64,
    /// div_K overlap thresholds (default 2 m lateral, 5 m longitudinal).
    pub overlap: OverlapThresholds,
    pub mode_choice: ModeChoice,
    /// The modes CollisionRate and OffroadRate count (default: the top 3, as the reference;
    /// absent in a serialised config: all, what was computed before the choice existed).
    #[serde(default = "PlausibilityModes::all")]
    pub plausibility_modes: PlausibilityModes,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            time: TimeGrid::default(),
            horizons_s: vec![1.0, 2.0, 3.0, 4.0, 5.0],
            miss_threshold_m: 2.0,
            overlap: OverlapThresholds::default(),
            mode_choice: ModeChoice::PerHorizon,
            plausibility_modes: PlausibilityModes::REFERENCE,
        }
    }
}

/// Displacement metrics of one set of samples, indexed `[K - 1][horizon index]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisplacementMetrics {
    pub min_rmse_cumulative: Vec<Vec<f64>>,
    pub min_rmse_at_horizon: Vec<Vec<f64>>,
    /// Mean over samples of the least mean 2-D distance over steps `1..=h`.
    pub min_ade: Vec<Vec<f64>>,
    /// Mean over samples of the least 2-D distance at step `h`.
    pub min_fde: Vec<Vec<f64>>,
    /// Fraction of samples whose minFDE exceeds the miss threshold.
    pub miss_rate: Vec<Vec<f64>>,
}

impl DisplacementMetrics {
    pub fn min_rmse(&self, convention: Convention, k: usize) -> Option<&[f64]> {
        let table = match convention {
            Convention::Cumulative => &self.min_rmse_cumulative,
            Convention::AtHorizon => &self.min_rmse_at_horizon,
        };
        k.checked_sub(1)
            .and_then(|i| table.get(i))
            .map(Vec::as_slice)
    }
}

/// minRMSE and friends over the samples of one manoeuvre class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassMetrics {
    pub class: Manoeuvre,
    pub n_samples: usize,
    /// `None` when the test set has no sample of this class.
    pub displacement: Option<DisplacementMetrics>,
}

/// The share of a calibrated 2-D Gaussian inside its 1-sigma ellipse: `1 - exp(-1/2)`.
pub const CALIBRATED_1_SIGMA: f64 = 0.393_469_340_287_366_6;
/// The share inside the 2-sigma ellipse: `1 - exp(-2)`.
pub const CALIBRATED_2_SIGMA: f64 = 0.864_664_716_763_387_3;
/// The median squared Mahalanobis distance of a calibrated 2-D Gaussian: `2 ln 2`.
pub const CALIBRATED_MEDIAN_MAHALANOBIS_SQ: f64 = std::f64::consts::LN_2 * 2.0;

/// Calibration of the most probable mode's position Gaussian at each horizon: where the true
/// position at exactly the horizon step falls, in squared Mahalanobis distance `d^2` (see
/// [`Covariance::mahalanobis_sq`](crate::Covariance::mahalanobis_sq)). Fractions in [0, 1],
/// indexed like the horizons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Samples with `d^2 <= 1` (inside the 1-sigma ellipse); 0.393 when calibrated.
    pub within_1_sigma: Vec<f64>,
    /// Samples with `d^2 <= 4` (inside the 2-sigma ellipse); 0.865 when calibrated.
    pub within_2_sigma: Vec<f64>,
    /// The median of `d^2` over samples (the mean of the two middle values for an even
    /// count); `2 ln 2 = 1.386` when calibrated.
    pub median_mahalanobis_sq: Vec<f64>,
}

impl Coverage {
    /// The shares inside the `sigma`-ellipse (1 or 2).
    pub fn within(&self, sigma: u32) -> Option<&[f64]> {
        match sigma {
            1 => Some(&self.within_1_sigma),
            2 => Some(&self.within_2_sigma),
            _ => None,
        }
    }

    /// From the `d^2` of every sample, `d2[sample * nh + horizon]`.
    fn of(d2: &[f64], nh: usize) -> Self {
        let n = d2.len() / nh;
        let mut c = Coverage {
            within_1_sigma: Vec::with_capacity(nh),
            within_2_sigma: Vec::with_capacity(nh),
            median_mahalanobis_sq: Vec::with_capacity(nh),
        };
        for j in 0..nh {
            if n == 0 {
                c.within_1_sigma.push(f64::NAN);
                c.within_2_sigma.push(f64::NAN);
                c.median_mahalanobis_sq.push(f64::NAN);
                continue;
            }
            let mut v: Vec<f64> = (0..n).map(|s| d2[s * nh + j]).collect();
            let share = |r2: f64| v.iter().filter(|&&d| d <= r2).count() as f64 / n as f64;
            c.within_1_sigma.push(share(1.0));
            c.within_2_sigma.push(share(4.0));
            v.sort_by(f64::total_cmp);
            let median = if n % 2 == 1 {
                v[n / 2]
            } else {
                (v[n / 2 - 1] + v[n / 2]) / 2.0
            };
            c.median_mahalanobis_sq.push(median);
        }
        c
    }
}

/// Every metric of one model on one test set. Rates and accuracies are fractions in [0, 1]
/// (tables and `results.json` show them in percent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub model: String,
    pub n_samples: usize,
    /// N, the number of modes of every prediction; K runs over `1..=n_modes`.
    pub n_modes: usize,
    pub config: EvalConfig,
    pub displacement: DisplacementMetrics,
    /// Per horizon; `None` when the predictions carry no covariances.
    pub mean_nll: Option<Vec<f64>>,
    /// Calibration of the most probable mode per horizon; `None` without covariances.
    #[serde(default)]
    pub coverage: Option<Coverage>,
    /// Indexed `[K - 1]`, over the whole predicted horizon; `None` without manoeuvre labels
    /// on both sides.
    pub max_acc: Option<Vec<f64>>,
    /// Indexed `[K - 2][horizon index]` for K = 2..=N, positions at the horizon step.
    pub div: Vec<Vec<f64>>,
    /// Per horizon: fraction of the counted modes ([`EvalConfig::plausibility_modes`]) of
    /// all samples colliding at some step up to it.
    pub collision_rate: Option<Vec<f64>>,
    /// Per horizon: fraction of the counted modes leaving the road at some step up to it.
    pub offroad_rate: Option<Vec<f64>>,
    /// LK, RLC, LLC in that order; `None` without true manoeuvre labels.
    pub per_manoeuvre: Option<Vec<ClassMetrics>>,
}

impl Evaluation {
    pub fn horizons_s(&self) -> &[f64] {
        &self.config.horizons_s
    }

    pub fn min_rmse(&self, convention: Convention, k: usize) -> Option<&[f64]> {
        self.displacement.min_rmse(convention, k)
    }

    pub fn div_k(&self, k: usize) -> Option<&[f64]> {
        k.checked_sub(2)
            .and_then(|i| self.div.get(i))
            .map(Vec::as_slice)
    }

    pub fn max_acc_k(&self, k: usize) -> Option<f64> {
        let i = k.checked_sub(1)?;
        self.max_acc.as_ref()?.get(i).copied()
    }

    /// Index of `horizon_s` among this evaluation's horizons (within 1e-9 s).
    pub fn horizon_index(&self, horizon_s: f64) -> Option<usize> {
        self.config
            .horizons_s
            .iter()
            .position(|&h| (h - horizon_s).abs() < 1e-9)
    }
}

/// Running sums of the displacement metrics, flattened `[k * n_horizons + j]`.
#[derive(Debug, Clone)]
struct DisplacementSums {
    n: usize,
    sse_cumulative: Vec<f64>,
    se_at_horizon: Vec<f64>,
    ade: Vec<f64>,
    fde: Vec<f64>,
    missed: Vec<f64>,
}

impl DisplacementSums {
    fn new(len: usize) -> Self {
        Self {
            n: 0,
            sse_cumulative: vec![0.0; len],
            se_at_horizon: vec![0.0; len],
            ade: vec![0.0; len],
            fde: vec![0.0; len],
            missed: vec![0.0; len],
        }
    }

    fn add(&mut self, other: &DisplacementSums) {
        self.n += other.n;
        let pairs = [
            (&mut self.sse_cumulative, &other.sse_cumulative),
            (&mut self.se_at_horizon, &other.se_at_horizon),
            (&mut self.ade, &other.ade),
            (&mut self.fde, &other.fde),
            (&mut self.missed, &other.missed),
        ];
        for (a, b) in pairs {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
    }

    fn finish(&self, n_modes: usize, horizon_steps: &[usize]) -> Option<DisplacementMetrics> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        let nh = horizon_steps.len();
        let per_k = |f: &dyn Fn(usize, usize) -> f64| -> Vec<Vec<f64>> {
            (0..n_modes)
                .map(|k| (0..nh).map(|j| f(k, j)).collect())
                .collect()
        };
        Some(DisplacementMetrics {
            min_rmse_cumulative: per_k(&|k, j| {
                (self.sse_cumulative[k * nh + j] / (n * horizon_steps[j] as f64)).sqrt()
            }),
            min_rmse_at_horizon: per_k(&|k, j| (self.se_at_horizon[k * nh + j] / n).sqrt()),
            min_ade: per_k(&|k, j| self.ade[k * nh + j] / n),
            min_fde: per_k(&|k, j| self.fde[k * nh + j] / n),
            miss_rate: per_k(&|k, j| self.missed[k * nh + j] / n),
        })
    }
}

#[derive(Debug, Clone)]
struct Sums {
    all: DisplacementSums,
    by_class: [DisplacementSums; 3],
    div: Vec<f64>,
    nll: Vec<f64>,
    /// Per sample, per horizon: the top mode's squared Mahalanobis distance.
    mahalanobis_sq: Vec<f64>,
    acc: Vec<f64>,
    collided: Vec<usize>,
    offroad: Vec<usize>,
}

impl Sums {
    fn new(n_modes: usize, nh: usize) -> Self {
        let len = n_modes * nh;
        Self {
            all: DisplacementSums::new(len),
            by_class: std::array::from_fn(|_| DisplacementSums::new(len)),
            div: vec![0.0; len],
            nll: vec![0.0; nh],
            mahalanobis_sq: Vec::new(),
            acc: vec![0.0; n_modes],
            collided: vec![0; nh],
            offroad: vec![0; nh],
        }
    }

    fn add(&mut self, other: &Sums) {
        self.all.add(&other.all);
        for (a, b) in self.by_class.iter_mut().zip(&other.by_class) {
            a.add(b);
        }
        let add_f = |a: &mut Vec<f64>, b: &Vec<f64>| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add_f(&mut self.div, &other.div);
        add_f(&mut self.nll, &other.nll);
        self.mahalanobis_sq.extend_from_slice(&other.mahalanobis_sq);
        add_f(&mut self.acc, &other.acc);
        let add_u =
            |a: &mut Vec<usize>, b: &Vec<usize>| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add_u(&mut self.collided, &other.collided);
        add_u(&mut self.offroad, &other.offroad);
    }
}

/// Fixed facts of one evaluation shared by every sample.
struct Context<'a> {
    config: &'a EvalConfig,
    available: Available,
    n_modes: usize,
    horizon_steps: Vec<usize>,
}

/// Adds one sample's contributions to `sums`; `one` is scratch space for its displacement
/// metrics (added to both the overall and its class's sums).
fn score_sample(
    ctx: &Context<'_>,
    prediction: &Prediction,
    truth: &GroundTruth,
    sums: &mut Sums,
    one: &mut DisplacementSums,
) {
    let n_modes = ctx.n_modes;
    let nh = ctx.horizon_steps.len();
    let steps = truth.positions.len();
    let order = prediction.modes_by_probability();
    let ranked: Vec<_> = order.iter().map(|&m| &prediction.modes[m]).collect();

    // Per ranked mode: squared error and distance per step, and their prefix sums.
    let mut sq = vec![0.0; n_modes * steps];
    let mut dist = vec![0.0; n_modes * steps];
    let mut sq_prefix = vec![0.0; n_modes * steps];
    let mut dist_prefix = vec![0.0; n_modes * steps];
    for (r, mode) in ranked.iter().enumerate() {
        let (mut s, mut d) = (0.0, 0.0);
        for t in 0..steps {
            let e2 = mode.positions[t].distance_sq(truth.positions[t]);
            let i = r * steps + t;
            sq[i] = e2;
            dist[i] = e2.sqrt();
            s += e2;
            d += dist[i];
            sq_prefix[i] = s;
            dist_prefix[i] = d;
        }
    }
    // WholeTrajectory: for each K, the (first) ranked mode with the least total squared error.
    let mut whole_best = Vec::with_capacity(n_modes);
    let mut best = 0;
    for r in 0..n_modes {
        if sq_prefix[r * steps + steps - 1] < sq_prefix[best * steps + steps - 1] {
            best = r;
        }
        whole_best.push(best);
    }

    one.n = 1;
    for (j, &h) in ctx.horizon_steps.iter().enumerate() {
        let last = h - 1;
        let ends: Vec<_> = ranked.iter().map(|m| m.positions[last]).collect();
        let (mut cum, mut at, mut ade, mut fde) =
            (f64::INFINITY, f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for (k, &whole) in whole_best.iter().enumerate() {
            let i = k * nh + j;
            match ctx.config.mode_choice {
                ModeChoice::PerHorizon => {
                    let base = k * steps;
                    cum = cum.min(sq_prefix[base + last]);
                    at = at.min(sq[base + last]);
                    ade = ade.min(dist_prefix[base + last] / h as f64);
                    fde = fde.min(dist[base + last]);
                }
                ModeChoice::WholeTrajectory => {
                    let base = whole * steps;
                    cum = sq_prefix[base + last];
                    at = sq[base + last];
                    ade = dist_prefix[base + last] / h as f64;
                    fde = dist[base + last];
                }
            }
            one.sse_cumulative[i] = cum;
            one.se_at_horizon[i] = at;
            one.ade[i] = ade;
            one.fde[i] = fde;
            one.missed[i] = (fde > ctx.config.miss_threshold_m) as u8 as f64;

            if k >= 1 {
                sums.div[i] += diversity_of(&ends[..=k], &ctx.config.overlap);
            }
        }
    }
    sums.all.add(one);
    if let Some(class) = truth.manoeuvre_class() {
        sums.by_class[class.label() as usize].add(one);
    }

    if ctx.available.mean_nll() {
        if let Some(nll) = mixture_nll_per_step(prediction, truth) {
            let mut prefix = 0.0;
            let mut j = 0;
            for (t, v) in nll.iter().enumerate() {
                prefix += v;
                while j < nh && ctx.horizon_steps[j] == t + 1 {
                    sums.nll[j] += prefix / (t + 1) as f64;
                    j += 1;
                }
            }
        }
    }
    if ctx.available.mean_nll() {
        let top = ranked[0];
        if let Some(covs) = &top.position_covariances {
            for &h in &ctx.horizon_steps {
                let t = h - 1;
                sums.mahalanobis_sq
                    .push(covs[t].mahalanobis_sq(top.positions[t], truth.positions[t]));
            }
        }
    }
    if ctx.available.max_acc() {
        let mut best = 0.0f64;
        for (k, mode) in ranked.iter().enumerate() {
            best = best.max(manoeuvre_accuracy(mode, truth).unwrap_or(0.0));
            sums.acc[k] += best;
        }
    }
    let count_by_horizon = |first: Option<usize>, counts: &mut Vec<usize>| {
        if let Some(f) = first {
            for (j, &h) in ctx.horizon_steps.iter().enumerate() {
                counts[j] += (f < h) as usize;
            }
        }
    };
    let counted = &ranked[..ctx.config.plausibility_modes.count(ranked.len())];
    if ctx.available.collision() {
        for mode in counted {
            count_by_horizon(first_collision_step(mode, truth), &mut sums.collided);
        }
    }
    if let (true, Some(road)) = (ctx.available.offroad(), &truth.road) {
        for mode in counted {
            count_by_horizon(first_offroad_step(mode, road), &mut sums.offroad);
        }
    }
}

/// Scores `predictions[i]` against `truths[i]` for every `i` and returns all metrics of the
/// model named `model`.
///
/// Metrics whose inputs are absent from every sample (covariances, manoeuvre labels, SV
/// boxes, road bounds) come back as `None`; an input present for some samples only is an
/// error, as is any malformed input (see [`MetricsError`]).
pub fn evaluate(
    model: impl Into<String>,
    predictions: &[Prediction],
    truths: &[GroundTruth],
    config: &EvalConfig,
) -> Result<Evaluation> {
    if config.horizons_s.is_empty() {
        return Err(MetricsError::InvalidConfig(
            "no horizons to evaluate".into(),
        ));
    }
    if !(config.miss_threshold_m.is_finite() && config.miss_threshold_m >= 0.0) {
        return Err(MetricsError::InvalidConfig(format!(
            "miss_threshold_m must be a finite number >= 0, got {}",
            config.miss_threshold_m
        )));
    }
    let overlap = config.overlap;
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !(non_negative(overlap.lat_m) && non_negative(overlap.long_m)) {
        return Err(MetricsError::InvalidConfig(format!(
            "div overlap thresholds must be finite numbers >= 0, got {} m lateral, {} m longitudinal",
            overlap.lat_m, overlap.long_m
        )));
    }
    let horizon_steps = config
        .horizons_s
        .iter()
        .map(|&h| config.time.horizon_steps(h))
        .collect::<Result<Vec<_>>>()?;
    if horizon_steps.windows(2).any(|w| w[0] >= w[1]) {
        return Err(MetricsError::InvalidConfig(format!(
            "horizons must be strictly increasing, got {:?}",
            config.horizons_s
        )));
    }
    let available = validate(predictions, truths, config.time.steps)?;
    let n_modes = predictions[0].modes.len();
    let nh = horizon_steps.len();
    let ctx = Context {
        config,
        available,
        n_modes,
        horizon_steps,
    };

    let partials: Vec<Sums> = predictions
        .par_chunks(CHUNK)
        .zip(truths.par_chunks(CHUNK))
        .map(|(ps, ts)| {
            let mut sums = Sums::new(n_modes, nh);
            let mut one = DisplacementSums::new(n_modes * nh);
            for (p, t) in ps.iter().zip(ts) {
                score_sample(&ctx, p, t, &mut sums, &mut one);
            }
            sums
        })
        .collect();
    let mut total = Sums::new(n_modes, nh);
    for part in &partials {
        total.add(part);
    }

    let n = predictions.len() as f64;
    let hs = &ctx.horizon_steps;
    let displacement = total
        .all
        .finish(n_modes, hs)
        .ok_or(MetricsError::NoSamples)?;
    let counted = config.plausibility_modes.count(n_modes) as f64;
    let rate = |counts: &[usize]| -> Vec<f64> {
        counts.iter().map(|&c| c as f64 / (n * counted)).collect()
    };
    Ok(Evaluation {
        model: model.into(),
        n_samples: predictions.len(),
        n_modes,
        config: config.clone(),
        displacement,
        mean_nll: available
            .mean_nll()
            .then(|| total.nll.iter().map(|s| s / n).collect()),
        coverage: available
            .mean_nll()
            .then(|| Coverage::of(&total.mahalanobis_sq, nh)),
        max_acc: available
            .max_acc()
            .then(|| total.acc.iter().map(|s| s / n).collect()),
        div: (1..n_modes)
            .map(|k| (0..nh).map(|j| total.div[k * nh + j] / n).collect())
            .collect(),
        collision_rate: available.collision().then(|| rate(&total.collided)),
        offroad_rate: available.offroad().then(|| rate(&total.offroad)),
        per_manoeuvre: available.true_manoeuvres.then(|| {
            Manoeuvre::ALL
                .iter()
                .zip(&total.by_class)
                .map(|(&class, sums)| ClassMetrics {
                    class,
                    n_samples: sums.n,
                    displacement: sums.finish(n_modes, hs),
                })
                .collect()
        }),
    })
}
