//! End-to-end preparation speed: a highD-sized generated recording (about 1,000 vehicles over
//! 20 minutes at 25 Hz) through `prepare` (windows, split, balance, statistics) and
//! `Dataset::save`. The last line printed is one JSON object (`cargo xtask bench data`).

#[path = "../tests/data/pipeline_fixture/mod.rs"]
mod pipeline_fixture;

use std::time::Instant;

use mmntp_data::{prepare, PrepareConfig};

fn main() {
    let vehicles: usize = std::env::var("MMNTP_BENCH_VEHICLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let repeats: usize = std::env::var("MMNTP_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let started = Instant::now();
    let recording = pipeline_fixture::highway("bench", 42, vehicles, 20.0 * 60.0, 25.0);
    let generated = started.elapsed().as_secs_f64();
    let rows = recording.rows();
    let recordings = vec![recording];
    let config = PrepareConfig::default();

    // Best of a few runs: the machine is shared with other builds.
    let mut best = f64::INFINITY;
    let mut dataset = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let d = prepare(&recordings, &config).expect("prepare");
        best = best.min(t.elapsed().as_secs_f64());
        dataset = Some(d);
    }
    let dataset = dataset.expect("at least one run");
    let t = Instant::now();
    let encoded: usize = mmntp_data::Split::ALL
        .iter()
        .map(|&s| {
            mmntp_data::dataset::encode_split(&dataset, s)
                .expect("encode")
                .len()
        })
        .sum::<usize>()
        + mmntp_data::dataset::encode_surroundings(&dataset)
            .expect("encode")
            .len();
    let encode = t.elapsed().as_secs_f64();
    let dir = tempfile::tempdir().expect("temp dir");
    let t = Instant::now();
    dataset.save(dir.path()).expect("save");
    let save = t.elapsed().as_secs_f64();
    let bytes: u64 = std::fs::read_dir(dir.path())
        .expect("read dir")
        .map(|e| e.expect("entry").metadata().expect("metadata").len())
        .sum();
    let windows = dataset.train.len() + dataset.val.len() + dataset.test.len();
    let threads = rayon::current_num_threads();
    println!(
        "generated {rows} rows ({vehicles} vehicles) in {generated:.2} s; prepare best of \
         {repeats}: {best:.3} s; save {save:.3} s ({:.1} MB; encoding {encoded} bytes alone \
         {encode:.3} s); windows train/val/test = {}/{}/{}; threads {threads}",
        bytes as f64 / 1e6,
        dataset.train.len(),
        dataset.val.len(),
        dataset.test.len(),
    );
    println!(
        "{{\"bench\":\"data_prepare\",\"rows\":{rows},\"vehicles\":{vehicles},\"threads\":{threads},\
         \"prepare_s\":{best:.4},\"rows_per_s\":{:.0},\"prepare_and_save_rows_per_s\":{:.0},\
         \"save_s\":{save:.4},\"dataset_bytes\":{bytes},\"windows\":{windows}}}",
        rows as f64 / best,
        rows as f64 / (best + save),
    );
}
