//! Training and inference speed of the MMnTP model, comparable with
//! `/work/shared/bench/torch_mmntp.py` (same shapes, batch 32, N modes).
//!
//! `cargo bench -p mmntp-nn --bench model -- --preset paper [--d 64 --heads 4 --ff 64]
//! [--layers L] [--modes N] [--train-steps S] [--infer-reps R] [--only train|infer|infer1] [--train-threads T] [--json]`
//! (`--only` skips the rest, e.g. to profile one part under callgrind; `infer1` is one target).
//! `--breakdown` times the phases of a two-thread training step instead (forward, backward,
//! half-gradient reduction, Adam, graph teardown) and prints them.
//! The last line printed is one JSON object.

use std::time::Instant;

use mmntp_nn::layers::ForwardCtx;
use mmntp_nn::loss::{loss, Batch};
use mmntp_nn::train::{TrainConfig, Trainer};
use mmntp_nn::{ModelConfig, Normalisation, ParamStore, Predictor, TrainingSample};

fn value(i: usize) -> f32 {
    ((i as u64).wrapping_mul(2_654_435_761) % 10_007) as f32 / 10_007.0
}

fn sample(c: &ModelConfig, k: usize) -> TrainingSample {
    let labels: Vec<u8> = (0..c.pred_len).map(|t| ((k + t / 9) % 3) as u8).collect();
    TrainingSample {
        inputs: (0..c.obs_len * c.features)
            .map(|i| value(k * 1000 + i))
            .collect(),
        history_last: [value(k), value(k + 1)],
        targets: (0..c.pred_len * 2).map(|i| value(k * 77 + i)).collect(),
        man_types: (0..c.type_positions())
            .map(|p| labels[c.type_position_step(p)])
            .collect(),
        labels,
        man_times: (0..c.change_periods).map(|i| value(k + i)).collect(),
    }
}

