//! The autograd model: gradients, agreement with the inference kernel, training behaviour,
//! data parallelism, divergence handling and bit-exact resume.

use crate::common;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::loss::{loss, Batch};
use mmntp_nn::model::gaussian_params;
use mmntp_nn::train::{TrainConfig, TrainEvent, Trainer};
use mmntp_nn::{MmntpModel, ModelConfig, Normalisation, ParamStore, Predictor, TrajNll, Variant};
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
    gradient_check_with(config, 3e-3);
}

/// [`gradient_check`] with central differences of step `eps`. The trajectory NLL is averaged
/// over the steps here: the paper's sum is 25 times larger, and at that size the f32 loss
/// differences drown the derivative in rounding (the sum is the mean times `T`, checked exactly
/// in `loss::tests`). The change-time loss is the config's (the paper's norm by default).
fn gradient_check_with(config: ModelConfig, eps: f32) {
    let config = ModelConfig {
        traj_reduction: mmntp_nn::TrajReduction::Mean,
        ..config
    };
    let samples = common::samples(&config, 3, 0);
    let refs: Vec<_> = samples.iter().collect();
    let batch = Batch::new(&config, &refs);
    let store = ParamStore::init(&config, 21);
    let model = MmntpModel::new(&config, &store);
    let grads = loss(&model, &batch, &ForwardCtx::eval()).total.backward();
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
    kernel_matches_the_autograd_forward(&common::medium());
}

/// The MTP branch of inference (SPEC 3, MTP): mode `n` is head `n` at every step, its
/// manoeuvre types all `n` and its change times -1; its Gaussians are the autograd forward's.
/// With one mode it is the paper's N = 1, the plain encoder-decoder of the ablation (`ED-N1`):
/// the LK head at every step, whatever the manoeuvre generator says.
#[test]
fn mtp_inference_uses_head_n_for_mode_n_and_matches_the_autograd_forward() {
    for modes in [3, 1] {
        mtp_inference_uses_head_n(modes);
    }
}

fn mtp_inference_uses_head_n(modes: usize) {
    let c = ModelConfig {
        variant: Variant::Mtp,
        modes,
        ..common::medium()
    };
    let store = ParamStore::init(&c, 6);
    let predictor = Predictor::from_parts(&c, &Normalisation::identity(18), &store, 1);
    let samples = common::samples(&c, 2, 5);
    let windows: Vec<f32> = samples.iter().flat_map(|s| s.inputs.clone()).collect();
    let last: Vec<[f32; 2]> = samples.iter().map(|s| s.history_last).collect();
    let preds = predictor.predict(&windows, &last).unwrap();
    assert_eq!(preds.len(), 2);
    for p in &preds {
        assert_eq!(p.modes.len(), modes);
        for m in &p.modes {
            let n = m.mode as u8;
            assert_eq!(m.step_manoeuvres, vec![n; c.pred_len]);
            assert_eq!(m.manoeuvre.types, vec![n; c.change_periods + 1]);
            assert_eq!(m.manoeuvre.change_times, vec![-1.0; c.change_periods]);
        }
    }
    kernel_matches_the_autograd_forward(&c);
}

