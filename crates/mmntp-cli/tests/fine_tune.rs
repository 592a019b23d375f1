//! `mmntp train --init`: fine-tuning starts from a checkpoint's weights and keeps its
//! normalisation; `--freeze encoder` leaves the encoder's parameters bit for bit.

use mmntp_data::SimulationConfig;
use mmntp_nn::{load_checkpoint, Predictor};

mod common;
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
