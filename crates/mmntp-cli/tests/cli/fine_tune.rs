//! `mmntp train --init`: fine-tuning starts from a checkpoint's weights and keeps its
//! normalisation; `--freeze encoder` leaves the encoder's parameters bit for bit.

use mmntp_data::SimulationConfig;
use mmntp_nn::{load_checkpoint, Predictor};

use crate::common;
use common::{mmntp, s, simulate_prepare_train};

const TINY: &str = "\
[model]
d_model = 16
heads = 2
ff = 16
man_hidden = 16
modes = 2
dropout = 0.0
traj_nll = \"position\"
cv_residual = true

[training]
epochs = 1
batch_size = 16
warmup_steps = 5
threads = 1
max_train_samples = 48
max_val_samples = 16
";

#[test]
fn init_keeps_weights_and_normalisation_and_freeze_keeps_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let pre = root.join("pre");
    std::fs::create_dir_all(&pre).unwrap();
    let first = simulate_prepare_train(
        &pre,
        &pre.join("recordings"),
        &SimulationConfig {
            seed: 11,
            minutes: 2.0,
            ..SimulationConfig::default()
        },
        TINY,
        &["--seed", "2"],
    );
    // A second dataset (another seed, so other statistics) to fine-tune on.
    let other = root.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let (synthetic, _) = mmntp_data::write_synthetic(
        other.join("recordings"),
        "01",
        &SimulationConfig {
            seed: 12,
            minutes: 2.0,
            ..SimulationConfig::default()
        },
    )
    .unwrap();
    let dataset = mmntp_data::prepare(
        &[synthetic.recording],
        &mmntp_data::PrepareConfig::default(),
    )
    .unwrap();
    assert_ne!(dataset.statistics, first.dataset.statistics);
    let other_dir = other.join("dataset");
    dataset.save(&other_dir).unwrap();
    let start = first.run.join("best.safetensors");
    let base = load_checkpoint(&start).unwrap();

    // No epoch: the run's last checkpoint is the starting model, normalisation included.
    let zero = root.join("zero");
    let out = mmntp(&[
        "train",
        "--data",
        s(&other_dir),
        "--out",
        s(&zero),
        "--init",
        s(&start),
        "--epochs",
        "0",
        "--config",
        s(&first.config_file),
    ]);
    // The [model] keys of the tiny config are rejected with --init ...
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("takes the model from the checkpoint"));
    // ... only dropout may be set.
    std::fs::write(
        first.config_file.with_file_name("dropout-only.toml"),
        "[model]\ndropout = 0.0\n[training]\nthreads = 1\nbatch_size = 16\nmax_train_samples = 48\nmax_val_samples = 16\n",
    )
    .unwrap();
    let out = mmntp(&[
        "train",
        "--data",
        s(&other_dir),
        "--out",
        s(&zero),
        "--init",
        s(&start),
        "--epochs",
        "0",
        "--config",
        s(&first.config_file.with_file_name("dropout-only.toml")),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let same = load_checkpoint(&zero.join("last.safetensors")).unwrap();
    assert_eq!(same.params, base.params);
    assert_eq!(same.normalisation, base.normalisation);
    assert_eq!(same.config, base.config);
    let windows = &dataset.test;
    let n = windows.observed * mmntp_data::FEATURES;
    let k = windows.len().min(5);
    let inputs: Vec<f32> = windows.inputs_normalised[..k * n].to_vec();
    let last: Vec<[f32; 2]> = (0..k).map(|_| [0.5, 0.5]).collect();
    assert_eq!(
        Predictor::new(&same, 1).predict(&inputs, &last).unwrap(),
        Predictor::new(&base, 1).predict(&inputs, &last).unwrap()
    );

    // One epoch with the encoder frozen.
    let tuned = root.join("tuned");
    let out = mmntp(&[
        "train",
        "--data",
        s(&other_dir),
        "--out",
        s(&tuned),
        "--init",
        s(&start),
        "--freeze",
        "encoder",
        "--epochs",
        "1",
        "--config",
        s(&first.config_file.with_file_name("dropout-only.toml")),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after = load_checkpoint(&tuned.join("last.safetensors")).unwrap();
    assert_eq!(after.normalisation, base.normalisation);
    let (mut frozen, mut moved) = (0, 0);
    assert_eq!(base.params.iter().count(), after.params.iter().count());
    for (a, b) in base.params.iter().zip(after.params.iter()) {
        if a.name.starts_with("encoder_embedding.") || a.name.starts_with("transformer_encoder.") {
            assert_eq!(a.data, b.data, "{} changed", a.name);
            frozen += 1;
        } else if a.data != b.data {
            moved += 1;
        }
    }
    assert!(frozen >= 8 && moved > 10, "{frozen} frozen, {moved} moved");
}

/// `prior = "linear"`: the run's checkpoints store the linear baseline the run fitted (the
/// same one as its `linear.json`), a fine-tuned model keeps its prior (like its
/// normalisation) even where the new data would fit another, and `evaluate` scores it.
#[test]
fn a_linear_prior_is_the_runs_baseline_and_fine_tuning_keeps_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let config = TINY.replace(
        "cv_residual = true",
        "cv_residual = true\nprior = \"linear\"",
    );
    let first = simulate_prepare_train(
        root,
        &root.join("recordings"),
        &SimulationConfig {
            seed: 13,
            minutes: 2.0,
            ..SimulationConfig::default()
        },
        &config,
        &["--seed", "3"],
    );
    let ckpt = load_checkpoint(&first.run.join("best.safetensors")).unwrap();
    assert_eq!(ckpt.config.prior, mmntp_nn::Prior::Linear);
    let fitted =
        mmntp_metrics::LinearBaseline::load(&first.run.join(mmntp_cli_linear_file())).unwrap();
    let stored = mmntp_metrics::LinearBaseline::from_json(ckpt.prior.as_deref().unwrap()).unwrap();
    assert_eq!(stored, fitted);
    let out = mmntp(&[
        "evaluate",
        "--checkpoint",
        s(&first.run.join("best.safetensors")),
        "--data",
        s(&first.dataset_dir),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("MMnTP-N2"));

    // Fine-tuning on the same data with another seed's split keeps the stored prior.
    let tuned = root.join("tuned");
    std::fs::write(
        root.join("dropout-only.toml"),
        "[model]\ndropout = 0.0\n[training]\nthreads = 1\nbatch_size = 16\nmax_train_samples = 48\nmax_val_samples = 16\n",
    )
    .unwrap();
    let other = root.join("other");
    let dataset = mmntp_data::prepare(
        &[mmntp_data::read_highd(root.join("recordings"), "01").unwrap()],
        &mmntp_data::PrepareConfig {
            split: mmntp_data::SplitConfig {
                seed: 99,
                ..Default::default()
            },
            ..mmntp_data::PrepareConfig::default()
        },
    )
    .unwrap();
    dataset.save(&other).unwrap();
    let out = mmntp(&[
        "train",
        "--data",
        s(&other),
        "--out",
        s(&tuned),
        "--init",
        s(&first.run.join("best.safetensors")),
        "--epochs",
        "1",
        "--config",
        s(&root.join("dropout-only.toml")),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after = load_checkpoint(&tuned.join("last.safetensors")).unwrap();
    assert_eq!(after.prior, ckpt.prior);
    let refitted =
        mmntp_metrics::LinearBaseline::load(&tuned.join(mmntp_cli_linear_file())).unwrap();
    assert_ne!(refitted, fitted, "the new split fits another baseline");
}

/// The linear baseline's file in a run directory (`mmntp train --help`).
fn mmntp_cli_linear_file() -> &'static str {
    "linear.json"
}
