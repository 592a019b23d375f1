//! Training losses (SPEC section 3): trajectory NLL with ground-truth head selection, the MMP
//! manoeuvre loss with winner-takes-all, and the MTP ablation's loss. The `paper` trajectory
//! form is teacher-forced and scores each displacement; the `position` form feeds the last
//! observed displacement at every step and scores the positions (see [`TrajNll`]). The
//! paper's and the reference code's variants of the reductions and of the change-time loss
//! are [`TrajReduction`] and [`TimeLoss`]; the MTP winner's distance is [`MtpWinner`].

use mmntp_tensor::{Reduction, Tensor};

use crate::config::{
    ModelConfig, MtpWinner, TimeLoss, TrajNll, TrajReduction, Variant, HEAD_OUTPUTS,
    MANOEUVRE_CLASSES,
};
use crate::layers::ForwardCtx;
use crate::manoeuvre::{ManoeuvreLayout, TAU_OFFSET, TAU_SCALE};
use crate::model::{gaussian_params, MmntpModel};
use crate::sample::{Normalisation, TrainingSample};

/// A mini-batch in tensor form.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[B, obs_len, features]`.
    pub inputs: Tensor,
    /// `[B, pred_len, 2]`. `paper` form (teacher forcing): the targets shifted by one step,
    /// the first being the last observed displacement; `position` form: the last observed
    /// displacement at every step.
    pub decoder_inputs: Tensor,
    /// `[B, pred_len, 2]` per-step displacements.
    pub targets: Tensor,
    /// What the trajectory NLL scores, `[B, pred_len, 2]`: the displacements (`paper`) or
    /// their running sums, the positions (`position`).
    pub nll_targets: Tensor,
    /// `B * pred_len` per-step labels.
    pub labels: Vec<usize>,
    /// `B * (C + 1)` type targets.
    pub man_types: Vec<usize>,
    /// `[B, C]` true change times (`-1` replaced by 0 where masked).
    pub man_times: Tensor,
    /// `[B, C]`: 1 where the period has a change, 0 where its time is `-1`.
    pub time_mask: Tensor,
    /// Metres per normalised unit of each target channel (`target_max - target_min`): the
    /// MTP winner's [`MtpWinner::Metres`] distance. `[1, 1]` from [`Batch::new`];
    /// [`Batch::with_normalisation`] sets the checkpoint's.
    pub target_range: [f32; 2],
}

impl Batch {
    /// Stacks validated samples.
    pub fn new(config: &ModelConfig, samples: &[&TrainingSample]) -> Self {
        let (b, tp) = (samples.len(), config.pred_len);
        let mut inputs = Vec::with_capacity(b * config.obs_len * config.features);
        let mut dec = Vec::with_capacity(b * tp * 2);
        let mut targets = Vec::with_capacity(b * tp * 2);
        let (mut labels, mut types, mut times, mut mask) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in samples {
            inputs.extend_from_slice(&s.inputs);
            match config.traj_nll {
                TrajNll::Paper => {
                    dec.extend_from_slice(&s.history_last);
                    dec.extend_from_slice(&s.targets[..(tp - 1) * 2]);
                }
                TrajNll::Position => (0..tp).for_each(|_| dec.extend_from_slice(&s.history_last)),
            }
            targets.extend_from_slice(&s.targets);
            labels.extend(s.labels.iter().map(|&l| l as usize));
            types.extend(s.man_types.iter().map(|&l| l as usize));
            for &t in &s.man_times {
                let valid = t >= 0.0;
                times.push(if valid { t } else { 0.0 });
                mask.push(if valid { 1.0 } else { 0.0 });
            }
        }
        let c = config.change_periods;
        let nll_targets = match config.traj_nll {
            TrajNll::Paper => targets.clone(),
            TrajNll::Position => running_sums(&targets, tp),
        };
        Self {
            inputs: Tensor::new(inputs, &[b, config.obs_len, config.features]),
            decoder_inputs: Tensor::new(dec, &[b, tp, 2]),
            targets: Tensor::new(targets, &[b, tp, 2]),
            nll_targets: Tensor::new(nll_targets, &[b, tp, 2]),
            labels,
            man_types: types,
            man_times: Tensor::new(times, &[b, c]),
            time_mask: Tensor::new(mask, &[b, c]),
            target_range: [1.0, 1.0],
        }
    }

