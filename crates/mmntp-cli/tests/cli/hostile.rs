//! Issue #18 through the real `mmntp` binary: outputs that never destroy, datasets that load
//! whole or not at all, bounded memory and time on hostile files, non-finite results as
//! errors, and options that do not apply refused. Each test is one kind of fault.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use mmntp_data::{write_synthetic, SimulationConfig};

use crate::common;
use common::{mmntp, s, tiny_run, TinyRun, TINY_CONFIG};

fn fixture() -> &'static TinyRun {
    static FIXTURE: OnceLock<TinyRun> = OnceLock::new();
    FIXTURE.get_or_init(|| tiny_run(5))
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
    // Output names of 245 to 255 bytes work (the temporary name is short): files, and a
    // dataset directory with its NPZ export.
    for n in [245, 250, 255] {
        let long = dir.join(format!("{}.json", "p".repeat(n - 5)));
        ok(&predict_to(s(&long)), &format!("{n}-byte name"));
        assert!(long.is_file());
    }
    let dataset = dir.join("d".repeat(255));
    let npz = dir.join(format!("{}.npz", "n".repeat(251)));
    ok(
        &mmntp(&[
            "prepare",
            "--format",
            "highd",
            s(&fixture().highd),
            "--out",
            s(&dataset),
            "--export-npz",
            s(&npz),
        ]),
        "255-byte dataset and NPZ names",
    );
    assert!(dataset.join("meta.json").is_file() && npz.is_file());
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

/// Another dataset, prepared once through the binary from another simulated recording (so
/// other normalisation statistics and other split files than the fixture's).
fn other_dataset() -> &'static Path {
    static OTHER: OnceLock<PathBuf> = OnceLock::new();
    OTHER.get_or_init(|| {
        let dir = case_dir("other-dataset");
        let config = SimulationConfig {
            seed: 77,
            minutes: 1.0,
            lanes_per_direction: 2,
            ..SimulationConfig::default()
        };
        write_synthetic(dir.join("recording"), "01", &config).unwrap();
        let other = dir.join("dataset");
        let out = mmntp(&[
            "prepare",
            "--format",
            "highd",
            s(&dir.join("recording")),
            "--out",
            s(&other),
        ]);
        ok(&out, "prepare another dataset");
        other
    })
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
    let other = other_dataset();
    fails_naming(
        &resume(other, &[]),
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

/// A write that fails part way (a file-size limit of 512 bytes: the disk fills up under the
/// predictions file) leaves the old file as it was and no temporary file beside it: the one
/// writer every output goes through (`mmntp_io::write_file`: checkpoints, resume state,
/// metrics.csv, predictions, tables, plots).
#[cfg(unix)]
#[test]
fn a_failed_output_write_keeps_the_old_file_whole() {
    let f = fixture();
    let dir = case_dir("short-write");
    let out = dir.join("predictions.json");
    ok(&predict_to(s(&out)), "predict");
    let full = std::fs::read(&out).unwrap();
    assert!(full.len() > 4096, "{} bytes", full.len());
    std::fs::write(&out, b"the old predictions").unwrap();
    let script = format!(
        "trap '' XFSZ; ulimit -f 1; exec '{}' predict --checkpoint '{}' --format highd '{}' --out '{}'",
        env!("CARGO_BIN_EXE_mmntp"),
        s(&f.run.join("last.safetensors")),
        s(&f.highd),
        s(&out)
    );
    let failed = Command::new("sh").arg("-c").arg(&script).output().unwrap();
    fails_naming(&failed, "predict onto a full disk", &["predictions.json"]);
    assert_eq!(std::fs::read(&out).unwrap(), b"the old predictions");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["predictions.json"], "no temporary file is left");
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

    let other = other_dataset();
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
    // The error names the checkpoint, the recording and the vehicle, not the output file.
    fails_naming(
        &out,
        "huge weights",
        &["huge.safetensors", "01_tracks.csv", "vehicle", "not finite"],
    );
    assert!(!err(&out).contains("p.json"), "{}", err(&out));
    assert!(!out_file.exists());
}

