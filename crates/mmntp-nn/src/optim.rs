//! Adam on plain f32 slices and the warm-up / inverse-square-root learning-rate schedule.

use serde::{Deserialize, Serialize};

/// Adam hyper-parameters (PyTorch's defaults: 0.9, 0.999, 1e-8).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the denominator.
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam state: first and second moments per parameter tensor and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Hyper-parameters.
    pub config: AdamConfig,
    /// Steps taken so far.
    pub step: u64,
    /// First moments, one vector per parameter tensor.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero state for tensors of the given sizes.
    pub fn new(config: AdamConfig, sizes: impl IntoIterator<Item = usize>) -> Self {
        let sizes: Vec<usize> = sizes.into_iter().collect();
        Self {
            config,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step at learning rate `lr`, as `torch.optim.Adam` (no weight decay, no amsgrad).
    /// `params[i]` and `grads[i]` belong to tensor `i`.
    pub fn step<'a>(
        &mut self,
        params: impl IntoIterator<Item = &'a mut [f32]>,
        grads: &[&[f32]],
        lr: f32,
    ) {
        self.begin_step();
        for (i, p) in params.into_iter().enumerate() {
            self.update_tensor(i, p, grads[i], lr);
        }
    }

    /// Starts a step (advances the bias corrections); follow with one
    /// [`Self::update_tensor`] per tensor.
    pub fn begin_step(&mut self) {
        self.step += 1;
    }

    /// Updates tensor `i` within the current step.
    pub fn update_tensor(&mut self, i: usize, p: &mut [f32], g: &[f32], lr: f32) {
        update_slices(
            self.config,
            self.step,
            p,
            &mut self.m[i],
            &mut self.v[i],
            g,
            lr,
        );
    }

    /// Updates every parameter tensor within the current step, the tensors in parallel on
    /// the rayon pool: `params[i]` with gradient `grads[i]` (`None`: a zero gradient). Each
    /// value's arithmetic is that of [`Self::update_tensor`], so the split changes nothing.
    pub fn update_all(
        &mut self,
        params: Vec<&mut mmntp_tensor::Tensor>,
        grads: &[Option<&[f32]>],
        lr: f32,
    ) {
        self.update_selected(params, grads, &[], lr);
    }

    /// [`Self::update_all`] that leaves tensor `i` and its moments untouched where
    /// `frozen[i]` (a shorter `frozen` freezes nothing past its end).
    pub fn update_selected(
        &mut self,
        params: Vec<&mut mmntp_tensor::Tensor>,
        grads: &[Option<&[f32]>],
        frozen: &[bool],
        lr: f32,
    ) {
        use rayon::prelude::*;
        let (config, step) = (self.config, self.step);
        params
            .into_par_iter()
            .zip(self.m.par_iter_mut())
            .zip(self.v.par_iter_mut())
            .zip(grads.par_iter())
            .enumerate()
            .filter(|(i, _)| !frozen.get(*i).copied().unwrap_or(false))
            .for_each(|(_, (((p, m), v), g))| {
                let zeros;
                let g = match g {
                    Some(g) => *g,
                    None => {
                        zeros = vec![0.0f32; m.len()];
                        &zeros
                    }
                };
                p.update_data(|d| update_slices(config, step, d, m, v, g, lr));
            });
    }
}

/// Adam on one tensor's slices at step `step` (1-based).
fn update_slices(
    config: AdamConfig,
    step: u64,
    p: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    g: &[f32],
    lr: f32,
) {
    let AdamConfig { beta1, beta2, eps } = config;
    let t = step as i32;
    let bias1 = 1.0 - beta1.powi(t);
    let bias2_sqrt = (1.0 - beta2.powi(t)).sqrt();
    let step_size = lr / bias1;
    // Zipped slices (no bounds checks) so the loop vectorises; large tensors are split
    // across rayon threads. Each element's arithmetic is unchanged, so the result does
    // not depend on the split.
    let update = |p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| {
        mmntp_tensor::vectorised(|| {
            for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                *m = beta1 * *m + (1.0 - beta1) * g;
                *v = beta2 * *v + (1.0 - beta2) * g * g;
                *p -= step_size * *m / (v.sqrt() / bias2_sqrt + eps);
            }
        })
    };
    const CHUNK: usize = 1 << 16;
    if p.len() >= 2 * CHUNK {
        use rayon::prelude::*;
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| update(p, m, v, g));
    } else {
        update(p, m, v, g);
    }
}

