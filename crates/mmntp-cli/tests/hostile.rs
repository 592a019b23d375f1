//! Issue #18 through the real `mmntp` binary: outputs that never destroy, datasets that load
//! whole or not at all, bounded memory and time on hostile files, non-finite results as
//! errors, and options that do not apply refused. Each test is one kind of fault.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use mmntp_data::{write_synthetic, SimulationConfig};

mod common;
use common::{mmntp, s, simulate_prepare_train, TINY_CONFIG};

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    highd: PathBuf,
    dataset: PathBuf,
    run: PathBuf,
    config: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let highd = root.join("highd");
        let config = SimulationConfig {
            seed: 5,
            minutes: 1.0,
            lanes_per_direction: 2,
            ..SimulationConfig::default()
        };
        let trained = simulate_prepare_train(&root, &highd, &config, TINY_CONFIG, &[]);
        Fixture {
            _dir: dir,
            root,
            highd,
            dataset: trained.dataset_dir,
            run: trained.run,
            config: trained.config_file,
        }
    })
}

fn err(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit 1, one `error:` line holding every one of `names`, no panic.
fn fails_naming(out: &Output, case: &str, names: &[&str]) {
    let e = err(out);
    assert_eq!(out.status.code(), Some(1), "{case}: {e}");
    assert!(!e.contains("panicked"), "{case}: {e}");
    assert!(
        e.trim().lines().last().unwrap_or("").starts_with("error: "),
        "{case}: {e}"
    );
    for name in names {
        assert!(e.contains(name), "{case}: `{name}` not in: {e}");
    }
}

fn ok(out: &Output, case: &str) {
    assert!(out.status.success(), "{case}: {}", err(out));
}

/// A fresh directory under the fixture's root.
fn case_dir(name: &str) -> PathBuf {
    let dir = fixture().root.join("cases").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
}

fn predict_to(out: &str) -> Output {
    let f = fixture();
    let checkpoint = f.run.join("last.safetensors");
    mmntp(&[
        "predict",
        "--checkpoint",
        s(&checkpoint),
        "--format",
        "highd",
        s(&f.highd),
        "--out",
        out,
    ])
}

#[cfg(unix)]
fn mkfifo(path: &Path) {
    let status = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(status.success());
}

#[cfg(unix)]
#[test]
fn outputs_go_through_devices_fifos_and_stdout_and_never_replace_links() {
    use std::os::unix::fs::FileTypeExt;
    let dir = case_dir("through");
    // A device is written through, not replaced by a regular file.
    ok(&predict_to("/dev/null"), "--out /dev/null");
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
    // `-` is standard output.
    let out = predict_to("-");
    ok(&out, "--out -");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert!(!json["vehicles"].as_array().unwrap().is_empty(), "{json}");
    // A FIFO is written through: its reader gets the JSON and the FIFO stays a FIFO.
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    // The reader drains the FIFO into a file (a piped stdout that nobody reads while
    // predict runs would fill up and block both).
    let drained = dir.join("drained.json");
    let mut reader = Command::new("cat")
        .arg(&fifo)
        .stdout(std::fs::File::create(&drained).unwrap())
        .spawn()
        .unwrap();
    ok(&predict_to(s(&fifo)), "--out FIFO");
    assert!(reader.wait().unwrap().success());
    let via_fifo: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&drained).unwrap()).unwrap();
    assert_eq!(via_fifo, json);
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    // A symbolic link is never replaced nor followed to a regular file.
    let target = dir.join("precious.json");
    std::fs::write(&target, b"keep me").unwrap();
    let link = dir.join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    fails_naming(
        &predict_to(s(&link)),
        "--out symlink",
        &["link.json", "symbolic link"],
    );
    assert_eq!(std::fs::read(&target).unwrap(), b"keep me");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    // A 250-byte output name works: the temporary name is short.
    let long = dir.join(format!("{}.json", "p".repeat(245)));
    ok(&predict_to(s(&long)), "250-byte name");
    assert!(long.is_file());
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
}