fn kernel_matches_the_autograd_forward(c: &ModelConfig) {
    let c = c.clone();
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
    assert_eq!(la.len(), 4, "one loss per step");
    assert_eq!(lb.len(), la.len());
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

/// The `position` form with the constant-velocity residual (the short runs' form).
fn position_form(c: ModelConfig) -> ModelConfig {
    ModelConfig {
        traj_nll: TrajNll::Position,
        cv_residual: true,
        ..c
    }
}

#[test]
fn whole_model_gradient_check_position_form() {
    // 8 predicted steps: the position NLL sums the steps' means, and over 25 steps its
    // curvature (the error of a central difference in f32) outgrows the check's tolerance.
    gradient_check_with(
        position_form(ModelConfig {
            pred_len: 8,
            ..tiny()
        }),
        2e-3,
    );
    gradient_check(ModelConfig {
        cv_residual: true,
        ..tiny()
    });
}

#[test]
fn whole_model_gradient_check_position_form_mtp() {
    gradient_check(position_form(ModelConfig {
        variant: Variant::Mtp,
        layers: 1,
        ..tiny()
    }));
}

#[test]
fn cumsum_steps_is_the_running_sum_over_steps() {
    let (b, t, m) = (2, 4, 3);
    let x: Vec<f32> = (0..b * t * m * 2).map(|i| common::value(i) - 0.5).collect();
    let sums = mmntp_nn::loss::cumsum_steps(&Tensor::new(x.clone(), &[b, t, m, 2])).to_vec();
    for i in 0..b {
        for k in 0..m * 2 {
            let mut acc = 0.0f32;
            for s in 0..t {
                let at = (i * t + s) * m * 2 + k;
                acc += x[at];
                assert!((sums[at] - acc).abs() < 1e-6, "[{i}, {s}, {k}]");
            }
        }
    }
}

/// In the position form every decoder input is the last observed displacement, so the
/// autograd decoder fed that sequence must give the predictor's Gaussians; with the residual
/// the means are the input plus the head, and the predictor's position spreads are its own
/// sigmas (not running sums).
#[test]
fn inference_kernel_matches_the_autograd_forward_in_the_position_form() {
    let c = position_form(common::medium());
    let store = ParamStore::init(&c, 4);
    let model = MmntpModel::new(&c, &store);
    let predictor = Predictor::from_parts(&c, &Normalisation::identity(18), &store, 2);
    let samples = common::samples(&c, 3, 3);
    let windows: Vec<f32> = samples.iter().flat_map(|s| s.inputs.clone()).collect();
    let last: Vec<[f32; 2]> = samples.iter().map(|s| s.history_last).collect();
    let preds = predictor.predict(&windows, &last).unwrap();
    let mut worst = 0.0f32;
    for (b, p) in preds.iter().enumerate() {
        let x = Tensor::new(samples[b].inputs.clone(), &[1, c.obs_len, c.features]);
        let (memory, _) = mmntp_tensor::no_grad(|| model.encode(&x, &ForwardCtx::eval()));
        let y_in: Vec<f32> = (0..c.pred_len).flat_map(|_| last[b]).collect();
        let y_in = Tensor::new(y_in, &[1, c.pred_len, 2]);
        let raw = mmntp_tensor::no_grad(|| model.decode(&memory, &y_in, &ForwardCtx::eval()));
        for m in &p.modes {
            let idx: Vec<usize> = m.step_manoeuvres.iter().map(|&l| l as usize).collect();
            let g = gaussian_params(&raw.gather(2, &idx)).to_vec();
            let mut pos = [0.0f32; 2];
            for (t, step) in m.gaussians.iter().enumerate() {
                let expected = [
                    g[t * 5] + last[b][0],
                    g[t * 5 + 1] + last[b][1],
                    g[t * 5 + 2],
                    g[t * 5 + 3],
                    g[t * 5 + 4],
                ];
                for k in 0..5 {
                    worst = worst.max((step[k] - expected[k]).abs());
                }
                pos[0] += expected[0];
                pos[1] += expected[1];
                worst = worst.max((m.positions_m[t][0] - pos[0]).abs());
                worst = worst.max((m.positions_m[t][1] - pos[1]).abs());
                let spread = m.position_covariances_m[t];
                worst = worst.max((spread[0] - expected[2]).abs());
                worst = worst.max((spread[2] - expected[4]).abs());
            }
        }
    }
    assert!(worst < 1e-5, "max difference {worst}");
}

/// The paper form's position spreads are the running sums of the step Gaussians.
#[test]
fn paper_form_position_spreads_are_running_sums() {
    let c = common::medium();
    let store = ParamStore::init(&c, 5);
    let predictor = Predictor::from_parts(&c, &Normalisation::identity(18), &store, 1);
    let samples = common::samples(&c, 1, 8);
    let p = predictor
        .predict(&samples[0].inputs, &[samples[0].history_last])
        .unwrap();
    let m = &p[0].modes[0];
    let (mut va, mut vb, mut cov) = (0.0f64, 0.0f64, 0.0f64);
    assert_eq!(m.gaussians.len(), m.position_covariances_m.len());
    for (g, s) in m.gaussians.iter().zip(&m.position_covariances_m) {
        va += (g[2] as f64).powi(2);
        vb += (g[3] as f64).powi(2);
        cov += g[4] as f64 * g[2] as f64 * g[3] as f64;
        assert!((s[0] as f64 - va.sqrt()).abs() < 1e-5);
        assert!((s[1] as f64 - vb.sqrt()).abs() < 1e-5);
        assert!((s[2] as f64 - cov / (va.sqrt() * vb.sqrt())).abs() < 1e-5);
    }
}

#[test]
fn frozen_parameters_stay_bit_identical() {
    let c = position_form(ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    });
    let data = common::samples(&c, 12, 9);
    let tc = TrainConfig {
        batch_size: 4,
        threads: 1,
        freeze: vec!["encoder_embedding.".into(), "transformer_encoder.".into()],
        ..TrainConfig::default()
    };
    let start = ParamStore::init(&c, 3);
    let mut t = Trainer::from_store(&c, Normalisation::identity(18), tc, &start);
    t.run_steps(&data, 3, &mut |_| {}).unwrap();
    let after = t.model.to_store();
    let (mut frozen, mut moved) = (0, 0);
    assert_eq!(start.iter().count(), after.iter().count());
    for (a, b) in start.iter().zip(after.iter()) {
        if a.name.starts_with("encoder_embedding.") || a.name.starts_with("transformer_encoder.") {
            assert_eq!(a.data, b.data, "{} changed", a.name);
            frozen += 1;
        } else if a.data != b.data {
            moved += 1;
        }
    }
    assert!(frozen >= 8, "{frozen} frozen tensors");
    assert!(moved > 10, "only {moved} tensors trained");
}

