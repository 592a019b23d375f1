//! The first layers' q/k/v projections folded through the embeddings
//! (`InputFold`): same losses and gradients as the plain model in training mode, correct
//! gradients with dropout, deterministic training.

use crate::common;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::loss::{loss, Batch};
use mmntp_nn::model::{fold_pays, InputFold};
use mmntp_nn::train::{TrainConfig, Trainer};
use mmntp_nn::{MmntpModel, ModelConfig, Normalisation, ParamStore, Variant};

fn config() -> ModelConfig {
    common::medium()
}

fn model(c: &ModelConfig, store: &ParamStore, fold: InputFold) -> MmntpModel {
    let mut m = MmntpModel::new(c, store);
    m.input_fold = fold;
    m
}

#[test]
fn fold_pays_for_the_paper_preset_and_not_for_tiny_models() {
    // Paper encoder half-batch: 16 windows x 15 steps, 18 features, d 512, p 0.1:
    // fold = (18 + 15) 512 + 240 * 18 + 0.3 * 240 * 512 = 16896 + 4320 + 36864 = 58080
    // < 240 * 512 = 122880.
    assert!(fold_pays(240, 15, 18, 512, 0.1));
    // Decoder: 16 x 25 tokens, 2 inputs: (27) 512 + 800 + 0.3 * 400 * 512 = 76064 < 204800.
    assert!(fold_pays(400, 25, 2, 512, 0.1));
    // One window in eval: 33 * 512 + 270 = 17166 > 15 * 512 = 7680.
    assert!(!fold_pays(15, 15, 18, 512, 0.0));
    // Width 8 below the 18 features: never.
    assert!(!fold_pays(10_000, 15, 18, 8, 0.0));
}

/// Loss and gradients (in `params()` order) of one training-mode forward with dropout.
fn loss_and_grads(m: &MmntpModel, batch: &Batch, seed: u64) -> (f32, Vec<Vec<f32>>) {
    let l = loss(m, batch, &ForwardCtx::train(0.1, seed)).total;
    let g = l.backward();
    let grads = m
        .params()
        .iter()
        .map(|(_, t)| {
            g.get(t)
                .map_or_else(|| vec![0.0; t.numel()], |g| g.to_vec())
        })
        .collect();
    (l.item(), grads)
}

#[test]
fn folded_and_plain_models_agree_in_training_with_dropout() {
    let c = config();
    let store = ParamStore::init(&c, 11);
    let samples = common::samples(&c, 4, 5);
    let refs: Vec<_> = samples.iter().collect();
    let batch = Batch::new(&c, &refs);
    let (lp, gp) = loss_and_grads(&model(&c, &store, InputFold::Never), &batch, 3);
    let (lf, gf) = loss_and_grads(&model(&c, &store, InputFold::Always), &batch, 3);
    // The two sum in different orders, so they agree to rounding only. A wrong dropout mask
    // or seed would change the loss and gradients by a fraction of order p = 0.1; rounding
    // through two layers stays near 1e-6 of the values, so 1e-4 separates the two.
    assert!((lp - lf).abs() <= 1e-4 * lp.abs().max(1.0), "{lp} vs {lf}");
    let names: Vec<String> = model(&c, &store, InputFold::Never)
        .params()
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    let mut differ = false;
    assert_eq!((gp.len(), gf.len()), (names.len(), names.len()));
    for ((name, a), b) in names.iter().zip(&gp).zip(&gf) {
        let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x - y).abs() <= 1e-4 * scale,
                "{name}: {x} vs {y} (largest {scale})"
            );
            differ |= x != y;
        }
    }
    // Identical bits everywhere would mean the fold never ran.
    assert!(differ);
}

/// Central differences of the whole model's training loss (a fixed dropout mask) with both
/// first layers folded: every parameter, three coordinates each. The trajectory NLL is averaged
/// over the steps, as in tests/nn/model.rs: the paper's sum is 25 times larger and its f32 loss
/// differences drown the derivative in rounding.
#[test]
fn whole_model_gradient_check_with_the_fold_and_dropout() {
    for c in [
        common::tiny(2),
        ModelConfig {
            variant: Variant::Mtp,
            ..common::tiny(1)
        },
    ] {
        let c = ModelConfig {
            traj_reduction: mmntp_nn::TrajReduction::Mean,
            ..c
        };
        let samples = common::samples(&c, 3, 0);
        let refs: Vec<_> = samples.iter().collect();
        let batch = Batch::new(&c, &refs);
        let store = ParamStore::init(&c, 21);
        let loss_of = |s: &ParamStore| {
            loss(
                &model(&c, s, InputFold::Always),
                &batch,
                &ForwardCtx::train(0.1, 7),
            )
            .total
            .item()
        };
        let m = model(&c, &store, InputFold::Always);
        let (_, grads) = loss_and_grads(&m, &batch, 7);
        let eps = 3e-3f32;
        for (i, (name, t)) in m.params().iter().enumerate() {
            for j in [0, t.numel() / 2, t.numel() - 1] {
                let mut plus = store.clone();
                plus.iter_mut().nth(i).unwrap().data[j] += eps;
                let mut minus = store.clone();
                minus.iter_mut().nth(i).unwrap().data[j] -= eps;
                let numeric = (loss_of(&plus) - loss_of(&minus)) / (2.0 * eps);
                let a = grads[i][j];
                // As the plain model's check in tests/nn/model.rs.
                assert!(
                    (a - numeric).abs() <= 2e-3 + 3e-2 * numeric.abs(),
                    "{name}[{j}]: analytic {a}, numeric {numeric}"
                );
            }
        }
    }
}

fn trainer(threads: usize) -> Trainer {
    let tc = TrainConfig {
        batch_size: 8,
        warmup_steps: 10,
        threads,
        seed: 9,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    let mut t = Trainer::new(&config(), Normalisation::identity(18), tc).unwrap();
    t.model.input_fold = InputFold::Always;
    t
}

#[test]
fn folded_training_is_repeatable_and_independent_of_two_or_more_threads() {
    let data = common::samples(&config(), 12, 6);
    let run = |threads: usize| {
        let mut t = trainer(threads);
        t.run_steps(&data, 3, &mut |_| {}).unwrap();
        t.model.to_store()
    };
    let two = run(2);
    assert_eq!(run(2), two);
    assert_eq!(run(3), two);
    assert_ne!(
        two,
        trainer(2).model.to_store(),
        "training moved the weights"
    );
}
