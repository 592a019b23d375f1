//! The predictor against itself: the KV cache, the two threads, the batching and the metres.

use super::{Decoding, Prediction, Predictor};
use crate::config::ModelConfig;
use crate::params::ParamStore;
use crate::sample::Normalisation;

fn tiny() -> (ModelConfig, ParamStore) {
    let c = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 12,
        layers: 2,
        man_hidden: 10,
        modes: 3,
        ..ModelConfig::small()
    };
    let p = ParamStore::init(&c, 11);
    (c, p)
}

fn inputs(b: usize, c: &ModelConfig) -> (Vec<f32>, Vec<[f32; 2]>) {
    let w = (0..b * c.obs_len * c.features)
        .map(|i| ((i * 37 % 101) as f32) / 101.0)
        .collect();
    let l = (0..b).map(|i| [0.3 + 0.1 * i as f32, 0.6]).collect();
    (w, l)
}

/// The largest difference of two prediction lists, after checking that they have the same
/// number of predictions, modes and steps (and at least one of each).
fn max_diff(a: &[Prediction], b: &[Prediction]) -> f32 {
    assert!(!a.is_empty());
    assert_eq!(a.len(), b.len(), "predictions");
    let mut m = 0.0f32;
    for (pa, pb) in a.iter().zip(b) {
        assert!(!pa.modes.is_empty());
        assert_eq!(pa.modes.len(), pb.modes.len(), "modes");
        for (ma, mb) in pa.modes.iter().zip(&pb.modes) {
            assert_eq!(ma.mode, mb.mode);
            assert!(!ma.gaussians.is_empty());
            assert_eq!(ma.gaussians.len(), mb.gaussians.len(), "steps");
            assert_eq!(ma.positions_m.len(), mb.positions_m.len(), "steps");
            for (ga, gb) in ma.gaussians.iter().zip(&mb.gaussians) {
                for k in 0..5 {
                    m = m.max((ga[k] - gb[k]).abs());
                }
            }
        }
    }
    m
}

#[test]
fn kv_cache_equals_full_prefix_recomputation() {
    let (c, p) = tiny();
    let pred = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1);
    let (w, l) = inputs(2, &c);
    let cached = pred.predict_with(&w, &l, Decoding::KvCache).unwrap();
    let full = pred.predict_with(&w, &l, Decoding::FullPrefix).unwrap();
    let diff = max_diff(&cached, &full);
    assert!(diff < 1e-5, "max difference {diff}");
    assert_eq!(cached[0].modes.len(), 3);
    assert!(cached[0]
        .modes
        .windows(2)
        .all(|m| m[0].probability >= m[1].probability));
}

#[test]
fn two_threads_give_the_same_predictions() {
    let (c, p) = tiny();
    let (w, l) = inputs(3, &c);
    let one = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1)
        .predict(&w, &l)
        .unwrap();
    let two = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 2)
        .predict(&w, &l)
        .unwrap();
    assert!(max_diff(&one, &two) < 1e-6);
}

#[test]
fn batched_modes_and_targets_equal_one_at_a_time() {
    let (c, p) = tiny();
    let pred = Predictor::from_parts(&c, &Normalisation::identity(18), &p, 1);
    let (w, l) = inputs(3, &c);
    let (memory, man) = pred.encode(&w, 3);
    let per = c.modes;
    let mut manoeuvres = vec![0u8; 3 * per * c.pred_len];
    for (r, m) in manoeuvres.chunks_exact_mut(c.pred_len).enumerate() {
        // Distinct per-row manoeuvres so that mixing rows up would show.
        for (t, v) in m.iter_mut().enumerate() {
            *v = ((r + t / 9) % 3) as u8;
        }
    }
    let first: Vec<_> = (0..3 * per).map(|r| l[r / per]).collect();
    let together = pred.decode(
        &memory,
        3,
        &first,
        &manoeuvres,
        |r| r / per,
        Decoding::KvCache,
    );
    for r in 0..3 * per {
        let alone = pred.decode(
            &memory,
            3,
            &first[r..r + 1],
            &manoeuvres[r * c.pred_len..(r + 1) * c.pred_len],
            |_| r / per,
            Decoding::KvCache,
        );
        assert_eq!(alone.len(), c.pred_len, "row {r}");
        assert!(together.len() >= (r + 1) * c.pred_len);
        for (a, b) in alone.iter().zip(&together[r * c.pred_len..]) {
            for k in 0..5 {
                assert!((a[k] - b[k]).abs() < 1e-6, "row {r}: {a:?} vs {b:?}");
            }
        }
    }
    // And the encoder: target 1 alone gives the same manoeuvre output as in the batch.
    let (_, man1) = pred.encode(&w[c.obs_len * c.features..2 * c.obs_len * c.features], 1);
    let lay = c.manoeuvre_outputs();
    assert_eq!(man1.len(), lay);
    assert_eq!(man.len(), 3 * lay);
    for (a, b) in man1.iter().zip(&man[lay..2 * lay]) {
        assert!((a - b).abs() < 1e-5);
    }
}

#[test]
fn positions_are_cumulative_denormalised_displacements() {
    let (c, p) = tiny();
    let norm = Normalisation {
        target_min: [-1.0, 0.5],
        target_max: [1.0, 4.5],
        ..Normalisation::identity(18)
    };
    let pred = Predictor::from_parts(&c, &norm, &p, 1);
    let (w, l) = inputs(1, &c);
    let out = pred.predict(&w, &l).unwrap();
    let m = &out[0].modes[0];
    // Step 0 lat: mu * 2 - 1; long: mu * 4 + 0.5; step 1 adds its own displacement.
    let g0 = m.gaussians[0];
    let g1 = m.gaussians[1];
    assert!((m.positions_m[0][0] - (g0[0] * 2.0 - 1.0)).abs() < 1e-6);
    assert!((m.positions_m[1][1] - (g0[1] * 4.0 + 0.5 + g1[1] * 4.0 + 0.5)).abs() < 1e-5);
    assert!((m.sigmas_m[1][0] - g1[2] * 2.0).abs() < 1e-6);
    assert!(pred.predict(&w[1..], &l).is_err());
}