/// `01_tracks.csv`'s data row `row` (1-based) of the fixture edited by `edit(cells, column)`,
/// with the track id and frame of that row.
fn highd_row_edited(
    name: &str,
    rows: std::ops::Range<usize>,
    edit: impl Fn(&mut [String], &dyn Fn(&str) -> usize),
) -> (PathBuf, String, String) {
    let text = std::fs::read_to_string(fixture().highd.join("01_tracks.csv")).unwrap();
    let header: Vec<String> = text
        .lines()
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let first: Vec<String> = text
        .lines()
        .nth(rows.start)
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let (id, frame) = (first[column("id")].clone(), first[column("frame")].clone());
    let dir = highd_edited(name, |t| {
        let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
        for row in rows.clone() {
            let mut cells: Vec<String> = lines[row].split(',').map(str::to_owned).collect();
            // Only rows of the same track are edited.
            if cells[column("id")] == id {
                edit(&mut cells, &column);
            }
            lines[row] = cells.join(",");
        }
        lines.join("\n") + "\n"
    });
    (dir, id, frame)
}

fn shift_x(cells: &mut [String], column: &dyn Fn(&str) -> usize, by: f64) {
    let x = column("x");
    cells[x] = (cells[x].parse::<f64>().unwrap() + by).to_string();
}

#[test]
fn impossible_motion_is_refused_naming_file_track_and_frame_and_mended_with_repair() {
    let f = fixture();
    // A vehicle that jumps 914 m for one frame: `predict` refuses it, naming the file, the
    // track, the frame and `--repair`...
    let (jump, id, frame) = highd_row_edited(
        "jump",
        100..101,
        |c: &mut [String], col: &dyn Fn(&str) -> usize| shift_x(c, col, 914.0),
    );
    let out_file = case_dir("jump-out").join("p.json");
    let predict = |extra: &[&str]| {
        let mut args = vec![
            "predict",
            "--checkpoint",
            s(&f.checkpoint),
            "--format",
            "highd",
            s(&jump),
            "--out",
            s(&out_file),
        ];
        args.extend_from_slice(extra);
        mmntp(&args)
    };
    fails_naming(
        &predict(&[]),
        "914 m jump",
        &[
            "01_tracks.csv",
            &format!("track {id}, frame {frame}"),
            "jumps",
            "--repair",
        ],
    );
    assert!(!out_file.exists());
    // ...and `--repair` interpolates the frame, says so, and predicts finite positions.
    let out = predict(&["--repair"]);
    ok(&out, "914 m jump --repair");
    assert!(
        err(&out).contains("01_tracks.csv: repaired impossible motion in 1 tracks (1 glitch frames interpolated, 0 dropped"),
        "{}",
        err(&out)
    );
    let written = std::fs::read_to_string(&out_file).unwrap();
    assert!(
        !written.contains("null") && written.contains("\"vehicles\":[{"),
        "no finite predictions in {}",
        out_file.display()
    );

    // A 1e30 m position on one row: the dataset `prepare --repair` makes has the statistics of
    // the clean recording's (the glitch sets no normalisation range).
    let (glitch, ..) = highd_row_edited(
        "glitch-1e30",
        200..201,
        |c: &mut [String], col: &dyn Fn(&str) -> usize| {
            c[col("x")] = "1e30".into();
        },
    );
    let prepare = |input: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec!["prepare", "--format", "highd", s(input), "--out", s(out)];
        args.extend_from_slice(extra);
        mmntp(&args)
    };
    let dir = case_dir("glitch-1e30-ds");
    fails_naming(
        &prepare(&glitch, &dir.join("ds"), &[]),
        "1e30 glitch",
        &["01_tracks.csv", "jumps", "--repair"],
    );
    ok(
        &prepare(&glitch, &dir.join("ds"), &["--repair"]),
        "1e30 --repair",
    );
    ok(&prepare(&f.highd, &dir.join("clean"), &[]), "clean");
    let stats = |d: &Path| {
        let meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join("meta.json")).unwrap()).unwrap();
        let values = |key: &str| -> Vec<f64> {
            meta["statistics"][key]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        [
            values("input_min"),
            values("input_max"),
            values("target_min"),
            values("target_max"),
        ]
    };
    let (repaired, clean) = (stats(&dir.join("ds")), stats(&dir.join("clean")));
    assert_eq!(
        repaired.iter().flatten().count(),
        clean.iter().flatten().count()
    );
    for (r, c) in repaired.iter().flatten().zip(clean.iter().flatten()) {
        assert!(
            (r - c).abs() <= 0.05 * c.abs().max(1.0),
            "{repaired:?} vs {clean:?}"
        );
    }

    // A vehicle 914 m off from some frame on is no glitch: refused with --repair too.
    let (moved, id, frame) = highd_row_edited(
        "moved",
        100..160,
        |c: &mut [String], col: &dyn Fn(&str) -> usize| shift_x(c, col, 914.0),
    );
    fails_naming(
        &prepare(&moved, &case_dir("moved-ds").join("ds"), &["--repair"]),
        "permanent jump",
        &[&format!("track {id}, frame {frame}"), "not repairable"],
    );

    // The same mechanism for another format: an NGSIM vehicle 3000 ft ahead for one frame.
    let fixture_rows = std::fs::read_to_string(ngsim_fixture()).unwrap();
    let mut ngsim = String::new();
    for line in fixture_rows
        .lines()
        .filter(|l| l.split_whitespace().nth(1) == Some("100"))
    {
        let c: Vec<f64> = line
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        for k in 0..40 {
            let mut row = c.clone();
            row[1] += k as f64;
            row[2] = 40.0;
            row[3] += 100.0 * k as f64;
            row[5] += 3.0 * k as f64 + if c[0] == 1.0 && k == 20 { 3000.0 } else { 0.0 };
            let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
            ngsim.push_str(&cells.join(" "));
            ngsim.push('\n');
        }
    }
    let path = case_dir("ngsim-jump").join("jump.txt");
    std::fs::write(&path, ngsim).unwrap();
    fails_naming(
        &mmntp(&["inspect", "--format", "ngsim", s(&path)]),
        "NGSIM jump",
        &["jump.txt", "frame 120", "--repair"],
    );
    let out = mmntp(&["inspect", "--format", "ngsim", s(&path), "--repair"]);
    ok(&out, "NGSIM jump --repair");
    assert!(
        err(&out).contains("jump.txt: repaired impossible motion in 1 tracks"),
        "{}",
        err(&out)
    );
}