#[test]
fn an_output_that_is_one_of_the_inputs_is_refused_and_the_input_kept() {
    let f = fixture();
    let tracks = f.highd.join("01_tracks.csv");
    let before = std::fs::read(&tracks).unwrap();
    fails_naming(
        &predict_to(s(&tracks)),
        "predict --out recording",
        &["input"],
    );
    let npz_case = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&f.highd),
        "--out",
        s(&case_dir("npz").join("ds")),
        "--export-npz",
        s(&tracks),
    ]);
    fails_naming(&npz_case, "prepare --export-npz on an input", &["input"]);
    assert_eq!(std::fs::read(&tracks).unwrap(), before);
    let checkpoint = f.run.join("last.safetensors");
    let weights = std::fs::read(&checkpoint).unwrap();
    let evaluate = mmntp(&[
        "evaluate",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&checkpoint),
        "--json",
        s(&checkpoint),
    ]);
    fails_naming(&evaluate, "evaluate --json on the checkpoint", &["input"]);
    let plot = mmntp(&["plot", "training", s(&f.run), "--out", s(&checkpoint)]);
    fails_naming(&plot, "plot training --out last.safetensors", &["input"]);
    assert_eq!(std::fs::read(&checkpoint).unwrap(), weights);
    // prepare --out on the recordings' own directory: it holds files prepare did not write.
    let prepare = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&f.highd),
        "--out",
        s(&f.highd),
    ]);
    fails_naming(&prepare, "prepare --out on the input directory", &["01_"]);
    assert_eq!(std::fs::read(&tracks).unwrap(), before);
}

#[test]
fn finished_outputs_are_replaced_only_with_force() {
    let f = fixture();
    let dir = case_dir("force");
    let recordings = dir.join("recordings");
    copy_dir(&f.highd, &recordings);
    let before = std::fs::read(recordings.join("01_tracks.csv")).unwrap();
    let simulate = |extra: &[&str]| {
        let mut args = vec![
            "simulate",
            "--out",
            s(&recordings),
            "--recordings",
            "1",
            "--minutes",
            "0.5",
            "--seed",
            "99",
        ];
        args.extend_from_slice(extra);
        mmntp(&args)
    };
    fails_naming(
        &simulate(&[]),
        "simulate into recordings",
        &["--force", "01_"],
    );
    assert_eq!(
        std::fs::read(recordings.join("01_tracks.csv")).unwrap(),
        before
    );
    ok(&simulate(&["--force"]), "simulate --force");
    assert_ne!(
        std::fs::read(recordings.join("01_tracks.csv")).unwrap(),
        before
    );

    let run = dir.join("run");
    copy_dir(&f.run, &run);
    let model = std::fs::read(run.join("last.safetensors")).unwrap();
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--data",
            s(&f.dataset),
            "--out",
            s(&run),
            "--config",
            s(&f.config),
        ];
        args.extend_from_slice(extra);
        mmntp(&args)
    };
    fails_naming(
        &train(&[]),
        "train into a finished run",
        &["--resume", "--force"],
    );
    assert_eq!(std::fs::read(run.join("last.safetensors")).unwrap(), model);
    fails_naming(&train(&["--epochs", "0"]), "--epochs 0", &["--epochs"]);
    ok(&train(&["--force", "--seed", "3"]), "train --force");
    assert_ne!(std::fs::read(run.join("last.safetensors")).unwrap(), model);
}

#[test]
fn resume_refuses_options_that_contradict_the_run() {
    let f = fixture();
    let dir = case_dir("resume");
    let run = dir.join("run");
    copy_dir(&f.run, &run);
    let resume = |data: &Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--data",
            s(data),
            "--out",
            s(&run),
            "--resume",
            "--epochs",
            "2",
        ];
        args.extend_from_slice(extra);
        mmntp(&args)
    };
    fails_naming(
        &resume(&f.dataset, &["--modes", "3"]),
        "--resume --modes",
        &["--modes", "2 modes"],
    );
    // Another dataset: another recording, so other normalisation statistics.
    let other_rec = dir.join("other");
    let config = SimulationConfig {
        seed: 77,
        minutes: 1.0,
        lanes_per_direction: 2,
        ..SimulationConfig::default()
    };
    write_synthetic(&other_rec, "01", &config).unwrap();
    let other = dir.join("other-ds");
    ok(
        &mmntp(&[
            "prepare",
            "--format",
            "highd",
            s(&other_rec),
            "--out",
            s(&other),
        ]),
        "prepare other",
    );
    fails_naming(
        &resume(&other, &[]),
        "--resume --data OTHER",
        &["not the dataset"],
    );
}