    /// The batch with the target ranges of `norm` (what the trainer uses).
    pub fn with_normalisation(mut self, norm: &Normalisation) -> Self {
        self.target_range = [norm.target_range(0), norm.target_range(1)];
        self
    }

    /// Batch size.
    pub fn len(&self) -> usize {
        self.inputs.dim(0)
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Running sums over the steps of `[B, tp, 2]` values (row-major).
fn running_sums(values: &[f32], tp: usize) -> Vec<f32> {
    let mut out = values.to_vec();
    for row in out.chunks_exact_mut(tp * 2) {
        for t in 1..tp {
            for ch in 0..2 {
                row[t * 2 + ch] += row[(t - 1) * 2 + ch];
            }
        }
    }
    out
}

/// Running sums along dimension 1 (the steps) of `x [B, T, ...]`: the product with a
/// lower-triangular matrix of ones, differentiable through the existing ops.
pub fn cumsum_steps(x: &Tensor) -> Tensor {
    let shape = x.shape().to_vec();
    let (r, t) = (shape.len(), shape[1]);
    // Steps last: [B, rest..., T], flattened to rows of T.
    let mut perm: Vec<usize> = (0..r).filter(|&d| d != 1).collect();
    perm.push(1);
    let moved = x.permute(&perm);
    let moved_shape = moved.shape().to_vec();
    let rows = moved.numel() / t;
    let mut lower = vec![0.0f32; t * t];
    for i in 0..t {
        for j in 0..=i {
            lower[i * t + j] = 1.0;
        }
    }
    // out[row, i] = sum_j x[row, j] L[i, j] = sum_{j <= i} x[row, j].
    let summed = moved
        .reshape(&[rows, t])
        .matmul_t(&Tensor::new(lower, &[t, t]))
        .reshape(&moved_shape);
    // Back: dimension r - 1 returns to position 1.
    let back: Vec<usize> = (0..r)
        .map(|d| match d {
            0 => 0,
            1 => r - 1,
            _ => d - 1,
        })
        .collect();
    summed.permute(&back)
}

/// The Gaussians the trajectory NLL scores, `[B, T, (modes,) 5]`, from the selected raw head
/// outputs: [`gaussian_params`], plus the decoder inputs on the means with `cv_residual`,
/// with the means summed over the steps into positions in the `position` form.
pub fn trajectory_gaussians(config: &ModelConfig, raw: &Tensor, decoder_inputs: &Tensor) -> Tensor {
    let g = gaussian_params(raw);
    if !config.cv_residual && config.traj_nll == TrajNll::Paper {
        return g;
    }
    let ax = g.rank() - 1;
    let mut means = g.narrow(ax, 0, 2);
    if config.cv_residual {
        let inputs = if g.rank() == 4 {
            decoder_inputs.unsqueeze(2)
        } else {
            decoder_inputs.clone()
        };
        means = means.add(&inputs);
    }
    if config.traj_nll == TrajNll::Position {
        means = cumsum_steps(&means);
    }
    Tensor::cat(&[&means, &g.narrow(ax, 2, 3)], ax)
}

/// The trajectory NLL `[B, T]` reduced by the config's [`TrajReduction`]: the sum over the
/// steps (`sum`) or their mean (`mean`), averaged over the batch.
pub fn reduce_trajectory_nll(config: &ModelConfig, nll: &Tensor) -> Tensor {
    match config.traj_reduction {
        TrajReduction::Sum => nll.sum_all().div_scalar(nll.dim(0) as f32),
        TrajReduction::Mean => nll.mean_all(),
    }
}

/// Added under the square root of [`TimeLoss::Paper`]'s norm, so that its gradient stays
/// finite (zero) for a sample without a change: the norm of such a sample is `1e-6`.
pub const TIME_NORM_EPS: f32 = 1e-12;

/// The change-time loss of the winning modes: `tau` and the true times are `[B, C]`
/// normalised times, `mask` 1 where the period has a change; averaged over the batch.
pub fn time_loss(config: &ModelConfig, tau: &Tensor, times: &Tensor, mask: &Tensor) -> Tensor {
    let b = tau.dim(0);
    let squared = tau.sub(times).square();
    match config.time_loss {
        TimeLoss::Paper => squared
            .mul(mask)
            .sum(&[1], false)
            .add_scalar(TIME_NORM_EPS)
            .sqrt()
            .sum_all()
            .div_scalar(b as f32),
        TimeLoss::Reference => {
            // (len_i (tau_i - V_i))^2: the error in frames of the period's length.
            let c = config.change_periods;
            let frames: Vec<f32> = mask
                .data()
                .iter()
                .enumerate()
                .map(|(k, &m)| {
                    let len = config.change_period(k % c).1 as f32;
                    m * len * len
                })
                .collect();
            squared
                .mul(&Tensor::new(frames, &[b, c]))
                .sum_all()
                .div_scalar(b as f32)
        }
        TimeLoss::NormalisedSquared => squared.mul(mask).sum_all().div_scalar(b as f32),
    }
}

/// A loss and its parts (means over the batch).
#[derive(Clone, Debug)]
pub struct Loss {
    /// The scalar to differentiate.
    pub total: Tensor,
    /// Trajectory NLL.
    pub trajectory: f32,
    /// Manoeuvre part (MMP: mode CE + type CE + time loss; MTP: mode CE).
    pub manoeuvre: f32,
}

/// The training loss of the model's variant on `batch`.
pub fn loss(model: &MmntpModel, batch: &Batch, ctx: &ForwardCtx) -> Loss {
    match model.config.variant {
        Variant::Mmntp => mmp_loss(model, batch, ctx),
        Variant::Mtp => mtp_loss(model, batch, ctx),
    }
}

fn argmin(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v < values[best] {
            best = i;
        }
    }
    best
}

/// `L_traj + CE(mode, n*) + L_U(n*) + L_V(n*)` with `n* = argmin_n L_U(n)`.
pub fn mmp_loss(model: &MmntpModel, batch: &Batch, ctx: &ForwardCtx) -> Loss {
    let c = &model.config;
    let (b, tp) = (batch.len(), c.pred_len);
    let (memory, man) = model.encode(&batch.inputs, ctx);
    let raw = model.decode(&memory, &batch.decoder_inputs, ctx);
    let selected = raw.gather(2, &batch.labels).reshape(&[b, tp, HEAD_OUTPUTS]);
    let trajectory = reduce_trajectory_nll(
        c,
        &trajectory_gaussians(c, &selected, &batch.decoder_inputs)
            .bivariate_nll(&batch.nll_targets),
    );

    let lay = ManoeuvreLayout::new(c);
    let (n, p) = (lay.modes, lay.positions);
    let type_logits = man
        .narrow(1, n, n * p * MANOEUVRE_CLASSES)
        .reshape(&[b * n * p, MANOEUVRE_CLASSES]);
    let type_targets: Vec<usize> = (0..b)
        .flat_map(|i| (0..n).flat_map(move |_| (0..p).map(move |k| (i, k))))
        .map(|(i, k)| batch.man_types[i * p + k])
        .collect();
    let type_ce = type_logits
        .cross_entropy(&type_targets, None, Reduction::None)
        .reshape(&[b, n, p])
        .sum(&[2], false);
    let winners: Vec<usize> = type_ce.data().chunks_exact(n).map(argmin).collect();
    let l_u = type_ce.gather(1, &winners).mean_all();
    let l_mode = man
        .narrow(1, 0, n)
        .cross_entropy(&winners, None, Reduction::Mean);
    let tau = man
        .narrow(1, lay.change_time(0, 0), n * c.change_periods)
        .reshape(&[b, n, c.change_periods]);
    let tau = tau
        .mul_scalar(TAU_SCALE)
        .add_scalar(TAU_OFFSET)
        .gather(1, &winners)
        .reshape(&[b, c.change_periods]);
    let l_v = time_loss(c, &tau, &batch.man_times, &batch.time_mask);
    let manoeuvre = l_mode.add(&l_u).add(&l_v);
    Loss {
        trajectory: trajectory.item(),
        manoeuvre: manoeuvre.item(),
        total: trajectory.add(&manoeuvre),
    }
}

/// What [`mtp_winners`] compares.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WinnerDistance {
    /// The final position, with `scale[0] |dx| + scale[1] |dy|` (the target ranges for metres,
    /// ones for normalised units).
    FinalPosition { scale: [f32; 2] },
    /// The last step's displacement, `|dx| + |dy|` in normalised units (the reference's rule).
    LastDisplacement,
}

