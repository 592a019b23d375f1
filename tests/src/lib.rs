//! Cross-crate reliability tooling: a random-mutation fuzzer for every reader and loader of
//! the workspace (cargo-fuzz needs a nightly toolchain, so this runs on stable), driven by
//! `cargo xtask fuzz` and by the quick regression tests in `tests/tests/`.
//!
//! Each target starts from valid inputs (repository fixtures, or files it generates itself),
//! applies a few random mutations (byte flips, truncation, deleted or repeated lines, cells
//! replaced by hostile tokens), writes the result to a temporary directory and runs the
//! reader. An `Err` is the expected outcome for most mutants; a panic is a finding and its
//! input is saved.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mmntp_data::{read_commonroad, read_exid, read_highd, read_ngsim, ExidOptions, NgsimOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The fuzz targets, in the order `cargo xtask fuzz` runs them.
pub const TARGETS: [&str; 7] = [
    "highd",
    "ngsim",
    "exid",
    "commonroad",
    "checkpoint",
    "dataset",
    "dataset-checksummed",
];

/// Cells a file should never contain, or contains only at its limits.
const TOKENS: [&str; 16] = [
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "-1",
    "0",
    "",
    "99999999999999999999",
    "-9223372036854775808",
    "4294967295",
    "x",
    ",",
    ";",
    "\"",
    "<",
    "\u{feff}",
];

/// A valid input: named files, one of which each iteration mutates.
#[derive(Debug, Clone)]
pub struct Seed {
    pub files: Vec<(String, Vec<u8>)>,
}