/// How the learning rate falls after the warm-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decay {
    /// `base_lr * sqrt(warmup / step)` (SPEC 3): continuous at the end of the warm-up (a
    /// documented deviation from the reference code, [`Decay::Reference`]).
    #[default]
    InverseSqrt,
    /// The reference code's schedule (TrajPred `training_functions.py`): the warm-up's
    /// `base_lr * step / warmup` runs one step longer (to step `warmup + 1`), then
    /// `base_lr / sqrt(step + 1)`, a drop by `sqrt(warmup + 2)` (about 274 times for the
    /// paper's 75,000 steps).
    Reference,
    /// Half a cosine from `base_lr` at the end of the warm-up to `final_lr` at `total_steps`,
    /// then `final_lr`: a run of known length ends at a small rate.
    Cosine {
        /// Steps of the whole run, warm-up included.
        total_steps: u64,
        /// Rate at `total_steps` and after.
        final_lr: f32,
    },
}

/// Linear warm-up to `base_lr` over `warmup_steps`, then the [`Decay`]: every decay gives
/// `base_lr` at `step = warmup`, so the rate is continuous there.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LrSchedule {
    /// Peak learning rate (1e-3).
    pub base_lr: f32,
    /// Warm-up length in optimiser steps.
    pub warmup_steps: u64,
    /// What follows the warm-up.
    pub decay: Decay,
}