impl WinnerDistance {
    /// The distance of `rule` for a batch whose targets span `target_range` (m).
    pub fn of(rule: MtpWinner, target_range: [f32; 2]) -> Self {
        match rule {
            // Normalised sums differ from metres by the channel's range (the minima cancel
            // in the difference of two sums over the same steps).
            MtpWinner::Metres => Self::FinalPosition {
                scale: target_range,
            },
            MtpWinner::Normalised => Self::FinalPosition { scale: [1.0, 1.0] },
            MtpWinner::Reference => Self::LastDisplacement,
        }
    }
}

/// The MTP winners `n*` of a batch: `gaussians` is `[B, T, N, 5]` (means first), `targets`
/// `[B, T, 2]` displacements, both normalised. The means are per-step displacements
/// (`summed`: the final position is their sum) or positions (the `position` form: the final
/// position is the last step's mean, the last displacement the difference of the last two).
#[allow(clippy::needless_range_loop)]
pub fn mtp_winners(
    gaussians: &[f32],
    targets: &[f32],
    [b, tp, n]: [usize; 3],
    summed: bool,
    distance: WinnerDistance,
) -> Vec<usize> {
    let (g, y) = (gaussians, targets);
    let mean = |i: usize, t: usize, m: usize, ch: usize| g[((i * tp + t) * n + m) * 5 + ch];
    (0..b)
        .map(|i| {
            let last = tp - 1;
            if distance == WinnerDistance::LastDisplacement {
                let dist: Vec<f32> = (0..n)
                    .map(|m| {
                        (0..2)
                            .map(|ch| {
                                let step = if summed || last == 0 {
                                    mean(i, last, m, ch)
                                } else {
                                    mean(i, last, m, ch) - mean(i, last - 1, m, ch)
                                };
                                (step - y[(i * tp + last) * 2 + ch]).abs()
                            })
                            .sum()
                    })
                    .collect();
                return argmin(&dist);
            }
            let WinnerDistance::FinalPosition { scale } = distance else {
                unreachable!("the other distance returned above")
            };
            let mut truth = [0.0f32; 2];
            let mut ends = vec![[0.0f32; 2]; n];
            for t in 0..tp {
                for ch in 0..2 {
                    truth[ch] += y[(i * tp + t) * 2 + ch];
                    for (m, end) in ends.iter_mut().enumerate() {
                        let v = mean(i, t, m, ch);
                        if summed {
                            end[ch] += v;
                        } else {
                            end[ch] = v;
                        }
                    }
                }
            }
            let dist: Vec<f32> = ends
                .iter()
                .map(|e| scale[0] * (e[0] - truth[0]).abs() + scale[1] * (e[1] - truth[1]).abs())
                .collect();
            argmin(&dist)
        })
        .collect()
}