#[test]
fn two_trains_on_one_run_directory_do_not_mix() {
    let f = fixture();
    let dir = case_dir("lock");
    let run = dir.join("run");
    let long_config = dir.join("long.toml");
    std::fs::write(
        &long_config,
        TINY_CONFIG.replace("epochs = 1", "epochs = 100000"),
    )
    .unwrap();
    let mut first = Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args([
            "train",
            "--data",
            s(&f.dataset),
            "--out",
            s(&run),
            "--config",
            s(&long_config),
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = run.join("train.lock");
    let started = Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |t| t.trim().is_empty()) {
        assert!(started.elapsed() < Duration::from_secs(60), "no lock file");
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = mmntp(&[
        "train",
        "--data",
        s(&f.dataset),
        "--out",
        s(&run),
        "--config",
        s(&f.config),
        "--force",
    ]);
    fails_naming(
        &second,
        "second train",
        &["in use", &first.id().to_string()],
    );
    first.kill().unwrap();
    first.wait().unwrap();
    // The killed process's lock file is left behind, but its lock went with it.
    assert!(lock.exists());
    ok(
        &mmntp(&[
            "train",
            "--data",
            s(&f.dataset),
            "--out",
            s(&run),
            "--config",
            s(&f.config),
            "--force",
        ]),
        "train after a killed one",
    );
}

/// Prepares `recordings` into `out` with `seed` through the binary.
fn prepare_command(recordings: &Path, out: &Path, seed: &str) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_mmntp"));
    command
        .args([
            "prepare",
            "--format",
            "highd",
            s(recordings),
            "--out",
            s(out),
            "--seed",
            seed,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    command
}

#[test]
fn a_dataset_is_old_or_new_after_a_kill_at_any_point_of_prepare() {
    let f = fixture();
    let dir = case_dir("kill");
    let recordings = dir.join("recordings");
    let config = SimulationConfig {
        seed: 21,
        minutes: 2.0,
        lanes_per_direction: 2,
        ..SimulationConfig::default()
    };
    write_synthetic(&recordings, "01", &config).unwrap();
    copy_dir(&f.highd, &recordings.join("second"));
    let inputs = [recordings.clone(), recordings.join("second")];
    let reference = |seed: &str| {
        let out = dir.join(format!("ref-{seed}"));
        let mut c = prepare_command(&inputs[0], &out, seed);
        c.arg(&inputs[1]);
        let started = Instant::now();
        assert!(c.status().unwrap().success());
        (
            std::fs::read(out.join("meta.json")).unwrap(),
            started.elapsed(),
        )
    };
    let (old, _) = reference("1");
    let (new, took) = reference("2");
    assert_ne!(old, new);
    let target = dir.join("ds");
    let mut c = prepare_command(&inputs[0], &target, "1");
    assert!(c.arg(&inputs[1]).status().unwrap().success());
    let steps = 8;
    let mut outcomes = [0usize; 2];
    for k in 0..steps {
        let delay = took.mul_f64(k as f64 / (steps - 2) as f64);
        let mut c = prepare_command(&inputs[0], &target, "2");
        let mut child = c.arg(&inputs[1]).spawn().unwrap();
        std::thread::sleep(delay);
        let _ = child.kill();
        child.wait().unwrap();
        let meta = std::fs::read(target.join("meta.json")).unwrap();
        let is_new = meta == new;
        assert!(
            is_new || meta == old,
            "kill after {delay:?}: meta.json is neither version"
        );
        // Whatever version it is, every file belongs to it: the dataset loads.
        if let Err(e) = mmntp_data::Dataset::load(&target) {
            panic!("kill after {delay:?}: the dataset does not load: {e}");
        }
        outcomes[usize::from(is_new)] += 1;
        if is_new {
            // Back to the old version for the next kill.
            let mut c = prepare_command(&inputs[0], &target, "1");
            assert!(c.arg(&inputs[1]).status().unwrap().success());
        }
    }
    assert!(
        outcomes[0] > 0,
        "no kill landed before the end: {outcomes:?}"
    );
    // Nothing but the dataset and at most temporary directories is left beside it.
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            ["recordings", "ref-1", "ref-2", "ds"].contains(&name.as_str())
                || name.starts_with(".mmntp-"),
            "{name}"
        );
    }
}

#[cfg(unix)]
#[test]
fn a_full_disk_leaves_the_old_dataset_and_output() {
    let f = fixture();
    let dir = case_dir("full");
    let target = dir.join("ds");
    copy_dir(&f.dataset, &target);
    let before = std::fs::read(target.join("meta.json")).unwrap();
    // A file-size limit of 64 KB stands in for a full disk (SIGXFSZ ignored, so a write
    // fails with EFBIG as on ENOSPC).
    let script = format!(
        "trap '' XFSZ; ulimit -f 64; exec '{}' prepare --format highd '{}' --out '{}'",
        env!("CARGO_BIN_EXE_mmntp"),
        s(&f.highd),
        s(&target)
    );
    let out = Command::new("sh").arg("-c").arg(&script).output().unwrap();
    fails_naming(&out, "prepare on a full disk", &["ds"]);
    assert_eq!(std::fs::read(target.join("meta.json")).unwrap(), before);
    mmntp_data::Dataset::load(&target).expect("the old dataset still loads");
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(leftovers.len(), 1, "the temporary directory is removed");
}

#[test]
fn dataset_files_are_tied_to_their_dataset_and_split() {
    let f = fixture();
    let dir = case_dir("tied");
    let train = |data: &Path| {
        mmntp(&[
            "train",
            "--data",
            s(data),
            "--out",
            s(&dir.join("run")),
            "--config",
            s(&f.config),
            "--force",
        ])
    };
    let swapped = dir.join("swapped");
    copy_dir(&f.dataset, &swapped);
    std::fs::rename(swapped.join("train.bin"), swapped.join("tmp")).unwrap();
    std::fs::rename(swapped.join("val.bin"), swapped.join("train.bin")).unwrap();
    std::fs::rename(swapped.join("tmp"), swapped.join("val.bin")).unwrap();
    fails_naming(
        &train(&swapped),
        "swapped splits",
        &["train.bin", "meta.json"],
    );

    let other_rec = dir.join("other-rec");
    let config = SimulationConfig {
        seed: 8,
        minutes: 1.0,
        lanes_per_direction: 2,
        ..SimulationConfig::default()
    };
    write_synthetic(&other_rec, "01", &config).unwrap();
    let other = dir.join("other");
    ok(
        &mmntp(&[
            "prepare",
            "--format",
            "highd",
            s(&other_rec),
            "--out",
            s(&other),
        ]),
        "prepare other",
    );
    let mixed = dir.join("mixed");
    copy_dir(&f.dataset, &mixed);
    std::fs::copy(other.join("val.bin"), mixed.join("val.bin")).unwrap();
    fails_naming(&train(&mixed), "a split from another dataset", &["val.bin"]);

    let bad_stats = dir.join("stats");
    copy_dir(&f.dataset, &bad_stats);
    let meta_path = bad_stats.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
    meta["statistics"]["input_min"][0] = serde_json::json!(1000.0);
    std::fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    fails_naming(
        &train(&bad_stats),
        "input_min > input_max",
        &["meta.json", "minimum"],
    );

    let bad_counts = dir.join("counts");
    copy_dir(&f.dataset, &bad_counts);
    let meta_path = bad_counts.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
    let windows = meta["counts"][0]["windows"].as_u64().unwrap();
    meta["counts"][0]["windows"] = serde_json::json!(windows + 1);
    std::fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    fails_naming(
        &train(&bad_counts),
        "window count",
        &["train.bin", "windows"],
    );
}

/// The checkpoint's safetensors header (JSON) and the tensor bytes after it.
fn split_checkpoint(bytes: &[u8]) -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (header, bytes[8 + n..].to_vec())
}