/// The recording's columns as a table: header cells and rows of cells.
fn csv_table(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let split = |l: &str| l.split(',').map(str::to_owned).collect::<Vec<_>>();
    let header = split(lines.next().unwrap());
    (header, lines.map(split).collect())
}

fn write_csv_table(path: &Path, header: &[String], rows: &[Vec<String>]) {
    let mut text = header.join(",") + "\n";
    for row in rows {
        text.push_str(&row.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn predict_without_frame_is_quick_and_right_when_one_track_is_10_12_frames_away() {
    let f = fixture();
    let dir = case_dir("far-frames");
    copy_dir(&f.highd, &dir);
    const FAR: i64 = 1_000_000_000_000;
    // The last track lives 10^12 frames later; no other track names it as a neighbour.
    let (header, mut rows) = csv_table(&dir.join("01_tracks.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let far_id = rows.last().unwrap()[col("id")].clone();
    let neighbour_columns: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| h.ends_with("Id") && *h != "laneId")
        .map(|(k, _)| k)
        .collect();
    for row in &mut rows {
        if row[col("id")] == far_id {
            row[col("frame")] = (row[col("frame")].parse::<i64>().unwrap() + FAR).to_string();
        }
        for &k in &neighbour_columns {
            if row[k] == far_id {
                row[k] = "0".into();
            }
        }
    }
    write_csv_table(&dir.join("01_tracks.csv"), &header, &rows);
    let (meta_header, mut meta) = csv_table(&dir.join("01_tracksMeta.csv"));
    let mcol = |name: &str| meta_header.iter().position(|h| h == name).unwrap();
    for row in &mut meta {
        if row[mcol("id")] == far_id {
            for c in ["initialFrame", "finalFrame"] {
                row[mcol(c)] = (row[mcol(c)].parse::<i64>().unwrap() + FAR).to_string();
            }
        }
    }
    write_csv_table(&dir.join("01_tracksMeta.csv"), &meta_header, &meta);

    let out_file = case_dir("far-frames-out").join("p.json");
    let start = Instant::now();
    let out = mmntp(&[
        "predict",
        "--checkpoint",
        s(&f.run.join("last.safetensors")),
        "--format",
        "highd",
        s(&dir),
        "--out",
        s(&out_file),
    ]);
    ok(&out, "far frames");
    assert!(
        start.elapsed() < Duration::from_secs(60),
        "{:?}",
        start.elapsed()
    );
    let far: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&out_file).unwrap()).unwrap();
    // The same model on the untouched recording: the frame chosen with the far track must hold
    // at least as many vehicles, less the one track moved away.
    let clean_file = case_dir("far-frames-clean").join("p.json");
    ok(&predict_to(s(&clean_file)), "clean");
    let clean: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&clean_file).unwrap()).unwrap();
    let vehicles = |v: &serde_json::Value| v["vehicles"].as_array().unwrap().len();
    assert!(far["frame"].as_i64().unwrap() < FAR, "{}", far["frame"]);
    assert!(
        vehicles(&far) >= 1 && vehicles(&far) + 1 >= vehicles(&clean),
        "{far} vs {clean}"
    );
    assert!(far["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .all(|v| v["vehicle"].as_u64() != far_id.parse().ok()));
}

/// The fixture's checkpoint turned into a consistent 17-feature model: the embedding's last
/// input column and the last feature's normalisation dropped, the configuration saying 17.
fn seventeen_feature_checkpoint() -> PathBuf {
    let bytes = std::fs::read(fixture().run.join("last.safetensors")).unwrap();
    let (mut header, body) = split_checkpoint(&bytes);
    let mut tensors: Vec<(String, usize, usize)> = header
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let o = v["data_offsets"].as_array().unwrap();
            (
                k.clone(),
                o[0].as_u64().unwrap() as usize,
                o[1].as_u64().unwrap() as usize,
            )
        })
        .collect();
    tensors.sort_by_key(|t| t.1);
    let mut new_body = Vec::new();
    for (name, a, b) in tensors {
        let entry = header.get_mut(&name).unwrap();
        let mut data = body[a..b].to_vec();
        if name == "encoder_embedding.weight" {
            let rows = entry["shape"][0].as_u64().unwrap() as usize;
            assert_eq!(entry["shape"][1], 18);
            data = data
                .chunks_exact(18 * 4)
                .flat_map(|row| row[..17 * 4].to_vec())
                .collect();
            entry["shape"] = serde_json::json!([rows, 17]);
        }
        let start = new_body.len();
        new_body.extend_from_slice(&data);
        entry["data_offsets"] = serde_json::json!([start, new_body.len()]);
    }
    let meta = header.get_mut("__metadata__").unwrap();
    let mut config: serde_json::Value =
        serde_json::from_str(meta["mmntp.config"].as_str().unwrap()).unwrap();
    config["features"] = serde_json::json!(17);
    meta["mmntp.config"] = serde_json::json!(config.to_string());
    let mut norm: serde_json::Value =
        serde_json::from_str(meta["mmntp.normalisation"].as_str().unwrap()).unwrap();
    for key in ["input_min", "input_max"] {
        norm[key].as_array_mut().unwrap().truncate(17);
    }
    meta["mmntp.normalisation"] = serde_json::json!(norm.to_string());
    let path = case_dir("seventeen").join("model17.safetensors");
    std::fs::write(&path, join_checkpoint(&header, &new_body)).unwrap();
    path
}

