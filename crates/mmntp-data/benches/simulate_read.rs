//! Synthetic highway at highD's size, then the highD writer and reader on its output.
//!
//! `cargo bench -p mmntp-data --bench simulate_read` (wired to `cargo xtask bench data`).
//! Prints progress lines, then one JSON object as the last line. Set `MMNTP_BENCH_MINUTES`
//! for a shorter run.

use std::time::Instant;

/// This process's user + system CPU time so far (Linux `/proc`), seconds. Wall time on a
/// shared machine mostly measures the other processes; CPU time does not.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

use mmntp_data::synthetic::{lane_changes_per_direction, overlapping_boxes};
use mmntp_data::{read_highd, simulate, write_highd, SimulationConfig};

fn main() {
    let mut config = SimulationConfig::default();
    if let Some(minutes) = std::env::var("MMNTP_BENCH_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
    {
        config.minutes = minutes;
    }
    let cpu = || cpu_seconds().unwrap_or(f64::NAN);
    let (started, cpu0) = (Instant::now(), cpu());
    let synthetic = simulate(&config, "01").expect("default config is valid");
    let simulate_s = started.elapsed().as_secs_f64();
    let simulate_cpu_s = cpu() - cpu0;
    let recording = &synthetic.recording;
    let rows = recording.rows();
    println!(
        "simulated {} vehicles, {rows} rows in {simulate_s:.2} s",
        recording.tracks.len()
    );

    let dir = tempfile::tempdir().expect("temp dir");
    let (started, cpu0) = (Instant::now(), cpu());
    let paths = write_highd(dir.path(), recording, &synthetic.meta).expect("write");
    let write_s = started.elapsed().as_secs_f64();
    let write_cpu_s = cpu() - cpu0;
    let bytes = std::fs::metadata(&paths.tracks)
        .map(|m| m.len())
        .unwrap_or(0);

    // Best of three: the first read also pays for the page cache.
    let mut read_s = f64::INFINITY;
    let mut read_cpu_s = f64::INFINITY;
    let mut read_back = None;
    for _ in 0..3 {
        let (started, cpu0) = (Instant::now(), cpu());
        let rec = read_highd(dir.path(), "01").expect("read");
        read_s = read_s.min(started.elapsed().as_secs_f64());
        read_cpu_s = read_cpu_s.min(cpu() - cpu0);
        read_back = Some(rec);
    }
    let read_back = read_back.expect("read at least once");
    assert_eq!(read_back.rows(), rows, "every written row is read back");

    let lane_changes = lane_changes_per_direction(recording);
    let collisions = overlapping_boxes(recording).len();
    let stats = synthetic.stats;
    let json = serde_json::json!({
        "bench": "data/simulate_read",
        "minutes": config.minutes,
        "lanes_per_direction": config.lanes_per_direction,
        "flow_per_direction_veh_h": config.flow_per_direction,
        "vehicles": recording.tracks.len(),
        "rows": rows,
        "load_average_1min": load_average(),
        "simulate_s": simulate_s,
        "simulate_cpu_s": simulate_cpu_s,
        "write_s": write_s,
        "write_cpu_s": write_cpu_s,
        "write_rows_per_s": rows as f64 / write_s,
        "tracks_csv_bytes": bytes,
        "read_s": read_s,
        "read_cpu_s": read_cpu_s,
        "read_rows_per_s": rows as f64 / read_s,
        "read_rows_per_cpu_s": rows as f64 / read_cpu_s,
        "lane_changes_upper": lane_changes[0],
        "lane_changes_lower": lane_changes[1],
        "lane_changes_read_back": lane_changes_per_direction(&read_back),
        "collisions": collisions,
        "emergency_stops": stats.emergency_stops,
        "arrivals_dropped": stats.arrivals_dropped,
    });
    println!("{json}");
}