fn join_checkpoint(header: &serde_json::Map<String, serde_json::Value>, body: &[u8]) -> Vec<u8> {
    let json = serde_json::to_vec(header).unwrap();
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&json);
    out.extend_from_slice(body);
    out
}

/// The fixture's checkpoint with its model configuration edited by `edit`.
fn checkpoint_with(name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let bytes = std::fs::read(fixture().run.join("last.safetensors")).unwrap();
    let (mut header, body) = split_checkpoint(&bytes);
    let key = "mmntp.config";
    let text = header["__metadata__"][key].as_str().unwrap().to_owned();
    let mut config: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(&mut config);
    header.get_mut("__metadata__").unwrap()[key] = serde_json::json!(config.to_string());
    let path = case_dir(name).join("model.safetensors");
    std::fs::write(&path, join_checkpoint(&header, &body)).unwrap();
    path
}

#[test]
fn sizes_in_configs_and_headers_are_bounded_before_anything_is_allocated() {
    let f = fixture();
    for (name, key, value) in [
        ("pred-len", "pred_len", 1_000_000u64),
        ("d-model", "d_model", 65536),
        ("layers", "layers", 100_000),
        ("modes", "modes", 100_000),
    ] {
        let path = checkpoint_with(name, |c| c[key] = serde_json::json!(value));
        let started = Instant::now();
        fails_naming(
            &mmntp(&["info", s(&path)]),
            name,
            &["model.safetensors", key],
        );
        assert!(started.elapsed() < Duration::from_secs(10), "{name}");
    }
    let eps = checkpoint_with("eps", |c| c["layer_norm_eps"] = serde_json::json!(-1e-5));
    fails_naming(
        &mmntp(&["info", s(&eps)]),
        "negative eps",
        &["layer_norm_eps"],
    );
    // A 2.5 GB file (sparse) whose header is a valid checkpoint's.
    let big = case_dir("big").join("big.safetensors");
    std::fs::copy(f.run.join("last.safetensors"), &big).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&big)
        .unwrap()
        .set_len(2_500_000_000)
        .unwrap();
    let started = Instant::now();
    fails_naming(
        &mmntp(&["info", s(&big)]),
        "2.5 GB checkpoint",
        &["big.safetensors", "bytes"],
    );
    assert!(started.elapsed() < Duration::from_secs(10));
    // Config files.
    let dir = case_dir("configs");
    for (name, text) in [
        ("layers", "[model]\nlayers = 100000\n"),
        ("d_model", "[model]\nd_model = 65536\nheads = 2\n"),
    ] {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = mmntp(&[
            "train",
            "--data",
            s(&f.dataset),
            "--out",
            s(&dir.join(name)),
            "--config",
            s(&path),
        ]);
        fails_naming(&out, name, &[name, "limit"]);
    }
    let out = mmntp(&[
        "train",
        "--data",
        s(&f.dataset),
        "--out",
        s(&dir.join("modes")),
        "--modes",
        "100000",
    ]);
    fails_naming(&out, "--modes 100000", &["modes", "limit"]);
}