#[test]
fn a_17_feature_checkpoint_is_refused_naming_the_checkpoint() {
    let f = fixture();
    let model = seventeen_feature_checkpoint();
    ok(
        &mmntp(&["info", s(&model)]),
        "info on a 17-feature checkpoint",
    );
    let dir = case_dir("seventeen-out");
    let out = |name: &str| dir.join(name).to_str().unwrap().to_owned();
    let windows = dir.join("windows.json");
    let window = vec![vec![0.5f32; 17]; 15];
    std::fs::write(
        &windows,
        serde_json::json!({"windows": [window], "last_displacements": [[0.0, 1.0]]}).to_string(),
    )
    .unwrap();
    let cases: Vec<(&str, Vec<String>, String)> = vec![
        (
            "predict a recording",
            vec![
                "predict".into(),
                "--checkpoint".into(),
                s(&model).into(),
                "--format".into(),
                "highd".into(),
                s(&f.highd).into(),
                "--out".into(),
                out("p.json"),
            ],
            out("p.json"),
        ),
        (
            "predict --windows",
            vec![
                "predict".into(),
                "--checkpoint".into(),
                s(&model).into(),
                "--windows".into(),
                s(&windows).into(),
                "--out".into(),
                out("w.json"),
            ],
            out("w.json"),
        ),
        (
            "evaluate",
            vec![
                "evaluate".into(),
                "--data".into(),
                s(&f.dataset).into(),
                "--checkpoint".into(),
                s(&model).into(),
                "--json".into(),
                out("e.json"),
            ],
            out("e.json"),
        ),
        (
            "plot scene",
            vec![
                "plot".into(),
                "scene".into(),
                "--data".into(),
                s(&f.dataset).into(),
                "--checkpoint".into(),
                s(&model).into(),
                "--out".into(),
                out("scene.svg"),
            ],
            out("scene.svg"),
        ),
    ];
    for (case, args, output) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = mmntp(&args);
        fails_naming(&o, case, &["model17.safetensors", "17"]);
        let last = err(&o).trim().lines().last().unwrap().to_owned();
        assert!(!last.contains(&output), "{case}: names the output: {last}");
        assert!(!Path::new(&output).exists(), "{case}");
    }
}