#[test]
fn max_steps_ends_the_run_and_cosine_reaches_the_final_rate() {
    let c = position_form(ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 8,
        ..ModelConfig::small()
    });
    let (train, val) = (common::samples(&c, 16, 6), common::samples(&c, 4, 7));
    let tc = TrainConfig {
        batch_size: 4,
        epochs: 10,
        threads: 1,
        warmup_steps: 2,
        max_steps: Some(6),
        decay: mmntp_nn::optim::Decay::Cosine {
            total_steps: 6,
            final_lr: 1e-5,
        },
        ..TrainConfig::default()
    };
    let mut t = Trainer::new(&c, Normalisation::identity(18), tc).unwrap();
    let report = t.fit(&train, &val, &mut |_| {}).unwrap();
    // 4 batches per epoch: epoch 0 whole, epoch 1 cut after 2 steps and validated.
    assert_eq!((report.steps, report.epochs), (6, 2));
    assert_eq!(t.schedule().lr(6), 1e-5);
}

/// SPEC section 7's tensor names, copied from the SPEC as brace patterns (`{i}` a layer), and
/// the shapes its layout rules give (`Linear(in, out).weight` is `[out, in]`,
/// `in_proj_weight` `[3d, d]`): the checkpoint's full name set, checked without torch.
#[test]
fn checkpoint_names_and_shapes_are_spec_section_7() {
    const PATTERNS: [&str; 9] = [
        "encoder_embedding.{weight,bias}",
        "transformer_encoder.layers.{i}.self_attn.{in_proj_weight,in_proj_bias,out_proj.weight,out_proj.bias}",
        "transformer_encoder.layers.{i}.{linear1,linear2,norm1,norm2}.{weight,bias}",
        "decoder_embedding.{weight,bias}",
        "transformer_decoder.layers.{i}.{self_attn,multihead_attn}.{in_proj_weight,in_proj_bias,out_proj.weight,out_proj.bias}",
        "transformer_decoder.layers.{i}.{linear1,linear2,norm1,norm2,norm3}.{weight,bias}",
        "dec_man_fc1.{weight,bias}",
        "dec_man_fc2.{weight,bias}",
        "{lk,rlc,llc}_trajectory_fc.{weight,bias}",
    ];
    // The copy is the SPEC's text, where the SPEC is at hand.
    let spec = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/docs/SPEC.md"
    ));
    match std::fs::read_to_string(spec) {
        Ok(text) => {
            for p in PATTERNS {
                assert!(text.contains(&format!("`{p}`")), "not in the SPEC: {p}");
            }
        }
        Err(_) => mmntp_io::report_skip(&format!(
            "{} is absent: the patterns are not compared with it",
            spec.display()
        )),
    }
    /// Every expansion of the first `{a,b,...}` group, recursively; `{i}` is each layer.
    fn expand(pattern: &str, layers: usize) -> Vec<String> {
        let Some(open) = pattern.find('{') else {
            return vec![pattern.to_string()];
        };
        let close = open + pattern[open..].find('}').unwrap();
        let inner = &pattern[open + 1..close];
        let choices: Vec<String> = if inner == "i" {
            (0..layers).map(|i| i.to_string()).collect()
        } else {
            inner.split(',').map(str::to_string).collect()
        };
        choices
            .iter()
            .flat_map(|c| {
                expand(
                    &format!("{}{c}{}", &pattern[..open], &pattern[close + 1..]),
                    layers,
                )
            })
            .collect()
    }
    let c = ModelConfig {
        d_model: 8,
        heads: 2,
        ff: 12,
        layers: 2,
        man_hidden: 6,
        modes: 3,
        ..ModelConfig::small()
    };
    let (d, ff) = (c.d_model, c.ff);
    // SPEC 2: 12N manoeuvre outputs (N mode logits, N x 3 x 3 type logits, N x 2 times).
    let man_out = 12 * c.modes;
    let shape = |name: &str| -> Vec<usize> {
        let leaf = name.rsplit('.').next().unwrap();
        let module = name.rsplit('.').nth(1).unwrap();
        let (inp, out) = match module {
            "encoder_embedding" => (c.features, d),
            "decoder_embedding" => (2, d),
            "linear1" => (d, ff),
            "linear2" => (ff, d),
            "out_proj" => (d, d),
            "dec_man_fc1" => (c.obs_len * d, c.man_hidden),
            "dec_man_fc2" => (c.man_hidden, man_out),
            "lk_trajectory_fc" | "rlc_trajectory_fc" | "llc_trajectory_fc" => (d, 5),
            "norm1" | "norm2" | "norm3" => return vec![d],
            _ => match leaf {
                "in_proj_weight" => return vec![3 * d, d],
                "in_proj_bias" => return vec![3 * d],
                other => panic!("no rule for {name} ({other})"),
            },
        };
        if leaf == "weight" {
            vec![out, inp]
        } else {
            vec![out]
        }
    };
    let mut want: Vec<(String, Vec<usize>)> = PATTERNS
        .iter()
        .flat_map(|p| expand(p, c.layers))
        .map(|n| {
            let s = shape(&n);
            (n, s)
        })
        .collect();
    want.sort();
    // 2 + 2 x 4 + 2 x 8 + 2 + 2 x 8 + 2 x 10 + 2 + 2 + 6 = 74 tensors for two layers.
    assert_eq!(want.len(), 74);
    let mut got: Vec<(String, Vec<usize>)> = ParamStore::init(&c, 1)
        .iter()
        .map(|p| (p.name.clone(), p.shape.clone()))
        .collect();
    got.sort();
    assert_eq!(got.len(), want.len());
    assert_eq!(got, want);
}