/// MTP: mode `n` is head `n` for every step; `n*` = the mode whose final position (sum of
/// mean displacements) is closest in L1 to the truth, in metres or in normalised units
/// ([`MtpWinner`]); `L = CE(mode, n*) + NLL(n*)`. The Gaussians are
/// [`trajectory_gaussians`], so in the `position` form the final position is the last step's
/// mean. With `N = 1` this is a plain encoder-decoder: the LK head at every step and a mode
/// loss of 0.
pub fn mtp_loss(model: &MmntpModel, batch: &Batch, ctx: &ForwardCtx) -> Loss {
    let c = &model.config;
    let (b, tp, n) = (batch.len(), c.pred_len, c.modes);
    let (memory, man) = model.encode(&batch.inputs, ctx);
    let raw = model
        .decode(&memory, &batch.decoder_inputs, ctx)
        .narrow(2, 0, n);
    let gauss = trajectory_gaussians(c, &raw, &batch.decoder_inputs);
    let summed = c.traj_nll == TrajNll::Paper;
    let (g, y) = (gauss.data(), batch.targets.data());
    let distance = WinnerDistance::of(c.mtp_winner, batch.target_range);
    let winners = mtp_winners(g, y, [b, tp, n], summed, distance);
    let per_step: Vec<usize> = winners
        .iter()
        .flat_map(|&w| std::iter::repeat_n(w, tp))
        .collect();
    let trajectory = reduce_trajectory_nll(
        c,
        &gauss
            .gather(2, &per_step)
            .reshape(&[b, tp, 5])
            .bivariate_nll(&batch.nll_targets),
    );
    let manoeuvre = man
        .narrow(1, 0, n)
        .cross_entropy(&winners, None, Reduction::Mean);
    Loss {
        trajectory: trajectory.item(),
        manoeuvre: manoeuvre.item(),
        total: trajectory.add(&manoeuvre),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two samples, periods of 12 and 13 steps (the paper's): sample 0 changes in period 0
    /// only (tau 0.5 against V 0.25), sample 1 in both (0.9 against 0.5, 0.0 against 0.6).
    fn times() -> (Tensor, Tensor, Tensor) {
        (
            Tensor::param(vec![0.5, 0.2, 0.9, 0.0], &[2, 2]),
            Tensor::new(vec![0.25, 0.0, 0.5, 0.6], &[2, 2]),
            Tensor::new(vec![1.0, 0.0, 1.0, 1.0], &[2, 2]),
        )
    }

    fn with_time_loss(time_loss: TimeLoss) -> ModelConfig {
        ModelConfig {
            time_loss,
            ..ModelConfig::paper()
        }
    }

    #[test]
    fn change_time_losses_are_the_hand_worked_values() {
        let (tau, v, mask) = times();
        let value = |rule| time_loss(&with_time_loss(rule), &tau, &v, &mask).item();
        // Paper, eq. 7: (|0.25| + sqrt(0.4^2 + 0.6^2)) / 2 = (0.25 + 0.7211103) / 2.
        let paper = value(TimeLoss::Paper);
        assert!((paper - 0.485_555_1).abs() < 1e-5, "{paper}");
        // Normalised squared: (0.0625 + 0.16 + 0.36) / 2.
        let squared = value(TimeLoss::NormalisedSquared);
        assert!((squared - 0.29125).abs() < 1e-6, "{squared}");
        // Reference, frames: (144 * 0.0625 + 144 * 0.16 + 169 * 0.36) / 2 = (9 + 23.04 + 60.84) / 2.
        let reference = value(TimeLoss::Reference);
        assert!((reference - 46.44).abs() < 1e-3, "{reference}");
    }

    /// Central differences of `f` at `x` against the analytic gradient `g`.
    fn check_gradient(x: &[f32], g: &[f32], f: &dyn Fn(&[f32]) -> f32) {
        let eps = 1e-3f32;
        for j in 0..x.len() {
            let (mut plus, mut minus) = (x.to_vec(), x.to_vec());
            plus[j] += eps;
            minus[j] -= eps;
            let numeric = (f(&plus) - f(&minus)) / (2.0 * eps);
            assert!(
                (g[j] - numeric).abs() <= 1e-3 + 1e-2 * numeric.abs(),
                "[{j}]: analytic {}, numeric {numeric}",
                g[j]
            );
        }
    }

    #[test]
    fn change_time_losses_pass_a_finite_difference_check() {
        let (tau, v, mask) = times();
        for rule in [
            TimeLoss::Paper,
            TimeLoss::Reference,
            TimeLoss::NormalisedSquared,
        ] {
            let c = with_time_loss(rule);
            let grads = time_loss(&c, &tau, &v, &mask).backward();
            let g = grads.get(&tau).unwrap().to_vec();
            // The masked period gets no gradient.
            assert_eq!(g[1], 0.0, "{rule:?}");
            check_gradient(tau.data(), &g, &|x| {
                time_loss(&c, &Tensor::new(x.to_vec(), &[2, 2]), &v, &mask).item()
            });
        }
        // A sample without any change: the norm's gradient is 0, not NaN.
        let c = with_time_loss(TimeLoss::Paper);
        let tau = Tensor::param(vec![0.3, 0.7], &[1, 2]);
        let none = Tensor::new(vec![0.0, 0.0], &[1, 2]);
        let grads = time_loss(&c, &tau, &none, &none).backward();
        assert_eq!(grads.get(&tau).map(|g| g.to_vec()), Some(vec![0.0, 0.0]));
    }

    #[test]
    fn the_trajectory_nll_is_summed_or_averaged_over_the_steps() {
        // [B 2, T 3]: sum over steps 6 and 15, over the batch 10.5; mean 3.5.
        let nll = Tensor::param(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
        let reduce = |traj_reduction| {
            let c = ModelConfig {
                traj_reduction,
                ..ModelConfig::paper()
            };
            let l = reduce_trajectory_nll(&c, &nll);
            let g = l.backward().get(&nll).unwrap().to_vec();
            (l.item(), g)
        };
        let (sum, g_sum) = reduce(TrajReduction::Sum);
        assert_eq!(sum, 10.5);
        assert!(g_sum.iter().all(|&g| g == 0.5));
        let (mean, g_mean) = reduce(TrajReduction::Mean);
        assert_eq!(mean, 3.5);
        assert!(g_mean.iter().all(|&g| (g - 1.0 / 6.0).abs() < 1e-7));
    }

    #[test]
    fn the_mtp_winner_is_the_closest_final_position_in_metres() {
        // One sample, one step, two modes; the truth's displacement is (0, 0). Mode 0 ends
        // 0.3 off laterally, mode 1 0.1 off longitudinally (normalised). With ranges of
        // 1 m (lateral) and 10 m (longitudinal): 0.3 m against 1.0 m, so mode 0 wins in metres;
        // in normalised units 0.3 against 0.1, mode 1.
        let g = [0.3, 0.0, 1.0, 1.0, 0.0, 0.0, 0.1, 1.0, 1.0, 0.0];
        let y = [0.0, 0.0];
        let metres = WinnerDistance::FinalPosition { scale: [1.0, 10.0] };
        let normalised = WinnerDistance::FinalPosition { scale: [1.0, 1.0] };
        assert_eq!(mtp_winners(&g, &y, [1, 1, 2], true, metres), vec![0]);
        assert_eq!(mtp_winners(&g, &y, [1, 1, 2], true, normalised), vec![1]);
    }

    #[test]
    fn the_reference_mtp_winner_is_the_closest_last_displacement() {
        // One sample, three steps, two modes; the truth moves (0, 1) per step (normalised),
        // so it ends at (0, 3) with a last displacement of (0, 1). Mode 0 ends exactly at
        // (0, 3) but its last step moves 0.5; mode 1 ends 1.0 short and its last step moves 1.
        let y = [0.0, 1.0, 0.0, 1.0, 0.0, 1.0];
        // [T, N, 5] means as given, sigmas 1, rho 0.
        let gaussians = |means: [[[f32; 2]; 2]; 3]| -> Vec<f32> {
            means
                .iter()
                .flat_map(|modes| modes.iter().flat_map(|m| [m[0], m[1], 1.0, 1.0, 0.0]))
                .collect()
        };
        // The `position` form: means are positions.
        let positions = gaussians([
            [[0.0, 1.0], [0.0, 0.5]],
            [[0.0, 2.5], [0.0, 1.0]],
            [[0.0, 3.0], [0.0, 2.0]],
        ]);
        // The displacement form: the same motion as per-step displacements.
        let displacements = gaussians([
            [[0.0, 1.0], [0.0, 0.5]],
            [[0.0, 1.5], [0.0, 0.5]],
            [[0.0, 0.5], [0.0, 1.0]],
        ]);
        let final_position = WinnerDistance::FinalPosition { scale: [1.0, 1.0] };
        for (g, summed) in [(&positions, false), (&displacements, true)] {
            let winner = |d| mtp_winners(g, &y, [1, 3, 2], summed, d);
            assert_eq!(winner(final_position), vec![0], "summed {summed}");
            assert_eq!(
                winner(WinnerDistance::LastDisplacement),
                vec![1],
                "summed {summed}"
            );
        }
        assert_eq!(
            WinnerDistance::of(MtpWinner::Reference, [2.0, 30.0]),
            WinnerDistance::LastDisplacement
        );
        assert_eq!(
            WinnerDistance::of(MtpWinner::Metres, [2.0, 30.0]),
            WinnerDistance::FinalPosition { scale: [2.0, 30.0] }
        );
    }
}
