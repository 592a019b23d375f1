//! Teacher-forced losses (SPEC section 3): trajectory NLL with ground-truth head selection,
//! the MMP manoeuvre loss with winner-takes-all, and the MTP ablation's loss.

use mmntp_tensor::{Reduction, Tensor};

use crate::config::{ModelConfig, Variant, HEAD_OUTPUTS, MANOEUVRE_CLASSES};
use crate::layers::ForwardCtx;
use crate::manoeuvre::ManoeuvreLayout;
use crate::model::{gaussian_params, MmntpModel};
use crate::sample::TrainingSample;

/// A mini-batch in tensor form.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[B, obs_len, features]`.
    pub inputs: Tensor,
    /// Teacher forcing: `[B, pred_len, 2]`, the targets shifted by one step, the first being
    /// the last observed displacement.
    pub decoder_inputs: Tensor,
    /// `[B, pred_len, 2]`.
    pub targets: Tensor,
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
            dec.extend_from_slice(&s.history_last);
            dec.extend_from_slice(&s.targets[..(tp - 1) * 2]);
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
        Self {
            inputs: Tensor::new(inputs, &[b, config.obs_len, config.features]),
            decoder_inputs: Tensor::new(dec, &[b, tp, 2]),
            targets: Tensor::new(targets, &[b, tp, 2]),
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
    let trajectory = gaussian_params(&selected)
        .bivariate_nll(&batch.targets)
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
#[allow(clippy::needless_range_loop)]
pub fn mtp_loss(model: &MmntpModel, batch: &Batch, ctx: &ForwardCtx) -> Loss {
    let c = &model.config;
    let (b, tp, n) = (batch.len(), c.pred_len, c.modes);
    let (memory, man) = model.encode(&batch.inputs, ctx);
    let raw = model
        .decode(&memory, &batch.decoder_inputs, ctx)
        .narrow(2, 0, n);
    let gauss = gaussian_params(&raw);
    let (g, y) = (gauss.data(), batch.targets.data());
    let winners: Vec<usize> = (0..b)
        .map(|i| {
            let mut truth = [0.0f32; 2];
            let mut ends = vec![[0.0f32; 2]; n];
            for t in 0..tp {
                for ch in 0..2 {
                    truth[ch] += y[(i * tp + t) * 2 + ch];
                    for (m, end) in ends.iter_mut().enumerate() {
                        end[ch] += g[((i * tp + t) * n + m) * 5 + ch];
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
        .bivariate_nll(&batch.targets)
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