/// A store whose three trajectory heads output the constants `r[h]` (zero weights), and
/// whose manoeuvre generator outputs the constants `man` (zero `dec_man_fc2` weights).
fn constant_outputs(c: &ModelConfig, r: &[[f32; 5]; 3], man: Option<&[f32]>) -> ParamStore {
    let mut store = ParamStore::init(c, 5);
    let heads = ["lk_trajectory_fc", "rlc_trajectory_fc", "llc_trajectory_fc"];
    for p in store.iter_mut() {
        let module = p.name.rsplit_once('.').unwrap().0.to_string();
        if let Some(h) = heads.iter().position(|&h| h == module) {
            if p.name.ends_with(".weight") {
                p.data.fill(0.0);
            } else {
                p.data.copy_from_slice(&r[h]);
            }
        } else if let (Some(man), "dec_man_fc2") = (man, module.as_str()) {
            if p.name.ends_with(".weight") {
                p.data.fill(0.0);
            } else {
                assert_eq!(p.data.len(), man.len());
                p.data.copy_from_slice(man);
            }
        }
    }
    store
}

/// SPEC 2's head channel order by hand: raw `r0..r4` give `mu_lat = r1, mu_long = r0,
/// sigma_lat = exp r3, sigma_long = exp r2, rho = tanh r4`, in the autograd model's
/// `gaussian_params` and in every step of the inference path, each step from the head of
/// its manoeuvre.
#[test]
fn head_outputs_follow_the_spec_channel_order() {
    let r: [[f32; 5]; 3] = [
        [0.2, 0.1, 0.3, -0.2, 0.4],
        [0.5, -0.3, -0.1, 0.2, -0.6],
        [-0.4, 0.6, 0.05, 0.15, 0.2],
    ];
    let hand = |r: &[f32; 5]| [r[1], r[0], r[3].exp(), r[2].exp(), r[4].tanh()];
    let g = gaussian_params(&Tensor::new(r.concat(), &[3, 5])).to_vec();
    assert_eq!(g.len(), 15);
    for (h, rh) in r.iter().enumerate() {
        let want = hand(rh);
        for k in 0..5 {
            assert!(
                (g[h * 5 + k] - want[k]).abs() < 1e-6,
                "head {h} channel {k}"
            );
        }
    }
    let c = ModelConfig { modes: 3, ..tiny() };
    let store = constant_outputs(&c, &r, None);
    let samples = common::samples(&c, 2, 3);
    let windows: Vec<f32> = samples.iter().flat_map(|s| s.inputs.clone()).collect();
    let last: Vec<[f32; 2]> = samples.iter().map(|s| s.history_last).collect();
    let predictions = Predictor::from_parts(&c, &Normalisation::identity(18), &store, 1)
        .predict(&windows, &last)
        .unwrap();
    assert_eq!(predictions.len(), 2);
    let mut heads_seen = [0usize; 3];
    for p in &predictions {
        assert_eq!(p.modes.len(), 3);
        for m in &p.modes {
            assert_eq!(m.gaussians.len(), c.pred_len);
            assert_eq!(m.step_manoeuvres.len(), c.pred_len);
            for (g, &h) in m.gaussians.iter().zip(&m.step_manoeuvres) {
                let want = hand(&r[h as usize]);
                heads_seen[h as usize] += 1;
                for k in 0..5 {
                    assert!((g[k] - want[k]).abs() < 1e-6, "head {h}: {g:?} vs {want:?}");
                }
            }
        }
    }
    assert!(heads_seen[0] > 0, "{heads_seen:?}");
}

