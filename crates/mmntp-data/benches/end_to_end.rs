//! End to end, as a user runs it: the highD CSV files of a highD-sized synthetic recording
//! (about 1,000 vehicles, 20 minutes at 25 Hz, written once before timing) read from disk,
//! prepared (decimation, features, labels, windows, split, balance, statistics) and saved as
//! a dataset directory; then the directory loaded back.
//!
//! `cargo bench -p mmntp-data --bench end_to_end` (wired to `cargo xtask bench data`). The
//! last line printed is one JSON object. `MMNTP_BENCH_MINUTES` shortens the recording,
//! `MMNTP_BENCH_REPEATS` (default 3) sets how many runs the best is taken of.

use std::time::Instant;

use mmntp_data::{prepare, read_highd, simulate, write_highd, Dataset, PrepareConfig};

/// This process's user + system CPU time so far (Linux `/proc`), seconds.
fn cpu_seconds() -> f64 {
    let parse = || -> Option<f64> {
        let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
        let rest = stat.rsplit_once(')')?.1;
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ticks: f64 =
            fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
        Some(ticks / 100.0)
    };
    parse().unwrap_or(f64::NAN)
}

fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Wall and CPU seconds of one phase.
#[derive(Clone, Copy)]
struct Phase {
    wall: f64,
    cpu: f64,
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, Phase) {
    let (started, cpu0) = (Instant::now(), cpu_seconds());
    let out = f();
    let phase = Phase {
        wall: started.elapsed().as_secs_f64(),
        cpu: cpu_seconds() - cpu0,
    };
    (out, phase)
}

fn main() {
    let mut config = mmntp_data::SimulationConfig::default();
    config.minutes = env_or("MMNTP_BENCH_MINUTES", config.minutes);
    let repeats: usize = env_or("MMNTP_BENCH_REPEATS", 3usize).max(1);
    let synthetic = simulate(&config, "01").expect("default config is valid");
    let input = tempfile::tempdir().expect("temp dir");
    write_highd(input.path(), &synthetic.recording, &synthetic.meta).expect("write highD");
    let rows = synthetic.recording.rows();
    let vehicles = synthetic.recording.tracks.len();
    drop(synthetic);
    let load_before = load_average();

    let output = tempfile::tempdir().expect("temp dir");
    let prepare_config = PrepareConfig::default();
    // Best run by total wall time; its phases are reported together.
    let mut best: Option<[Phase; 3]> = None;
    let mut saved = output.path().to_path_buf();
    for k in 0..repeats {
        let dir = output.path().join(format!("run{k}"));
        let (recording, read) = timed(|| read_highd(input.path(), "01").expect("read"));
        let (dataset, prep) = timed(|| prepare(&[recording], &prepare_config).expect("prepare"));
        let ((), save) = timed(|| dataset.save(&dir).expect("save"));
        let total = read.wall + prep.wall + save.wall;
        if best.is_none_or(|b: [Phase; 3]| total < b.iter().map(|p| p.wall).sum()) {
            best = Some([read, prep, save]);
            saved = dir;
        }
    }
    let [read, prep, save] = best.expect("at least one run");
    let (dataset, load) = timed(|| Dataset::load(&saved).expect("load"));
    let bytes: u64 = std::fs::read_dir(&saved)
        .expect("read dir")
        .map(|e| e.expect("entry").metadata().expect("metadata").len())
        .sum();
    let windows = dataset.train.len() + dataset.val.len() + dataset.test.len();
    let total = read.wall + prep.wall + save.wall;
    let total_cpu = read.cpu + prep.cpu + save.cpu;
    println!(
        "{rows} rows, {vehicles} vehicles, {windows} windows: read {:.3} s, prepare {:.3} s, \
         save {:.3} s ({:.1} MB), load {:.3} s; best of {repeats}",
        read.wall,
        prep.wall,
        save.wall,
        bytes as f64 / 1e6,
        load.wall
    );
    let json = serde_json::json!({
        "bench": "data/end_to_end",
        "rows": rows,
        "vehicles": vehicles,
        "minutes": config.minutes,
        "threads": rayon::current_num_threads(),
        "repeats": repeats,
        "load_average_1min_before": load_before,
        "load_average_1min_after": load_average(),
        "read_s": read.wall,
        "read_cpu_s": read.cpu,
        "prepare_s": prep.wall,
        "prepare_cpu_s": prep.cpu,
        "save_s": save.wall,
        "save_cpu_s": save.cpu,
        "end_to_end_s": total,
        "end_to_end_cpu_s": total_cpu,
        "end_to_end_rows_per_s": rows as f64 / total,
        "end_to_end_rows_per_cpu_s": rows as f64 / total_cpu,
        "sixty_recordings_s": 60.0 * total,
        "load_s": load.wall,
        "dataset_bytes": bytes,
        "windows": windows,
        "bytes_per_window": bytes as f64 / windows.max(1) as f64,
    });
    println!("{json}");
}