#[cfg(unix)]
#[test]
fn devices_fifos_and_endless_streams_are_refused_quickly() {
    let dir = case_dir("devices");
    let started = Instant::now();
    fails_naming(
        &mmntp(&["info", "/dev/zero"]),
        "info /dev/zero",
        &["/dev/zero", "regular file"],
    );
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    fails_naming(
        &mmntp(&["info", s(&fifo)]),
        "info FIFO",
        &["fifo", "regular file"],
    );
    fails_naming(
        &mmntp(&["inspect", "--format", "ngsim", "/dev/urandom"]),
        "inspect /dev/urandom",
        &["/dev/urandom", "not a text file"],
    );
    assert!(started.elapsed() < Duration::from_secs(20));
}

#[test]
fn a_deeply_nested_xml_file_is_refused_without_overflowing_the_stack() {
    let dir = case_dir("nested");
    let path = dir.join("deep.xml");
    let depth = 100_000;
    let text = format!(
        "<?xml version=\"1.0\"?><commonRoad>{}{}</commonRoad>",
        "<a>".repeat(depth),
        "</a>".repeat(depth)
    );
    std::fs::write(&path, text).unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "commonroad", s(&path)]),
        "nested XML",
        &["deep.xml", "nest"],
    );
}

fn ngsim_fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../mmntp-data/tests/fixtures/ngsim/us101_small.txt")
}