/// Mean and best milliseconds of `reps` runs (the best is the steadier figure on a busy host).
fn time_ms(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        f();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        best = best.min(ms);
        total += ms;
    }
    (total / reps as f64, best)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let get = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let num = |flag: &str| {
        get(flag).map(|v| {
            v.parse::<usize>()
                .unwrap_or_else(|_| panic!("{flag} takes a number"))
        })
    };
    let preset = get("--preset").unwrap_or_else(|| "paper".into());
    let mut c = ModelConfig::preset(&preset).unwrap_or_else(|e| panic!("{e}"));
    c.d_model = num("--d").unwrap_or(c.d_model);
    c.heads = num("--heads").unwrap_or(c.heads);
    c.ff = num("--ff").unwrap_or(c.ff);
    c.layers = num("--layers").unwrap_or(c.layers);
    c.modes = num("--modes").unwrap_or(c.modes);
    c.validate().unwrap_or_else(|e| panic!("{e}"));
    let train_steps = num("--train-steps").unwrap_or(if c.d_model >= 256 { 6 } else { 20 });
    let infer_reps = num("--infer-reps").unwrap_or(20);
    let batch = 32;
    let train_threads = num("--train-threads").unwrap_or(2);
    let only = get("--only");
    let run_train = matches!(only.as_deref(), None | Some("train"));
    let run_infer = only.as_deref() != Some("train");
    let run_64 = run_infer && only.as_deref() != Some("infer1");

    let samples: Vec<TrainingSample> = (0..batch).map(|k| sample(&c, k)).collect();
    let refs: Vec<&TrainingSample> = samples.iter().collect();
    let tc = TrainConfig {
        batch_size: batch,
        threads: train_threads,
        lr: 1e-4,
        ..TrainConfig::default()
    };
    let mut trainer =
        Trainer::new(&c, Normalisation::identity(c.features), tc).expect("valid config");
    if args.iter().any(|a| a == "--breakdown") {
        breakdown(&mut trainer, &refs, train_steps);
        return;
    }
    let step_ms = if run_train {
        time_ms(train_steps, || {
            trainer.train_step(&refs).expect("finite loss");
        })
        .0
    } else {
        f64::NAN
    };
    let store = ParamStore::init(&c, 0);
    let norm = Normalisation::identity(c.features);
    let mut infer = Vec::new();
    for threads in [1, 2].into_iter().filter(|_| run_infer) {
        let predictor = Predictor::from_parts(&c, &norm, &store, threads);
        let one: Vec<f32> = samples[0].inputs.clone();
        let (one_ms, one_best_ms) = time_ms(infer_reps, || {
            predictor
                .predict(&one, &[samples[0].history_last])
                .expect("valid input");
        });
        let w64: Vec<f32> = (0..64).flat_map(|k| sample(&c, k).inputs).collect();
        let l64: Vec<[f32; 2]> = (0..64).map(|k| [value(k), value(k + 1)]).collect();
        let b64_ms = if run_64 {
            time_ms((infer_reps / 4).max(3), || {
                predictor.predict(&w64, &l64).expect("valid input");
            })
            .0
        } else {
            f64::NAN
        };
        infer.push((threads, one_ms, b64_ms, one_best_ms));
    }
    let none = (0, f64::NAN, f64::NAN, f64::NAN);
    let best_one = infer
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or(&none);
    let best_64 = infer
        .iter()
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .unwrap_or(&none);
    let json = serde_json::json!({
        "impl": "mmntp-nn",
        "preset": preset,
        // Which instruction set each kernel family ran with: mmntp's own kernels
        // (`mmntp_tensor::simd`, capped by MMNTP_SIMD) and faer's matrix products.
        "simd_kernels": mmntp_tensor::simd::level().name(),
        "simd_faer_matmul": mmntp_tensor::simd::faer_instruction_set(),
        "d": c.d_model, "heads": c.heads, "ff": c.ff, "layers": c.layers, "modes": c.modes,
        "params": c.parameter_count(),
        "train_batch": batch,
        "train_threads": train_threads,
        "train_step_ms": (step_ms * 1000.0).round() / 1000.0,
        "train_samples_per_s": (batch as f64 / step_ms * 1e4).round() / 10.0,
        "infer_one_ms": (best_one.1 * 1000.0).round() / 1000.0,
        "infer_one_threads": best_one.0,
        "infer_64_ms": (best_64.2 * 1000.0).round() / 1000.0,
        "infer_64_threads": best_64.0,
        "infer_detail": infer.iter().map(|(t, a, b, best)| serde_json::json!({"threads": t, "one_ms": a, "one_best_ms": best, "batch64_ms": b})).collect::<Vec<_>>(),
    });
    if !args.iter().any(|a| a == "--json") {
        println!(
            "MMnTP {preset}: d {} heads {} ff {} layers {} N {}",
            c.d_model, c.heads, c.ff, c.layers, c.modes
        );
        println!(
            "kernels: {}; faer matmul: {}",
            mmntp_tensor::simd::level().name(),
            mmntp_tensor::simd::faer_instruction_set()
        );
        println!("train step (batch {batch}, {train_threads} threads): {step_ms:.1} ms");
        for (t, a, b, _) in &infer {
            println!("inference, {t} thread(s): one target {a:.3} ms, 64 targets {b:.2} ms");
        }
    }
    println!("{json}");
}

/// Mean milliseconds of the forward and backward passes of the two-half training step, run as
/// `Trainer::train_step` runs them (each half on its own thread, sequential inside), then of
/// the whole step; the difference is the gradient reduction, the finiteness check, Adam and
/// the graph teardown.
fn breakdown(trainer: &mut Trainer, samples: &[&TrainingSample], reps: usize) {
    let (a, b) = samples.split_at(samples.len() / 2);
    let (mut forward, mut backward, mut step) = (0.0f64, 0.0f64, 0.0f64);
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3 / reps as f64;
    for rep in 0..=reps {
        let keep = rep > 0;
        let model = &trainer.model;
        let half = |s: &[&TrainingSample], seed: u64| {
            mmntp_tensor::sequential(|| {
                let batch = Batch::new(&model.config, s);
                let ctx = ForwardCtx::train(model.config.dropout, seed);
                loss(model, &batch, &ctx).total
            })
        };
        let t = Instant::now();
        let (la, lb) = rayon::join(|| half(a, 1), || half(b, 2));
        forward += if keep { ms(t) } else { 0.0 };
        let t = Instant::now();
        let grads = rayon::join(
            || mmntp_tensor::sequential(|| la.backward()),
            || mmntp_tensor::sequential(|| lb.backward()),
        );
        backward += if keep { ms(t) } else { 0.0 };
        drop((la, lb, grads));
        let t = Instant::now();
        trainer.train_step(samples).expect("finite loss");
        step += if keep { ms(t) } else { 0.0 };
    }
    let rest = step - forward - backward;
    for (name, v) in [("forward", forward), ("backward", backward), ("rest", rest)] {
        println!("{name:9} {v:8.2} ms {:5.1} %", 100.0 * v / step);
    }
    println!("step      {step:8.2} ms (rest: reduction, check, Adam, teardown)");
}