#[cfg(unix)]
#[test]
fn every_out_option_writes_through_dev_null_and_to_stdout() {
    use std::os::unix::fs::FileTypeExt;
    let f = fixture();
    let scratch = case_dir("streams");
    let is_null_a_device = || {
        std::fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device()
    };
    for (k, target) in ["/dev/null", "-"].into_iter().enumerate() {
        let stdout = target == "-";
        let out = predict_to(target);
        ok(&out, &format!("predict --out {target}"));
        if stdout {
            let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert!(!json["vehicles"].as_array().unwrap().is_empty());
        }
        let out = mmntp(&[
            "evaluate",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.checkpoint),
            "--json",
            target,
        ]);
        ok(&out, &format!("evaluate --json {target}"));
        if stdout {
            let json: serde_json::Value = serde_json::from_slice(&out.stdout)
                .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
            assert!(!json["rows"].as_array().unwrap().is_empty(), "{json}");
            assert!(err(&out).contains("windows"), "the tables go to stderr");
        }
        let out = mmntp(&["plot", "training", s(&f.run), "--out", target]);
        ok(&out, &format!("plot training --out {target}"));
        if stdout {
            assert!(String::from_utf8_lossy(&out.stdout).contains("<svg"));
        }
        let out = mmntp(&[
            "plot",
            "scene",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.checkpoint),
            "--index",
            "0",
            "--out",
            target,
        ]);
        ok(&out, &format!("plot scene --out {target}"));
        if stdout {
            assert!(String::from_utf8_lossy(&out.stdout).contains("<svg"));
        }
        let out = mmntp(&[
            "prepare",
            "--format",
            "highd",
            s(&f.highd),
            "--out",
            s(&scratch.join(format!("ds{k}"))),
            "--export-npz",
            target,
        ]);
        ok(&out, &format!("prepare --export-npz {target}"));
        if stdout {
            assert!(out.stdout.starts_with(b"PK"), "an NPZ (zip) on stdout");
        }
        assert!(is_null_a_device(), "after {target}");
    }
    // Several scenes do not fit one stream.
    let out = mmntp(&[
        "plot",
        "scene",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.checkpoint),
        "--count",
        "2",
        "--out",
        "-",
    ]);
    fails_naming(&out, "plot scene --count 2 --out -", &["one scene"]);
    // Commands whose --out is a directory refuse a device, and leave it one.
    for args in [
        vec!["simulate", "--out", "/dev/null", "--minutes", "0.2"],
        vec![
            "train",
            "--data",
            s(&f.dataset),
            "--out",
            "/dev/null",
            "--config",
            s(&f.config),
        ],
        vec![
            "evaluate",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.checkpoint),
            "--out",
            "/dev/null",
        ],
    ] {
        fails_naming(&mmntp(&args), args[0], &["/dev/null", "directory"]);
        assert!(is_null_a_device(), "after {}", args[0]);
    }
}

#[test]
fn a_negative_exid_lane_width_is_refused_naming_file_row_and_column() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../mmntp-data/tests/fixtures/exid");
    let dir = case_dir("exid-lane-width");
    copy_dir(&fixture, &dir);
    let (header, mut rows) = csv_table(&dir.join("01_tracks.csv"));
    let width = header.iter().position(|h| h == "laneWidth").unwrap();
    rows[2][width] = "-3.5".into();
    write_csv_table(&dir.join("01_tracks.csv"), &header, &rows);
    ok(
        &mmntp(&["inspect", "--format", "exid", s(&fixture)]),
        "the clean exiD fixture",
    );
    fails_naming(
        &mmntp(&["inspect", "--format", "exid", s(&dir)]),
        "negative laneWidth",
        &["01_tracks.csv", "row 4", "laneWidth", "-3.5"],
    );
}

#[test]
fn window_sizes_in_a_dataset_are_bounded_before_anything_is_allocated() {
    let f = fixture();
    for (key, value) in [("observed", 1_000_000u64), ("predicted", 1 << 61)] {
        let dir = case_dir(&format!("huge-{key}"));
        copy_dir(&f.dataset, &dir);
        let meta_path = dir.join("meta.json");
        let mut meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
        meta["config"]["windows"][key] = serde_json::json!(value);
        std::fs::write(&meta_path, meta.to_string()).unwrap();
        let started = Instant::now();
        let out = mmntp(&[
            "train",
            "--data",
            s(&dir),
            "--out",
            s(&dir.join("run")),
            "--config",
            s(&f.config),
        ]);
        fails_naming(&out, key, &["train.bin", "meta.json"]);
        assert!(started.elapsed() < Duration::from_secs(10), "{key}");
    }
}