#[cfg(unix)]
#[test]
fn a_pipe_input_is_read_once_and_prepares_as_its_file_does() {
    let dir = case_dir("pipe");
    let file = ngsim_fixture();
    let direct = mmntp(&[
        "prepare",
        "--format",
        "ngsim",
        s(&file),
        "--out",
        s(&dir.join("a")),
    ]);
    let script = format!(
        "exec '{}' prepare --format ngsim /dev/stdin --out '{}' < /dev/stdin",
        env!("CARGO_BIN_EXE_mmntp"),
        s(&dir.join("b"))
    );
    let piped = Command::new("sh")
        .arg("-c")
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            use std::io::Write;
            let bytes = std::fs::read(&file).unwrap();
            child.stdin.take().unwrap().write_all(&bytes).unwrap();
            child.wait_with_output()
        })
        .unwrap();
    assert_eq!(piped.status.code(), direct.status.code(), "{}", err(&piped));
    let strip = |o: &Output| {
        err(o)
            .replace(s(&file), "INPUT")
            .replace("/dev/stdin", "INPUT")
    };
    assert!(!err(&piped).contains("no data rows"), "{}", err(&piped));
    assert_eq!(strip(&piped), strip(&direct));
    // CR-only line ends read like LF ones.
    let cr = dir.join("cr.txt");
    std::fs::write(
        &cr,
        std::fs::read(&file)
            .unwrap()
            .iter()
            .map(|&b| if b == b'\n' { b'\r' } else { b })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let lf = mmntp(&["inspect", "--format", "ngsim", s(&file), "--json"]);
    let crs = mmntp(&["inspect", "--format", "ngsim", s(&cr), "--json"]);
    ok(&crs, "CR-only line ends");
    let json = |o: &Output| {
        let mut v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v.as_object_mut().unwrap().retain(|k, _| k != "recordings");
        v
    };
    assert_eq!(json(&crs), json(&lf));
}

/// A copy of the fixture's highD recording with `01_tracks.csv` rewritten by `edit`.
fn highd_edited(name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let dir = case_dir(name);
    copy_dir(&fixture().highd, &dir);
    let path = dir.join("01_tracks.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, edit(&text)).unwrap();
    dir
}

#[test]
fn bad_recordings_are_refused_with_the_reason() {
    let f = fixture();
    // A duplicated column: which one is meant is unknowable.
    let dup = highd_edited("dup-column", |t| {
        let (head, rest) = t.split_once('\n').unwrap();
        let rest: String = rest.lines().map(|l| format!("{l},1\n")).collect();
        format!("{head},x\n{rest}")
    });
    fails_naming(
        &mmntp(&["inspect", "--format", "highd", s(&dup)]),
        "duplicated column",
        &["01_tracks.csv", "`x`", "twice"],
    );
    // A 1e30 m glitch on one row.
    let glitch = highd_edited("glitch", |t| {
        let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
        let header: Vec<&str> = lines[0].split(',').collect();
        let x = header.iter().position(|h| *h == "x").unwrap();
        let mut cells: Vec<String> = lines[100].split(',').map(str::to_owned).collect();
        cells[x] = "1e30".into();
        lines[100] = cells.join(",");
        lines.join("\n") + "\n"
    });
    let out = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&glitch),
        "--out",
        s(&case_dir("glitch-ds")),
    ]);
    fails_naming(&out, "1e30 m glitch", &["jumps", "m/s"]);
    // The same recording twice under two ids.
    let twice = case_dir("twice");
    copy_dir(&f.highd, &twice);
    for file in ["tracks", "tracksMeta", "recordingMeta"] {
        let text = std::fs::read_to_string(f.highd.join(format!("01_{file}.csv"))).unwrap();
        std::fs::write(twice.join(format!("02_{file}.csv")), text).unwrap();
    }
    let out = mmntp(&[
        "prepare",
        "--format",
        "highd",
        s(&twice),
        "--out",
        s(&case_dir("twice-ds")),
    ]);
    fails_naming(&out, "a recording twice", &["same vehicles"]);
    // plot scene --count 0 draws nothing, so it is refused (a usage error).
    let out = mmntp(&[
        "plot",
        "scene",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.run.join("last.safetensors")),
        "--count",
        "0",
        "--out",
        s(&case_dir("scene").join("x.svg")),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", err(&out));
}

#[test]
fn non_finite_predictions_are_errors_not_nulls() {
    let f = fixture();
    // Huge finite weights: every output overflows.
    let bytes = std::fs::read(f.run.join("last.safetensors")).unwrap();
    let (header, body) = split_checkpoint(&bytes);
    let huge: Vec<u8> = body
        .chunks_exact(4)
        .flat_map(|_| 1e30f32.to_le_bytes())
        .collect();
    let path = case_dir("huge").join("huge.safetensors");
    std::fs::write(&path, join_checkpoint(&header, &huge)).unwrap();
    let out_file = case_dir("huge-out").join("p.json");
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(&path),
        "--format",
        "highd",
        s(&f.highd),
        "--out",
        s(&out_file),
    ]);
    fails_naming(&out, "huge weights", &["not finite"]);
    assert!(!out_file.exists());
}
