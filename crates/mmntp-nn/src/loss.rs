//! Training losses (SPEC section 3): trajectory NLL with ground-truth head selection, the MMP
//! manoeuvre loss with winner-takes-all, and the MTP ablation's loss. The `paper` trajectory
//! form is teacher-forced and scores each displacement; the `position` form feeds the last
//! observed displacement at every step and scores the positions (see [`TrajNll`]).

use mmntp_tensor::{Reduction, Tensor};

use crate::config::{ModelConfig, TrajNll, Variant, HEAD_OUTPUTS, MANOEUVRE_CLASSES};
use crate::layers::ForwardCtx;
use crate::manoeuvre::ManoeuvreLayout;
use crate::model::{gaussian_params, MmntpModel};
use crate::sample::TrainingSample;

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
        }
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
    let trajectory = trajectory_gaussians(c, &selected, &batch.decoder_inputs)
        .bivariate_nll(&batch.nll_targets)
        .mean_all();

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
        .mul_scalar(0.5)
        .add_scalar(0.5)
        .gather(1, &winners)
        .reshape(&[b, c.change_periods]);
    let l_v = tau
        .sub(&batch.man_times)
        .square()
        .mul(&batch.time_mask)
        .sum_all()
        .div_scalar(b as f32);
    let manoeuvre = l_mode.add(&l_u).add(&l_v);
    Loss {
        trajectory: trajectory.item(),
        manoeuvre: manoeuvre.item(),
        total: trajectory.add(&manoeuvre),
    }
}

/// MTP: mode `n` is head `n` for every step; `n*` = the mode whose final position (sum of
/// mean displacements) is closest in L1 to the truth; `L = CE(mode, n*) + NLL(n*)`.
/// The Gaussians are [`trajectory_gaussians`], so in the `position` form the final position
/// is the last step's mean.
#[allow(clippy::needless_range_loop)]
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
    let winners: Vec<usize> = (0..b)
        .map(|i| {
            let mut truth = [0.0f32; 2];
            let mut ends = vec![[0.0f32; 2]; n];
            for t in 0..tp {
                for ch in 0..2 {
                    truth[ch] += y[(i * tp + t) * 2 + ch];
                    for (m, end) in ends.iter_mut().enumerate() {
                        let v = g[((i * tp + t) * n + m) * 5 + ch];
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
                .map(|e| (e[0] - truth[0]).abs() + (e[1] - truth[1]).abs())
                .collect();
            argmin(&dist)
        })
        .collect();
    let per_step: Vec<usize> = winners
        .iter()
        .flat_map(|&w| std::iter::repeat_n(w, tp))
        .collect();
    let trajectory = gauss
        .gather(2, &per_step)
        .reshape(&[b, tp, 5])
        .bivariate_nll(&batch.nll_targets)
        .mean_all();
    let manoeuvre = man
        .narrow(1, 0, n)
        .cross_entropy(&winners, None, Reduction::Mean);
    Loss {
        trajectory: trajectory.item(),
        manoeuvre: manoeuvre.item(),
        total: trajectory.add(&manoeuvre),
    }
}