/// What one target's run did.
#[derive(Debug, Clone)]
pub struct FuzzReport {
    pub target: String,
    pub iterations: u64,
    pub seconds: f64,
    /// Mutants the reader accepted (`Ok`).
    pub accepted: u64,
    /// Mutants the reader rejected with an error.
    pub rejected: u64,
    /// Panic messages with the directory holding the input that caused each.
    pub panics: Vec<(String, PathBuf)>,
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

fn fixture_files(dir: &Path, names: &[&str]) -> Result<Seed, String> {
    let files = names
        .iter()
        .map(|n| Ok((n.to_string(), read(&dir.join(n))?)))
        .collect::<Result<_, String>>()?;
    Ok(Seed { files })
}

/// The valid inputs of `target`. `scratch` holds files a target generates (a checkpoint,
/// a dataset).
pub fn seeds(target: &str, scratch: &Path) -> Result<Vec<Seed>, String> {
    let fixtures = workspace().join("crates/mmntp-data/tests/fixtures");
    let recording = ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"];
    match target {
        "highd" => {
            // The hand-written fixture and a simulated minute (many tracks, lane changes).
            let mut seeds = vec![fixture_files(&fixtures.join("highd"), &recording)?];
            let config = mmntp_data::SimulationConfig {
                seed: 3,
                minutes: 0.2,
                lanes_per_direction: 2,
                ..mmntp_data::SimulationConfig::default()
            };
            let dir = scratch.join("highd-seed");
            mmntp_data::write_synthetic(&dir, "01", &config).map_err(|e| e.to_string())?;
            seeds.push(fixture_files(&dir, &recording)?);
            Ok(seeds)
        }
        "ngsim" => Ok(vec![fixture_files(
            &fixtures.join("ngsim"),
            &["us101_small.txt"],
        )?]),
        "exid" => Ok(vec![fixture_files(&fixtures.join("exid"), &recording)?]),
        "commonroad" => {
            let real = workspace().join("../shared/data/real/commonroad_ngsim_us101");
            let file = real.join("USA_US101-32_1_T-1.xml");
            if !file.is_file() {
                return Err(format!(
                    "{} is absent (a user's clone has no shared data)",
                    file.display()
                ));
            }
            Ok(vec![Seed {
                files: vec![("scenario.xml".into(), read(&file)?)],
            }])
        }
        "checkpoint" => {
            let mut config = mmntp_nn::ModelConfig::small();
            config.d_model = 8;
            config.heads = 2;
            config.ff = 8;
            config.layers = 1;
            config.modes = 2;
            config.man_hidden = 4;
            let store = mmntp_nn::ParamStore::init(&config, 1);
            let path = scratch.join("model.safetensors");
            mmntp_nn::save_checkpoint(
                &path,
                &config,
                &mmntp_nn::Normalisation::identity(config.features),
                &store,
            )
            .map_err(|e| e.to_string())?;
            Ok(vec![Seed {
                files: vec![("model.safetensors".into(), read(&path)?)],
            }])
        }
        "dataset" | "dataset-checksummed" => {
            let config = mmntp_data::SimulationConfig {
                seed: 3,
                minutes: 0.5,
                lanes_per_direction: 2,
                ..mmntp_data::SimulationConfig::default()
            };
            let (synthetic, _) =
                mmntp_data::write_synthetic(scratch.join("dataset-recording"), "01", &config)
                    .map_err(|e| e.to_string())?;
            let dataset = mmntp_data::prepare(
                &[synthetic.recording],
                &mmntp_data::PrepareConfig::default(),
            )
            .map_err(|e| e.to_string())?;
            let dir = scratch.join("dataset-seed");
            dataset.save(&dir).map_err(|e| e.to_string())?;
            let mut names: Vec<String> = std::fs::read_dir(&dir)
                .map_err(|e| e.to_string())?
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .collect();
            names.sort();
            let names: Vec<&str> = names.iter().map(String::as_str).collect();
            Ok(vec![fixture_files(&dir, &names)?])
        }
        other => Err(format!(
            "unknown fuzz target `{other}` (targets: {})",
            TARGETS.join(", ")
        )),
    }
}

/// Runs the reader of `target` on the files in `dir`; `Ok(true)` when it accepted them.
pub fn run_reader(target: &str, dir: &Path) -> Result<bool, String> {
    let accepted = match target {
        "highd" => read_highd(dir, "01").is_ok(),
        "ngsim" => read_ngsim(dir.join("us101_small.txt"), &NgsimOptions::default()).is_ok(),
        "exid" => read_exid(dir, "01", &ExidOptions::default()).is_ok(),
        "commonroad" => read_commonroad(dir.join("scenario.xml")).is_ok(),
        "checkpoint" => {
            // An accepted checkpoint must also run: a zero-sized or inconsistent model that
            // loads but cannot predict is a loader bug.
            match mmntp_nn::load_checkpoint(&dir.join("model.safetensors")) {
                Ok(checkpoint) => {
                    let c = &checkpoint.config;
                    let predictor = mmntp_nn::Predictor::new(&checkpoint, 1);
                    let windows = vec![0.5f32; c.obs_len * c.features];
                    predictor.predict(&windows, &[[0.0, 0.0]]).is_ok()
                }
                Err(_) => false,
            }
        }
        "dataset" | "dataset-checksummed" => mmntp_data::Dataset::load(dir).is_ok(),
        other => return Err(format!("unknown fuzz target `{other}`")),
    };
    Ok(accepted)
}

/// After a mutation, makes the mutant's checksums right again where `target` asks for it, so
/// that the mutation reaches the decoder instead of stopping at the checksum:
/// `dataset-checksummed` rewrites a mutated `.bin` file's header (payload length and
/// checksum) and its entry in `meta.json`'s file list.
pub fn fix_up(target: &str, dir: &Path, victim: &str) -> Result<(), String> {
    if target != "dataset-checksummed" || !victim.ends_with(".bin") {
        return Ok(());
    }
    const HEADER: usize = 28;
    let path = dir.join(victim);
    let mut bytes = std::fs::read(&path).map_err(|e| e.to_string())?;
    if bytes.len() < HEADER {
        return Ok(());
    }
    let payload_len = (bytes.len() - HEADER) as u64;
    let sum = mmntp_data::dataset::checksum(&bytes[HEADER..]);
    bytes[12..20].copy_from_slice(&payload_len.to_le_bytes());
    bytes[20..28].copy_from_slice(&sum.to_le_bytes());
    std::fs::write(&path, &bytes).map_err(|e| e.to_string())?;
    let meta_path = dir.join(mmntp_data::dataset::META_FILE);
    let text = std::fs::read(&meta_path).map_err(|e| e.to_string())?;
    let Ok(mut meta) = serde_json::from_slice::<serde_json::Value>(&text) else {
        return Ok(());
    };
    if let Some(files) = meta.get_mut("files").and_then(|f| f.as_array_mut()) {
        for file in files {
            if file.get("name").and_then(|n| n.as_str()) == Some(victim) {
                file["bytes"] = serde_json::json!(bytes.len());
                file["checksum"] = serde_json::json!(sum);
            }
        }
    }
    let text = serde_json::to_vec_pretty(&meta).map_err(|e| e.to_string())?;
    std::fs::write(&meta_path, text).map_err(|e| e.to_string())
}

/// One random mutation of `bytes`.
pub fn mutate(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    if bytes.is_empty() {
        bytes.extend_from_slice(TOKENS[rng.gen_range(0..TOKENS.len())].as_bytes());
        return;
    }
    let at = rng.gen_range(0..bytes.len());
    match rng.gen_range(0..8) {
        // Flip one bit (binary formats: headers, lengths, checksums).
        0 => bytes[at] ^= 1 << rng.gen_range(0..8),
        // Truncate.
        1 => bytes.truncate(at),
        // Replace a short span with a hostile token.
        2 | 3 => {
            let end = (at + rng.gen_range(0..12)).min(bytes.len());
            let token = TOKENS[rng.gen_range(0..TOKENS.len())].as_bytes();
            bytes.splice(at..end, token.iter().copied());
        }
        // Delete the line holding `at`, or repeat it.
        4 | 5 => {
            let start = bytes[..at]
                .iter()
                .rposition(|&b| b == b'\n')
                .map_or(0, |i| i + 1);
            let end = bytes[at..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(bytes.len(), |i| at + i + 1);
            if rng.gen_bool(0.5) {
                bytes.drain(start..end);
            } else {
                let line = bytes[start..end].to_vec();
                bytes.splice(end..end, line);
            }
        }
        // Overwrite a little-endian u64 (safetensors header length, dataset counts).
        6 => {
            let value: u64 = match rng.gen_range(0..4) {
                0 => 0,
                1 => u64::MAX,
                2 => rng.gen_range(0..1 << 20),
                _ => rng.gen(),
            };
            let at = at.min(bytes.len().saturating_sub(8));
            let end = (at + 8).min(bytes.len());
            bytes[at..end].copy_from_slice(&value.to_le_bytes()[..end - at]);
        }
        // Swap two bytes.
        _ => {
            let other = rng.gen_range(0..bytes.len());
            bytes.swap(at, other);
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into())
}

/// Fuzzes `target` for `budget` or `max_iterations`, whichever ends first, from `seed`.
/// Inputs that panic are copied to `findings/<target>-<n>/`.
pub fn fuzz(
    target: &str,
    budget: Duration,
    max_iterations: u64,
    seed: u64,
    findings: &Path,
) -> Result<FuzzReport, String> {
    let scratch = tempfile::tempdir().map_err(|e| e.to_string())?;
    let seeds = seeds(target, scratch.path())?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let started = Instant::now();
    let mut report = FuzzReport {
        target: target.to_string(),
        iterations: 0,
        seconds: 0.0,
        accepted: 0,
        rejected: 0,
        panics: Vec::new(),
    };
    let work = scratch.path().join("input");
    // Readers' own panics are caught; the default hook would print each one.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    while started.elapsed() < budget && report.iterations < max_iterations {
        let seed = &seeds[rng.gen_range(0..seeds.len())];
        let victim = rng.gen_range(0..seed.files.len());
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work).map_err(|e| e.to_string())?;
        for (i, (name, bytes)) in seed.files.iter().enumerate() {
            let mut bytes = bytes.clone();
            if i == victim {
                for _ in 0..rng.gen_range(1..=3) {
                    mutate(&mut bytes, &mut rng);
                }
            }
            std::fs::write(work.join(name), bytes).map_err(|e| e.to_string())?;
        }
        fix_up(target, &work, &seed.files[victim].0)?;
        report.iterations += 1;
        match catch_unwind(AssertUnwindSafe(|| run_reader(target, &work))) {
            Ok(Ok(true)) => report.accepted += 1,
            Ok(Ok(false)) => report.rejected += 1,
            Ok(Err(e)) => {
                std::panic::set_hook(hook);
                return Err(e);
            }
            Err(payload) => {
                let kept = findings.join(format!("{target}-{}", report.panics.len() + 1));
                let _ = std::fs::create_dir_all(&kept);
                for entry in std::fs::read_dir(&work).into_iter().flatten().flatten() {
                    let _ = std::fs::copy(entry.path(), kept.join(entry.file_name()));
                }
                report.panics.push((panic_message(&*payload), kept));
            }
        }
    }
    std::panic::set_hook(hook);
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}