impl LrSchedule {
    /// Learning rate of optimiser step `step` (1-based).
    pub fn lr(&self, step: u64) -> f32 {
        let s = step.max(1) as f64;
        let w = self.warmup_steps.max(1) as f64;
        let base = self.base_lr as f64;
        if self.decay == Decay::Reference {
            return if s <= w + 1.0 {
                (base * s / w) as f32
            } else {
                (base / (s + 1.0).sqrt()) as f32
            };
        }
        if s <= w {
            return (base * s / w) as f32;
        }
        match self.decay {
            Decay::InverseSqrt | Decay::Reference => (base * (w / s).sqrt()) as f32,
            Decay::Cosine {
                total_steps,
                final_lr,
            } => {
                let total = total_steps as f64;
                let end = final_lr as f64;
                if s >= total || total <= w {
                    return final_lr;
                }
                let progress = (s - w) / (total - w);
                (end + (base - end) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())) as f32
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_matches_a_hand_computed_step() {
        // Step 1 with gradient g: m = 0.1 g, v = 0.001 g^2, m_hat = g, v_hat = g^2, so the update
        // is lr * g / (|g| + eps) = lr * sign(g) (up to eps).
        let mut adam = Adam::new(AdamConfig::default(), [2]);
        let mut p = vec![1.0f32, -2.0];
        adam.step([p.as_mut_slice()], &[&[0.5, -3.0]], 0.1);
        assert!(
            (p[0] - 0.9).abs() < 1e-6 && (p[1] + 1.9).abs() < 1e-6,
            "{p:?}"
        );
        // Step 2 with gradient 0 on tensor 0: m = 0.09 g1, m_hat = 0.09*0.5/0.19,
        // v = 0.999*0.001*0.25, v_hat = that / (1 - 0.999^2) = 0.25*0.000999/0.001999.
        adam.step([p.as_mut_slice()], &[&[0.0, -3.0]], 0.1);
        let m_hat = 0.09 * 0.5 / 0.19;
        let v_hat: f64 = 0.25 * 0.000999 / 0.001999;
        let expected = 0.9 - 0.1 * m_hat / (v_hat.sqrt() + 1e-8);
        assert!(
            (p[0] as f64 - expected).abs() < 1e-6,
            "{} vs {expected}",
            p[0]
        );
    }

    #[test]
    fn schedule_is_continuous_at_the_end_of_warm_up() {
        let s = LrSchedule {
            base_lr: 1e-3,
            warmup_steps: 100,
            decay: Decay::InverseSqrt,
        };
        assert!((s.lr(1) - 1e-5).abs() < 1e-9);
        assert!((s.lr(50) - 5e-4).abs() < 1e-9);
        assert!((s.lr(100) - 1e-3).abs() < 1e-9);
        assert!((s.lr(101) - 1e-3 * (100f32 / 101.0).sqrt()).abs() < 1e-9);
        assert!((s.lr(400) - 5e-4).abs() < 1e-9);
    }

    #[test]
    fn the_reference_schedule_drops_after_the_warm_up() {
        // TrajPred: lr = 1e-3 * k / W for k = 1 ..= W + 1, then 1e-3 / sqrt(k + 1); W = 4.
        let s = LrSchedule {
            base_lr: 1e-3,
            warmup_steps: 4,
            decay: Decay::Reference,
        };
        let close = |a: f32, b: f64| assert!((a as f64 - b).abs() < 1e-9, "{a} vs {b}");
        close(s.lr(1), 0.25e-3);
        close(s.lr(4), 1e-3);
        close(s.lr(5), 1.25e-3);
        close(s.lr(6), 1e-3 / 7f64.sqrt());
        close(s.lr(99), 1e-3 / 10.0);
        // The continuous default is sqrt(W / step) of the peak after the warm-up instead.
        let continuous = LrSchedule {
            decay: Decay::InverseSqrt,
            ..s
        };
        close(continuous.lr(5), 1e-3 * (4f64 / 5.0).sqrt());
        close(continuous.lr(100), 1e-3 * 0.2);
    }

    #[test]
    fn cosine_falls_from_the_peak_to_the_final_rate() {
        let s = LrSchedule {
            base_lr: 1e-3,
            warmup_steps: 10,
            decay: Decay::Cosine {
                total_steps: 110,
                final_lr: 1e-5,
            },
        };
        assert!((s.lr(5) - 5e-4).abs() < 1e-9);
        assert!((s.lr(10) - 1e-3).abs() < 1e-9);
        // Half way through the decay: the mean of the two ends.
        assert!((s.lr(60) - (1e-3 + 1e-5) / 2.0).abs() < 1e-8);
        // A quarter: end + (base - end) (1 + cos(pi / 4)) / 2.
        let quarter = 1e-5 + (1e-3 - 1e-5) * 0.5 * (1.0 + std::f64::consts::FRAC_1_SQRT_2);
        assert!((s.lr(35) as f64 - quarter).abs() < 1e-8);
        assert_eq!(s.lr(110), 1e-5);
        assert_eq!(s.lr(500), 1e-5);
        assert!((11..110).all(|k| s.lr(k + 1) <= s.lr(k)));
    }

    #[test]
    fn frozen_tensors_keep_their_values_and_moments() {
        let mut adam = Adam::new(AdamConfig::default(), [2, 2]);
        let mut a = mmntp_tensor::Tensor::new(vec![1.0, 2.0], &[2]);
        let mut b = mmntp_tensor::Tensor::new(vec![3.0, 4.0], &[2]);
        adam.begin_step();
        let g: [&[f32]; 2] = [&[0.5, 0.5], &[0.5, 0.5]];
        adam.update_selected(
            vec![&mut a, &mut b],
            &[Some(g[0]), Some(g[1])],
            &[true],
            0.1,
        );
        assert_eq!(a.to_vec(), vec![1.0, 2.0]);
        assert_eq!(adam.m[0], vec![0.0, 0.0]);
        assert!((b.data()[0] - 2.9).abs() < 1e-6 && (b.data()[1] - 3.9).abs() < 1e-6);
    }
}
