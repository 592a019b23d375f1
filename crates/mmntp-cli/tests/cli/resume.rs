//! Interrupted and repeated runs of the real `mmntp train` binary (issue #7): a run killed
//! in the middle of an epoch, or between an epoch's metrics.csv line and its checkpoints, and
//! resumed with `--resume` ends with the same weights and metrics as an uninterrupted one;
//! the same seed, data and thread count give the same metrics. The interruptions are the
//! binary's `MMNTP_TEST_ABORT` hook (an abort at a fixed step or epoch), not timed kills.
#![cfg(unix)]

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use mmntp_data::{prepare, write_synthetic, PrepareConfig, SimulationConfig};

/// Twenty epochs of up to 15 batches (about 45 ms each on the idle CI machine), no early stop.
const CONFIG: &str = "\
[model]
d_model = 16
heads = 2
ff = 16
layers = 2
modes = 2
man_hidden = 8
dropout = 0.1
[training]
epochs = 20
patience = 100
batch_size = 8
max_train_samples = 120
max_val_samples = 16
threads = 1
";

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    dataset: PathBuf,
    config: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        // The first seed whose minute of traffic gives validation windows (so best.safetensors
        // is written and compared too); deterministic, usually the first or second.
        let dataset = (1..20)
            .find_map(|seed| {
                let config = SimulationConfig {
                    seed,
                    minutes: 1.0,
                    lanes_per_direction: 2,
                    ..SimulationConfig::default()
                };
                let (synthetic, _) = write_synthetic(root.join("highd"), "01", &config).ok()?;
                let dataset = prepare(&[synthetic.recording], &PrepareConfig::default()).ok()?;
                (dataset.train.len() >= 100 && !dataset.val.is_empty()).then_some(dataset)
            })
            .expect("a seed with training and validation windows");
        let dataset_dir = root.join("dataset");
        dataset.save(&dataset_dir).unwrap();
        let config_file = root.join("run.toml");
        std::fs::write(&config_file, CONFIG).unwrap();
        Fixture {
            _dir: dir,
            root,
            dataset: dataset_dir,
            config: config_file,
        }
    })
}

fn train_command(run: &Path, threads: usize, resume: bool) -> Command {
    let f = fixture();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_mmntp"));
    cmd.args(["train", "--data"])
        .arg(&f.dataset)
        .arg("--out")
        .arg(run)
        .arg("--config")
        .arg(&f.config)
        .args(["--seed", "4", "--threads", &threads.to_string()]);
    if resume {
        cmd.arg("--resume");
    }
    cmd
}

fn train(run: &Path, threads: usize, resume: bool) -> Output {
    let out = train_command(run, threads, resume).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Every tensor of a checkpoint (name -> shape and little-endian bytes) and its metadata.
/// The file bytes themselves may differ: safetensors writes the metadata map in hash order.
type Tensors = BTreeMap<String, (serde_json::Value, Vec<u8>)>;

fn tensors(path: &Path) -> (Tensors, serde_json::Value) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let body = &bytes[8 + n..];
    let mut out = BTreeMap::new();
    for (name, info) in &header {
        if name == "__metadata__" {
            continue;
        }
        let o = info["data_offsets"].as_array().unwrap();
        let (a, b) = (
            o[0].as_u64().unwrap() as usize,
            o[1].as_u64().unwrap() as usize,
        );
        out.insert(name.clone(), (info["shape"].clone(), body[a..b].to_vec()));
    }
    (out, header["__metadata__"].clone())
}

/// metrics.csv without the wall-clock column.
fn metrics(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

#[test]
fn a_run_killed_mid_epoch_resumes_to_the_same_weights() {
    let f = fixture();
    let whole = whole();

    // Aborted (no cleanup, as a SIGKILL) right after step 20: in epoch 2 of 15 steps each,
    // after epoch 1's resume state. A fixed point, not a race against a timer.
    let killed = f.root.join("killed");
    let status = train_command(&killed, 1, false)
        .env("MMNTP_TEST_ABORT", "step:20")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert_eq!(
        status.signal(),
        Some(6),
        "the run was not aborted ({status})"
    );
    assert!(killed.join("last.train.safetensors").exists());
    assert_eq!(metrics(&killed).len(), 2, "header + epoch 1");

    let out = train(&killed, 1, true);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("epoch 20/20"), "{stderr}");
    for file in ["last.safetensors", "best.safetensors"] {
        let (a, meta_a) = tensors(&whole.join(file));
        let (b, meta_b) = tensors(&killed.join(file));
        assert_eq!(a.len(), b.len(), "{file}");
        for (name, t) in &a {
            assert!(b[name] == *t, "{file}: tensor {name} differs after resume");
        }
        assert_eq!(meta_a, meta_b, "{file}");
    }
    // The epochs before the kill come from the first process, the rest from the resumed one;
    // together they are the uninterrupted run's lines.
    assert_eq!(metrics(whole), metrics(&killed));
}

/// The uninterrupted run, trained once for the tests that compare with it.
fn whole() -> &'static Path {
    static WHOLE: OnceLock<PathBuf> = OnceLock::new();
    WHOLE.get_or_init(|| {
        let whole = fixture().root.join("whole");
        train(&whole, 1, false);
        assert_eq!(metrics(&whole).len(), 21, "header + 20 epochs");
        whole
    })
}

#[test]
fn a_run_killed_after_an_epochs_line_and_before_its_state_drops_the_line_on_resume() {
    let f = fixture();
    let killed = f.root.join("killed-at-epoch");
    // Aborted after epoch 3's metrics.csv line, before epoch 3's checkpoints: the state is
    // epoch 2's, so the resumed run repeats epoch 3 and must drop the line it had.
    let status = train_command(&killed, 1, false)
        .env("MMNTP_TEST_ABORT", "epoch:3")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert_eq!(
        status.signal(),
        Some(6),
        "the run was not aborted ({status})"
    );
    assert_eq!(metrics(&killed).len(), 4, "header + epochs 1 to 3");
    train(&killed, 1, true);
    let (want, got) = (metrics(whole()), metrics(&killed));
    assert_eq!(got.len(), want.len(), "one line per epoch: {got:#?}");
    assert_eq!(want, got);
    let (a, _) = tensors(&whole().join("last.safetensors"));
    let (b, _) = tensors(&killed.join("last.safetensors"));
    assert!(a == b, "the resumed weights differ");
}

#[test]
fn the_same_seed_data_and_threads_give_the_same_run() {
    let f = fixture();
    for threads in [1, 2] {
        let a = f.root.join(format!("repeat-a-{threads}"));
        let b = f.root.join(format!("repeat-b-{threads}"));
        train(&a, threads, false);
        train(&b, threads, false);
        assert_eq!(metrics(&a), metrics(&b), "threads {threads}");
        assert!(
            tensors(&a.join("last.safetensors")) == tensors(&b.join("last.safetensors")),
            "threads {threads}: weights differ between two identical runs"
        );
    }
}
