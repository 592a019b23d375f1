//! Interrupted and repeated runs of the real `mmntp train` binary (issue #7): a run killed
//! with SIGKILL in the middle of an epoch and resumed with `--resume` ends with the same
//! weights as an uninterrupted one; the same seed, data and thread count give the same
//! metrics.
#![cfg(unix)]

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use mmntp_data::{prepare, write_synthetic, PrepareConfig, SimulationConfig};

/// Twenty epochs of up to 15 batches (about 45 ms each on the idle CI machine): the kill comes
/// right after epoch 1's checkpoint, so nineteen epochs (close to a second) of slack lie between
/// it and the end of the run, enough for a poller starved by a loaded machine. No early stop.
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
    let whole = f.root.join("whole");
    train(&whole, 1, false);
    assert_eq!(metrics(&whole).len(), 21, "header + 20 epochs");

    let killed = f.root.join("killed");
    let mut child = train_command(&killed, 1, false)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The resume state appears (atomically, by rename) at the end of epoch 1; killing right
    // then lands in epoch 2.
    let state = killed.join("last.train.safetensors");
    let started = Instant::now();
    while !state.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "training ended before its first checkpoint"
        );
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no checkpoint"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert_eq!(
        status.signal(),
        Some(9),
        "the run finished before it was killed ({status})"
    );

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
    assert_eq!(metrics(&whole), metrics(&killed));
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
