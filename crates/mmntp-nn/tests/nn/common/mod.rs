//! Synthetic normalised samples shared by the integration tests.
#![allow(dead_code)]

use mmntp_nn::{ModelConfig, TrainingSample};

/// The tiny model the whole-model tests use (every parameter checked by central
/// differences): d 8, 2 heads, ff 6, `layers` layers, 2 modes.
pub fn tiny(layers: usize) -> ModelConfig {
    ModelConfig {
        d_model: 8,
        heads: 2,
        ff: 6,
        layers,
        man_hidden: 5,
        modes: 2,
        ..ModelConfig::small()
    }
}

/// A model wide enough for the inference kernels' tiles and the training fold to matter:
/// d 32, 4 heads, ff 24, 2 layers, 3 modes.
pub fn medium() -> ModelConfig {
    ModelConfig {
        d_model: 32,
        heads: 4,
        ff: 24,
        layers: 2,
        man_hidden: 16,
        modes: 3,
        ..ModelConfig::small()
    }
}

/// Deterministic value in [0, 1) from an index (multiplicative hash).
pub fn value(i: usize) -> f32 {
    ((i as u64).wrapping_mul(2_654_435_761) % 10_007) as f32 / 10_007.0
}

/// `n` samples whose targets depend on the inputs, with lane changes in some of them.
pub fn samples(config: &ModelConfig, n: usize, salt: usize) -> Vec<TrainingSample> {
    (0..n)
        .map(|k| {
            let id = k + 1000 * salt;
            let inputs: Vec<f32> = (0..config.obs_len * config.features)
                .map(|i| value(id * 7919 + i))
                .collect();
            let kind = (id % 3) as u8;
            let lateral = match kind {
                1 => 0.3,
                2 => 0.7,
                _ => 0.5,
            };
            let targets: Vec<f32> = (0..config.pred_len)
                .flat_map(|t| {
                    [
                        lateral + 0.01 * t as f32 * (inputs[0] - 0.5),
                        0.4 + 0.2 * inputs[1],
                    ]
                })
                .collect();
            let change = config.pred_len / 3;
            let labels: Vec<u8> = (0..config.pred_len)
                .map(|t| if t < change { kind } else { 0 })
                .collect();
            let man_types: Vec<u8> = (0..config.type_positions())
                .map(|c| labels[config.type_position_step(c)])
                .collect();
            let (_, len0) = config.change_period(0);
            let mut man_times = vec![-1.0; config.change_periods];
            if kind != 0 {
                man_times[0] = change as f32 / len0 as f32;
            }
            TrainingSample {
                inputs,
                history_last: [0.5, 0.45],
                targets,
                labels,
                man_types,
                man_times,
            }
        })
        .collect()
}
