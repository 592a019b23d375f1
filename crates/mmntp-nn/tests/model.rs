//! The autograd model: gradients, agreement with the inference kernel, training behaviour,
//! data parallelism, divergence handling and bit-exact resume.

mod common;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::loss::{loss, Batch};
use mmntp_nn::model::gaussian_params;
use mmntp_nn::train::{TrainConfig, TrainEvent, Trainer};
use mmntp_nn::{MmntpModel, ModelConfig, Normalisation, ParamStore, Predictor, Variant};
use mmntp_tensor::Tensor;

fn tiny() -> ModelConfig {
    common::tiny(2)
}

fn loss_of(config: &ModelConfig, store: &ParamStore, batch: &Batch) -> f32 {
    loss(&MmntpModel::new(config, store), batch, &ForwardCtx::eval())
        .total
        .item()
}

fn gradient_check(config: ModelConfig) {
    let samples = common::samples(&config, 3, 0);
    let refs: Vec<_> = samples.iter().collect();
    let batch = Batch::new(&config, &refs);
    let store = ParamStore::init(&config, 21);
    let model = MmntpModel::new(&config, &store);
    let grads = loss(&model, &batch, &ForwardCtx::eval()).total.backward();
    let eps = 3e-3f32;
    let mut checked = 0;
    for (i, (name, t)) in model.params().iter().enumerate() {
        let analytic = grads
            .get(t)
            .map(|g| g.to_vec())
            .unwrap_or_else(|| vec![0.0; t.numel()]);
        // Three coordinates per tensor: first, last and one in the middle.
        for j in [0, t.numel() / 2, t.numel() - 1] {
            let mut plus = store.clone();
            plus.iter_mut().nth(i).unwrap().data[j] += eps;
            let mut minus = store.clone();
            minus.iter_mut().nth(i).unwrap().data[j] -= eps;
            let numeric =
                (loss_of(&config, &plus, &batch) - loss_of(&config, &minus, &batch)) / (2.0 * eps);
            let a = analytic[j];
            assert!(
                (a - numeric).abs() <= 2e-3 + 3e-2 * numeric.abs(),
                "{name}[{j}]: analytic {a}, numeric {numeric}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * store.len());
}

#[test]
fn whole_model_gradient_check_mmp() {
    gradient_check(tiny());
}

#[test]
fn whole_model_gradient_check_mtp() {
    gradient_check(ModelConfig {
        variant: Variant::Mtp,
        layers: 1,
        ..tiny()
    });
}

#[test]
fn visitor_names_match_the_state_dict_specs() {
    let c = tiny();
    let mut model = MmntpModel::new(&c, &ParamStore::init(&c, 1));
    let names: Vec<String> = model.params().into_iter().map(|(n, _)| n).collect();
    let specs: Vec<String> = mmntp_nn::params::param_specs(&c)
        .into_iter()
        .map(|s| s.name)
        .collect();
    assert_eq!(names, specs);
    assert_eq!(model.params_mut().len(), specs.len());
    assert_eq!(model.to_store(), ParamStore::init(&c, 1));
}

/// The fast path's autoregressive output, re-fed as teacher-forced inputs to the autograd
/// model (full causal prefix), must give the same Gaussians: this checks the inference
/// kernel, its KV cache and the model's forward against each other.
#[test]
fn inference_kernel_matches_the_autograd_forward() {
    let c = common::medium();
    let store = ParamStore::init(&c, 4);
    let model = MmntpModel::new(&c, &store);
    let predictor = Predictor::from_parts(&c, &Normalisation::identity(18), &store, 1);
    let samples = common::samples(&c, 2, 3);
    let windows: Vec<f32> = samples.iter().flat_map(|s| s.inputs.clone()).collect();
    let last: Vec<[f32; 2]> = samples.iter().map(|s| s.history_last).collect();
    let preds = predictor.predict(&windows, &last).unwrap();
    let mut worst = 0.0f32;
    for (b, p) in preds.iter().enumerate() {
        let x = Tensor::new(samples[b].inputs.clone(), &[1, c.obs_len, c.features]);
        let (memory, man) = mmntp_tensor::no_grad(|| model.encode(&x, &ForwardCtx::eval()));
        // The most probable mode has the largest logit.
        let top = p.modes[0].mode;
        let logits = &man.data()[..c.modes];
        assert!(logits.iter().all(|&l| l <= logits[top]));
        for m in &p.modes {
            let mut inputs = vec![last[b][0], last[b][1]];
            for g in &m.gaussians[..c.pred_len - 1] {
                inputs.extend_from_slice(&g[..2]);
            }
            let y_in = Tensor::new(inputs, &[1, c.pred_len, 2]);
            let raw = mmntp_tensor::no_grad(|| model.decode(&memory, &y_in, &ForwardCtx::eval()));
            let idx: Vec<usize> = m.step_manoeuvres.iter().map(|&l| l as usize).collect();
            let g = gaussian_params(&raw.gather(2, &idx)).to_vec();
            for (t, step) in m.gaussians.iter().enumerate() {
                for k in 0..5 {
                    worst = worst.max((step[k] - g[t * 5 + k]).abs());
                }
            }
        }
    }
    assert!(worst < 1e-5, "max difference {worst}");
}

fn trainer(config: &ModelConfig, threads: usize, dropout_free: bool) -> Trainer {
    let config = if dropout_free {
        ModelConfig {
            dropout: 0.0,
            ..config.clone()
        }
    } else {
        config.clone()
    };
    let tc = TrainConfig {
        batch_size: 8,
        warmup_steps: 10,
        threads,
        seed: 9,
        lr: 3e-3,
        ..TrainConfig::default()
    };
    Trainer::new(&config, Normalisation::identity(18), tc).unwrap()
}

#[test]
fn overfits_a_tiny_batch() {
    let c = ModelConfig {
        d_model: 32,
        heads: 4,
        ff: 32,
        man_hidden: 32,
        modes: 2,
        ..ModelConfig::small()
    };
    let data = common::samples(&c, 8, 1);
    let mut t = trainer(&c, 2, false);
    let mut losses = Vec::new();
    t.run_steps(&data, 300, &mut |e| {
        if let TrainEvent::Step { loss, .. } = e {
            losses.push(loss)
        }
    })
    .unwrap();
    let first = losses[0];
    let last = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
    // NLL can go below zero, so "a large factor" is stated on the loss above its floor of
    // -10 (NLL of sigma ~ 1e-2 fits plus manoeuvre CE ~ 0): it must fall several nats.
    assert!(last < first - 4.0, "first {first}, last {last}");
}

fn record(into: &mut Vec<f32>, e: TrainEvent) {
    if let TrainEvent::Step { loss, .. } = e {
        into.push(loss)
    }
}

#[test]
fn two_thread_gradients_equal_one_thread_without_dropout() {
    let c = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    };
    let data = common::samples(&c, 7, 2);
    let (mut one, mut two) = (trainer(&c, 1, true), trainer(&c, 2, true));
    let (mut la, mut lb) = (Vec::new(), Vec::new());
    one.run_steps(&data, 4, &mut |e| record(&mut la, e))
        .unwrap();
    two.run_steps(&data, 4, &mut |e| record(&mut lb, e))
        .unwrap();
    // Parameters are not compared: Adam turns the rounding noise of exactly-zero gradients
    // (the key bias, to which softmax is invariant) into full-size steps. Later losses
    // depend on every earlier update, so they catch a wrong half weighting.
    for (a, b) in la.iter().zip(&lb) {
        assert!((a - b).abs() < 1e-4 * a.abs().max(1.0), "{la:?} vs {lb:?}");
    }
    let b = two.model.to_store();
    // And two threads are repeatable.
    let mut again = trainer(&c, 2, true);
    again.run_steps(&data, 4, &mut |_| {}).unwrap();
    assert_eq!(again.model.to_store(), b);
    // Every count from 2 up splits the batch into the same two halves (docs/RELIABILITY.md):
    // 3 threads give the 2-thread run bit for bit, with dropout on as well.
    let mut three = trainer(&c, 3, true);
    three.run_steps(&data, 4, &mut |_| {}).unwrap();
    assert_eq!(three.model.to_store(), b);
    let (mut two, mut three) = (trainer(&c, 2, false), trainer(&c, 3, false));
    two.run_steps(&data, 4, &mut |_| {}).unwrap();
    three.run_steps(&data, 4, &mut |_| {}).unwrap();
    assert_eq!(three.model.to_store(), two.model.to_store());
}

#[test]
fn resume_continues_bit_exactly() {
    let c = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    };
    let data = common::samples(&c, 20, 4);
    let mut straight = trainer(&c, 1, false);
    straight.run_steps(&data, 7, &mut |_| {}).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.safetensors");
    let mut first = trainer(&c, 1, false);
    first.run_steps(&data, 3, &mut |_| {}).unwrap();
    first.save_state(&path).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(&path).unwrap();
    assert_eq!(resumed.step(), 3);
    resumed.run_steps(&data, 4, &mut |_| {}).unwrap();
    assert_eq!(resumed.model.to_store(), straight.model.to_store());
    assert_eq!(resumed.adam, straight.adam);
    assert_eq!(resumed.state, straight.state);
}

#[test]
fn non_finite_loss_stops_training_and_keeps_the_weights() {
    let c = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    };
    let data = common::samples(&c, 4, 5);
    let mut store = ParamStore::init(&c, 2);
    for p in store
        .iter_mut()
        .filter(|p| p.name.ends_with("trajectory_fc.bias"))
    {
        p.data[3] = 200.0; // sigma_lat = exp(200) = inf in f32
    }
    let tc = TrainConfig {
        batch_size: 4,
        threads: 1,
        ..TrainConfig::default()
    };
    let mut t = Trainer::from_store(&c, Normalisation::identity(18), tc, &store);
    let err = t.run_steps(&data, 1, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, mmntp_nn::NnError::Diverged { step: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("non-finite"));
    assert_eq!(t.model.to_store(), store);
    assert_eq!(t.step(), 0);
}

#[test]
fn fit_validates_keeps_the_best_and_stops_on_patience() {
    let c = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    };
    let (train, val) = (common::samples(&c, 16, 6), common::samples(&c, 6, 7));
    let dir = tempfile::tempdir().unwrap();
    let tc = TrainConfig {
        batch_size: 8,
        epochs: 4,
        patience: 1,
        lr: 0.0, // no learning: validation never improves after epoch 0
        threads: 1,
        out_dir: Some(dir.path().to_path_buf()),
        ..TrainConfig::default()
    };
    let mut t = Trainer::new(&c, Normalisation::identity(18), tc).unwrap();
    let mut vals = Vec::new();
    let report = t
        .fit(&train, &val, &mut |e| {
            if let TrainEvent::Epoch {
                val_min_rmse_5s, ..
            } = e
            {
                vals.push(val_min_rmse_5s)
            }
        })
        .unwrap();
    assert!(report.stopped_early, "{report:?}");
    assert_eq!(report.epochs, 2);
    assert_eq!(vals.len(), 2);
    assert_eq!(vals[0], vals[1]);
    assert!(vals[0].is_finite() && vals[0] > 0.0);
    assert_eq!(report.best, Some((vals[0], 0)));
    let best = mmntp_nn::load_checkpoint(&dir.path().join("best.safetensors")).unwrap();
    assert_eq!(best.params, t.model.to_store());
    assert!(dir.path().join("last.train.safetensors").exists());
}
