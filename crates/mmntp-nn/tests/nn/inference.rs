//! The fast inference path against the autograd forward, the unfolded reference.
//!
//! The predictor folds the first decoder layer's projections into the 2-wide input, replaces
//! cross-attention by per-target tables, runs SIMD kernels and splits work over two threads:
//! every one of those must leave the predictions of the plain model unchanged. Each
//! configuration below exercises a different shape of the folds (one and two layers, two head
//! widths, one and six modes, one and three targets).

use crate::common;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::manoeuvre::decode_modes;
use mmntp_nn::model::gaussian_params;
use mmntp_nn::{MmntpModel, ModelConfig, Normalisation, ParamStore, Predictor};
use mmntp_tensor::Tensor;

/// Largest difference, relative to `1 + |reference|`, between the predictor (`threads` 1 and
/// 2) and the autograd model, over probabilities and every step's Gaussian. Each mode's
/// decoder run is teacher-forced with the predictor's own fed-back means, so a difference at
/// one step cannot hide behind, or be blamed on, an earlier one.
fn worst_difference(c: &ModelConfig, targets: usize, seed: u64) -> f32 {
    let store = ParamStore::init(c, seed);
    let model = MmntpModel::new(c, &store);
    let samples = common::samples(c, targets, seed as usize);
    let windows: Vec<f32> = samples.iter().flat_map(|s| s.inputs.clone()).collect();
    let last: Vec<[f32; 2]> = samples.iter().map(|s| s.history_last).collect();
    let rel = |a: f32, b: f32| (a - b).abs() / (1.0 + b.abs());
    let mut worst = 0.0f32;
    for threads in [1, 2] {
        let predictor = Predictor::from_parts(c, &Normalisation::identity(18), &store, threads);
        let preds = predictor.predict(&windows, &last).unwrap();
        assert_eq!(preds.len(), targets);
        for (b, p) in preds.iter().enumerate() {
            let x = Tensor::new(samples[b].inputs.clone(), &[1, c.obs_len, c.features]);
            let (memory, man) = mmntp_tensor::no_grad(|| model.encode(&x, &ForwardCtx::eval()));
            let reference = decode_modes(c, man.data());
            assert_eq!(p.modes.len(), c.modes);
            for m in &p.modes {
                let r = &reference[m.mode];
                worst = worst.max(rel(m.probability, r.probability));
                // Types are argmaxes: they agree unless two logits tie to within rounding,
                // which these seeded weights do not produce.
                assert_eq!(m.manoeuvre.types, r.vector.types, "mode {}", m.mode);
                let mut inputs = vec![last[b][0], last[b][1]];
                for g in &m.gaussians[..c.pred_len - 1] {
                    inputs.extend_from_slice(&g[..2]);
                }
                let y_in = Tensor::new(inputs, &[1, c.pred_len, 2]);
                let raw =
                    mmntp_tensor::no_grad(|| model.decode(&memory, &y_in, &ForwardCtx::eval()));
                let idx: Vec<usize> = m.step_manoeuvres.iter().map(|&l| l as usize).collect();
                let g = gaussian_params(&raw.gather(2, &idx)).to_vec();
                for (t, step) in m.gaussians.iter().enumerate() {
                    for k in 0..5 {
                        worst = worst.max(rel(step[k], g[t * 5 + k]));
                    }
                }
            }
        }
    }
    worst
}

#[test]
fn folded_inference_matches_the_autograd_forward_across_configs() {
    let mut seed = 20;
    for layers in [1, 2] {
        for (d_model, heads) in [(64, 4), (32, 2)] {
            for modes in [1, 6] {
                for targets in [1, 3] {
                    let c = ModelConfig {
                        d_model,
                        heads,
                        ff: 24,
                        layers,
                        man_hidden: 16,
                        modes,
                        ..ModelConfig::small()
                    };
                    seed += 1;
                    let worst = worst_difference(&c, targets, seed);
                    assert!(
                        worst < 1e-5,
                        "layers {layers} d {d_model} heads {heads} N {modes} targets {targets}: \
                         relative difference {worst}"
                    );
                }
            }
        }
    }
}