/// The MMP loss worked by hand (SPEC 3) on a model whose outputs are constants: two modes,
/// three samples. Winner-takes-all picks the mode with the smallest summed type CE, not the
/// most probable one; periods whose true time is -1 add nothing to `L_V`; each step's NLL uses
/// the head of its ground-truth label.
#[test]
fn mmp_loss_by_hand_winner_takes_all_and_masked_change_periods() {
    let c = ModelConfig {
        modes: 2,
        traj_reduction: mmntp_nn::TrajReduction::Sum,
        time_loss: mmntp_nn::TimeLoss::Paper,
        ..tiny()
    };
    assert_eq!((c.change_periods, c.type_positions()), (2, 3));
    // [2 mode logits | 2 x 3 x 3 type logits | 2 x 2 raw times].
    let mut man = vec![0.0f32, 3f32.ln()];
    for mode in 0..2 {
        for _ in 0..3 {
            let mut logits = [0.0f32; 3];
            logits[mode] = 2.0;
            man.extend_from_slice(&logits);
        }
    }
    man.extend_from_slice(&[0.0, 0.0, 0.6, -0.2]);
    assert_eq!(man.len(), c.manoeuvre_outputs());
    let r: [[f32; 5]; 3] = [
        [0.2, 0.1, 0.3, -0.2, 0.4],
        [0.5, -0.3, -0.1, 0.2, -0.6],
        [-0.4, 0.6, 0.05, 0.15, 0.2],
    ];
    let store = constant_outputs(&c, &r, Some(&man));
    let mut samples = common::samples(&c, 3, 4);
    // Types (0 0 0), (1 1 1), (0 1 1); true times (0.25, -1), (-1, -1), (0.5, 0.6).
    let types = [[0u8, 0, 0], [1, 1, 1], [0, 1, 1]];
    let times = [[0.25f32, -1.0], [-1.0, -1.0], [0.5, 0.6]];
    for (k, s) in samples.iter_mut().enumerate() {
        s.man_types = types[k].to_vec();
        s.man_times = times[k].to_vec();
        // Every head somewhere: labels cycle 0, 1, 2 shifted per sample.
        s.labels = (0..c.pred_len).map(|t| ((t + k) % 3) as u8).collect();
    }
    let refs: Vec<_> = samples.iter().collect();
    let batch = Batch::new(&c, &refs);
    let got = loss(&MmntpModel::new(&c, &store), &batch, &ForwardCtx::eval());

    // CE([2, 0, 0], 0) = ln(e^2 + 2) - 2 = 0.239574; CE([2, 0, 0], 1) = ln(e^2 + 2) = 2.239574.
    let (hit, miss) = ((2f64.exp() + 2.0).ln() - 2.0, (2f64.exp() + 2.0).ln());
    // L_U per sample and mode: sample 0 (3 hit, 3 miss) -> mode 0; sample 1 -> mode 1;
    // sample 2 (mode 0: 1 hit 2 miss = 4.72, mode 1: 1 miss 2 hit = 2.72) -> mode 1, though
    // sample 0 has the same mode probabilities (0.25, 0.75) and takes mode 0.
    let l_u = (3.0 * hit + 3.0 * hit + (miss + 2.0 * hit)) / 3.0;
    // CE of the mode logits (0, ln 3) for winners 0, 1, 1: ln 4, ln 4 - ln 3 twice.
    let l_mode = (4f64.ln() + 2.0 * (4f64.ln() - 3f64.ln())) / 3.0;
    // tau = r / 2 + 0.5: mode 0 (0.5, 0.5), mode 1 (0.8, 0.4). Sample 0 (mode 0): only
    // period 0 counts, |0.5 - 0.25|; sample 1: no change, the norm's 1e-6 floor; sample 2
    // (mode 1): sqrt(0.3^2 + 0.2^2).
    let l_v = (0.25 + 1e-6 + (0.09f64 + 0.04).sqrt()) / 3.0;
    let manoeuvre = l_u + l_mode + l_v;
    assert!(
        (got.manoeuvre as f64 - manoeuvre).abs() < 1e-5,
        "manoeuvre loss {} vs {manoeuvre} by hand",
        got.manoeuvre
    );
    // The trajectory NLL: SPEC 3's formula with the ground-truth label's head at each step,
    // summed over the steps and averaged over the samples.
    let mut nll = 0.0f64;
    for s in &samples {
        for t in 0..c.pred_len {
            let h = &r[s.labels[t] as usize];
            let (mx, my) = (h[1] as f64, h[0] as f64);
            let (sx, sy) = ((h[3] as f64).exp(), (h[2] as f64).exp());
            let rho = (h[4] as f64).tanh();
            let (dx, dy) = (
                s.targets[2 * t] as f64 - mx,
                s.targets[2 * t + 1] as f64 - my,
            );
            let z = dx * dx / (sx * sx) + dy * dy / (sy * sy) - 2.0 * rho * dx * dy / (sx * sy);
            let one = 1.0 - rho * rho;
            nll += (2.0 * std::f64::consts::PI * sx * sy * one.sqrt()).ln() + z / (2.0 * one);
        }
    }
    let nll = nll / 3.0;
    assert!(
        (got.trajectory as f64 - nll).abs() < 1e-4 * nll.abs(),
        "trajectory NLL {} vs {nll} by hand",
        got.trajectory
    );
    assert!((got.total.item() as f64 - nll - manoeuvre).abs() < 1e-4 * nll.abs());
}
