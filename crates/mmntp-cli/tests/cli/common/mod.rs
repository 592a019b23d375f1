//! Helpers shared by the CLI's integration tests: run the built binary, paths as arguments.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// The smallest model and training run the bad-input and hostile-input fixtures train: one
/// epoch of a d 8 model on at most 32 windows.
pub const TINY_CONFIG: &str = "\
[model]
d_model = 8
heads = 2
ff = 8
layers = 1
modes = 2
man_hidden = 8
[training]
epochs = 1
batch_size = 16
max_train_samples = 32
max_val_samples = 8
threads = 1
";

/// Runs the built `mmntp` binary with `args` and collects its output.
pub fn mmntp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args(args)
        .output()
        .expect("the mmntp binary runs")
}

/// An untrained d 16 checkpoint with three modes and identity normalisation, written to
/// `dir/m.safetensors`: what the predict and plan tests feed the binary.
pub fn tiny_checkpoint(dir: &Path) -> std::path::PathBuf {
    use mmntp_nn::{save_checkpoint, ModelConfig, Normalisation, ParamStore};
    let config = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 8,
        man_hidden: 8,
        modes: 3,
        ..ModelConfig::small()
    };
    let path = dir.join("m.safetensors");
    save_checkpoint(
        &path,
        &config,
        &Normalisation::identity(18),
        &ParamStore::init(&config, 1),
    )
    .expect("a checkpoint in a temporary directory");
    path
}

/// A temporary path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}

/// What [`simulate_prepare_train`] leaves under its root.
pub struct Trained {
    /// The prepared dataset (the library's `prepare`, not the CLI's, so a CLI data bug cannot
    /// hide behind it).
    pub dataset: mmntp_data::Dataset,
    pub dataset_dir: std::path::PathBuf,
    pub config_file: std::path::PathBuf,
    pub run: std::path::PathBuf,
}

/// Simulates highD recording `01` into `recordings`, prepares and saves it as `root/dataset`,
/// writes `config_toml` to `root/tiny.toml` and trains it through the binary into `root/run`
/// with `extra` arguments; panics with the binary's stderr if training fails.
pub fn simulate_prepare_train(
    root: &Path,
    recordings: &Path,
    simulation: &mmntp_data::SimulationConfig,
    config_toml: &str,
    extra: &[&str],
) -> Trained {
    let (synthetic, _) = mmntp_data::write_synthetic(recordings, "01", simulation).unwrap();
    let dataset = mmntp_data::prepare(
        &[synthetic.recording],
        &mmntp_data::PrepareConfig::default(),
    )
    .unwrap();
    let dataset_dir = root.join("dataset");
    dataset.save(&dataset_dir).unwrap();
    let config_file = root.join("tiny.toml");
    std::fs::write(&config_file, config_toml).unwrap();
    let run = root.join("run");
    let mut args = vec![
        "train",
        "--data",
        s(&dataset_dir),
        "--out",
        s(&run),
        "--config",
        s(&config_file),
    ];
    args.extend_from_slice(extra);
    let out = mmntp(&args);
    assert!(
        out.status.success(),
        "train failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    Trained {
        dataset,
        dataset_dir,
        config_file,
        run,
    }
}

/// The tiny trained fixture the bad-input and hostile-input suites share: a simulated minute
/// of highD recording `01` (2 lanes a direction, simulation seed `seed`), its dataset, the
/// [`TINY_CONFIG`] file and a run trained on it through the binary, all in one temporary
/// directory that lives as long as the value.
pub struct TinyRun {
    pub _dir: tempfile::TempDir,
    pub root: std::path::PathBuf,
    /// The clean highD recording `01`.
    pub highd: std::path::PathBuf,
    pub dataset: std::path::PathBuf,
    pub run: std::path::PathBuf,
    /// `run/last.safetensors`.
    pub checkpoint: std::path::PathBuf,
    pub config: std::path::PathBuf,
}

/// Simulates, prepares and trains a [`TinyRun`] (a few seconds).
pub fn tiny_run(seed: u64) -> TinyRun {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let highd = root.join("highd");
    let simulation = mmntp_data::SimulationConfig {
        seed,
        minutes: 1.0,
        lanes_per_direction: 2,
        ..mmntp_data::SimulationConfig::default()
    };
    let trained = simulate_prepare_train(&root, &highd, &simulation, TINY_CONFIG, &[]);
    TinyRun {
        _dir: dir,
        root,
        highd,
        dataset: trained.dataset_dir,
        checkpoint: trained.run.join("last.safetensors"),
        run: trained.run,
        config: trained.config_file,
    }
}
