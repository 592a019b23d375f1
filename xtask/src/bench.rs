//! `cargo xtask bench [tensor|data|plan|model] [ARGS]`: run the benchmark binaries, and for the model
//! the PyTorch peer side by side, then print one JSON object per benchmark (the model's last).
//!
//! Every result is also written to `target/bench/<name>.json` so a run can be quoted later.

use crate::{cargo, flat_json, project_root, write_atomic};
use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};

pub fn run(args: &[String]) -> Result<(), String> {
    let (what, rest) = match args.split_first() {
        Some((w, r)) => (w.as_str(), r),
        None => ("all", &[][..]),
    };
    match what {
        "tensor" => bench_target("mmntp-tensor", "tensor", rest).map(drop),
        "data" => {
            bench_target("mmntp-data", "simulate_read", rest)?;
            bench_target("mmntp-data", "prepare", rest)?;
            bench_target("mmntp-data", "end_to_end", rest).map(drop)
        }
        "model" => model(rest),
        // `--json` is accepted for symmetry with the command: the JSON object is always printed.
        "plan" => {
            let rest: Vec<String> = rest.iter().filter(|a| *a != "--json").cloned().collect();
            bench_target("mmntp-plan", "plan", &rest).map(drop)
        }
        "all" => {
            bench_target("mmntp-tensor", "tensor", &[])?;
            bench_target("mmntp-data", "simulate_read", &[])?;
            bench_target("mmntp-data", "prepare", &[])?;
            bench_target("mmntp-data", "end_to_end", &[])?;
            bench_target("mmntp-plan", "plan", &[])?;
            model(&["--preset".into(), "small".into()])?;
            model(&["--preset".into(), "paper".into()])
        }
        other => Err(format!(
            "unknown benchmark `{other}`: expected tensor, data, plan or model"
        )),
    }
}

/// Runs one `harness = false` bench target and returns the JSON object on its last line.
fn bench_target(package: &str, bench: &str, args: &[String]) -> Result<String, String> {
    let mut cmd = cargo();
    cmd.args(["bench", "--quiet", "-p", package, "--bench", bench, "--"]);
    cmd.args(args);
    let json = capture_json(cmd)?;
    save(bench, &json);
    println!("{json}");
    Ok(json)
}

fn capture_json(mut cmd: Command) -> Result<String, String> {
    eprintln!("xtask: running {cmd:?}");
    let out = cmd
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot start {cmd:?}: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!("{cmd:?} failed with {}\n{stdout}", out.status));
    }
    flat_json::last_object(&stdout)
        .map(str::to_string)
        .ok_or_else(|| format!("{cmd:?} printed no JSON object:\n{stdout}"))
}

fn save(name: &str, json: &str) {
    let dir = project_root().join("target").join("bench");
    if fs::create_dir_all(&dir).is_ok() {
        // A result that cannot be saved is still printed; the run goes on.
        if let Err(e) = write_atomic(&dir.join(format!("{name}.json")), &format!("{json}\n")) {
            eprintln!("xtask: {e}");
        }
        // Where the figure came from, for `cargo xtask docs --record-bench`.
        let command = format!(
            "cargo xtask {}",
            std::env::args().skip(1).collect::<Vec<_>>().join(" ")
        );
        let provenance = crate::provenance::now(&command).to_string();
        let path = dir.join(format!("{name}.provenance.json"));
        if let Err(e) = write_atomic(&path, &format!("{provenance}\n")) {
            eprintln!("xtask: {e}");
        }
    }
}

/// One round of the model benchmark: mmntp's object and the peer's two (or why the peer was
/// skipped).
struct Round {
    ours: String,
    peer: Result<(String, String), String>,
}

impl Round {
    /// `[mmntp, peer, mmntp / peer]` of one figure; ratios are "how many times better", so for
    /// milliseconds the peer's figure is divided by ours.
    fn compare(
        &self,
        ours_key: &str,
        peer_key: &str,
        peer_many: bool,
        higher_is_better: bool,
    ) -> [Option<f64>; 3] {
        let ours = flat_json::number(&self.ours, ours_key);
        let peer = self.peer.as_ref().ok().and_then(|(one, many)| {
            flat_json::number(if peer_many { many } else { one }, peer_key)
        });
        let ratio = match (ours, peer) {
            (Some(a), Some(b)) if a > 0.0 && b > 0.0 => {
                Some(if higher_is_better { a / b } else { b / a })
            }
            _ => None,
        };
        [ours, peer, ratio]
    }
}

/// The three figures the issue asks for: `(mmntp key, peer key, from the 64-target peer run,
/// higher is better, name of the ratio)`.
const FIGURES: [(&str, &str, bool, bool, &str); 3] = [
    (
        "train_samples_per_s",
        "train_samples_per_s",
        false,
        true,
        "speedup_train",
    ),
    (
        "infer_one_ms",
        "infer_modes_batched_ms",
        false,
        false,
        "speedup_infer_1_vs_peer_batched",
    ),
    (
        "infer_64_ms",
        "infer_modes_batched_ms",
        true,
        false,
        "speedup_infer_64_vs_peer_batched",
    ),
];

/// The model benchmark, then the peer with the same sizes, `--rounds R` times one after the
/// other (on a noisy host a ratio from one pair of runs can be off by 2x; the rounds' medians
/// are what to quote), then one combined object: mmntp's figures at the top level (medians
/// over the rounds), the ratios' medians, and every round's figures.
fn model(args: &[String]) -> Result<(), String> {
    let (rounds, args) = take_rounds(args)?;
    let mut ours_args = args;
    if !ours_args.iter().any(|a| a == "--json") {
        ours_args.push("--json".into());
    }
    let peer_script = project_root().join("../shared/bench/torch_mmntp.py");
    let mut results: Vec<Round> = Vec::with_capacity(rounds);
    for round in 0..rounds {
        if rounds > 1 {
            eprintln!("xtask: round {} of {rounds}", round + 1);
        }
        let ours = bench_target("mmntp-nn", "model", &ours_args)?;
        let size = |key: &str| flat_json::field(&ours, key);
        let (Some(d), Some(heads), Some(ff)) = (size("d"), size("heads"), size("ff")) else {
            return Err("the model benchmark must report d, heads and ff".into());
        };
        let layers = size("layers").unwrap_or_else(|| "1".into());
        let modes = size("modes").unwrap_or_else(|| "6".into());
        // A peer that cannot run is skipped in every round, not retried.
        let peer = match results.first().map(|r| &r.peer) {
            Some(Err(why)) => Err(why.clone()),
            _ => peer(&peer_script, &[&d, &heads, &ff, &layers, &modes]),
        };
        if let Err(why) = &peer {
            if round == 0 {
                eprintln!("xtask: PyTorch peer skipped: {why}");
            }
        }
        results.push(Round { ours, peer });
    }
    let combined = combine(&results);
    let preset = flat_json::field(&results[0].ours, "preset").unwrap_or_else(|| "custom".into());
    save(&format!("model-{preset}"), &combined);
    println!("{combined}");
    Ok(())
}

/// `--rounds R` (default 1) taken out of the arguments passed on to the benchmark binary.
fn take_rounds(args: &[String]) -> Result<(usize, Vec<String>), String> {
    let mut rest = Vec::with_capacity(args.len());
    let mut rounds = 1;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--rounds" {
            rounds = it
                .next()
                .and_then(|v| v.parse::<usize>().ok())
                .filter(|&r| r >= 1)
                .ok_or("--rounds takes a whole number of at least 1")?;
        } else {
            rest.push(a.clone());
        }
    }
    Ok((rounds, rest))
}

fn median(mut xs: Vec<f64>) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let m = xs.len() / 2;
    Some(if xs.len() % 2 == 1 {
        xs[m]
    } else {
        (xs[m - 1] + xs[m]) / 2.0
    })
}

fn json_number(x: Option<f64>) -> String {
    x.filter(|v| v.is_finite()).map_or_else(
        || "null".into(),
        |v| format!("{}", (v * 1000.0).round() / 1000.0),
    )
}

/// The combined object of all rounds (see [`model`]).
fn combine(results: &[Round]) -> String {
    let first = &results[0];
    let preset = flat_json::field(&first.ours, "preset").unwrap_or_else(|| "custom".into());
    let mut top = vec![
        "\"benchmark\": \"model\"".to_string(),
        format!("\"preset\": \"{preset}\""),
        format!(
            "\"machine\": \"{}\"",
            crate::provenance::machine().replace('"', "'")
        ),
        format!("\"rounds\": {}", results.len()),
    ];
    // The instruction sets each kernel family ran with (the benchmark reports them).
    for key in ["simd_kernels", "simd_faer_matmul"] {
        let value = flat_json::field(&first.ours, key).unwrap_or_else(|| "unknown".into());
        top.push(format!("\"{key}\": \"{}\"", value.replace('"', "'")));
    }
    let mut per_round: Vec<Vec<String>> = vec![Vec::new(); results.len()];
    for (ours_key, peer_key, many, higher, ratio_key) in FIGURES {
        let compared: Vec<[Option<f64>; 3]> = results
            .iter()
            .map(|r| r.compare(ours_key, peer_key, many, higher))
            .collect();
        let column = |i: usize| median(compared.iter().filter_map(|c| c[i]).collect());
        top.push(format!("\"{ours_key}\": {}", json_number(column(0))));
        top.push(format!("\"{ratio_key}\": {}", json_number(column(2))));
        for (row, c) in per_round.iter_mut().zip(&compared) {
            row.push(format!("\"{ours_key}\": {}", json_number(c[0])));
            row.push(format!("\"peer_{ours_key}\": {}", json_number(c[1])));
            row.push(format!("\"{ratio_key}\": {}", json_number(c[2])));
        }
    }
    top.push(format!("\"mmntp\": {}", first.ours));
    match &first.peer {
        Ok((one, many)) => {
            top.push(format!("\"peer_infer_1\": {one}"));
            top.push(format!("\"peer_infer_64\": {many}"));
        }
        Err(why) => {
            top.push("\"peer\": null".into());
            top.push(format!("\"peer_skipped\": \"{}\"", why.replace('"', "'")));
        }
    }
    let rows: Vec<String> = per_round
        .iter()
        .map(|r| format!("{{{}}}", r.join(", ")))
        .collect();
    top.push(format!("\"per_round\": [{}]", rows.join(", ")));
    format!("{{{}}}", top.join(", "))
}

/// Runs the peer twice (1 and 64 inference targets) with the same model sizes.
fn peer(script: &Path, sizes: &[&String; 5]) -> Result<(String, String), String> {
    if !script.exists() {
        return Err(format!("{} not found", script.display()));
    }
    let has_torch = Command::new("python3")
        .args(["-c", "import torch"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !has_torch {
        return Err("python3 with torch is not installed (pip install torch numpy)".into());
    }
    let [d, heads, ff, layers, modes] = sizes;
    let run_peer = |infer_batch: &str, train_steps: &str| {
        let mut cmd = Command::new("python3");
        cmd.arg(script).args([
            "--threads",
            "2",
            "--d",
            d,
            "--heads",
            heads,
            "--ff",
            ff,
            "--layers",
            layers,
            "--modes",
            modes,
            "--infer-batch",
            infer_batch,
            "--train-steps",
            train_steps,
        ]);
        capture_json(cmd)
    };
    Ok((run_peer("1", "10")?, run_peer("64", "3")?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(train: f64, one_ms: f64, peer_train: f64, peer_one_ms: f64) -> Round {
        Round {
            ours: format!(
                "{{\"preset\": \"paper\", \"simd_kernels\": \"v4 (avx512)\", \
                 \"train_samples_per_s\": {train}, \
                 \"infer_one_ms\": {one_ms}, \"infer_64_ms\": 300}}"
            ),
            peer: Ok((
                format!(
                    "{{\"train_samples_per_s\": {peer_train}, \
                     \"infer_modes_batched_ms\": {peer_one_ms}}}"
                ),
                "{\"infer_modes_batched_ms\": 9000}".into(),
            )),
        }
    }

    #[test]
    fn rounds_are_taken_out_of_the_benchmark_arguments() {
        let args: Vec<String> = ["--preset", "paper", "--rounds", "3", "--json"]
            .map(String::from)
            .into();
        let (rounds, rest) = take_rounds(&args).unwrap();
        assert_eq!(rounds, 3);
        assert_eq!(rest, ["--preset", "paper", "--json"]);
        assert!(take_rounds(&["--rounds".into(), "0".into()]).is_err());
        assert!(take_rounds(&["--rounds".into()]).is_err());
    }

    #[test]
    fn the_combined_object_reports_medians_of_the_rounds() {
        // Ratios per round: 150/100 = 1.5, 100/100 = 1.0, 240/120 = 2.0 -> median 1.5; our
        // training figures 150, 100, 240 -> median 150. One target: 200/5 = 40, 200/8 = 25,
        // 300/6 = 50 -> median 40; ours 5, 8, 6 -> median 6.
        let rounds = [
            round(150.0, 5.0, 100.0, 200.0),
            round(100.0, 8.0, 100.0, 200.0),
            round(240.0, 6.0, 120.0, 300.0),
        ];
        let json = combine(&rounds);
        assert_eq!(flat_json::number(&json, "rounds"), Some(3.0));
        assert_eq!(
            flat_json::field(&json, "simd_kernels").as_deref(),
            Some("v4 (avx512)")
        );
        assert_eq!(flat_json::number(&json, "train_samples_per_s"), Some(150.0));
        assert_eq!(flat_json::number(&json, "speedup_train"), Some(1.5));
        assert_eq!(flat_json::number(&json, "infer_one_ms"), Some(6.0));
        assert_eq!(
            flat_json::number(&json, "speedup_infer_1_vs_peer_batched"),
            Some(40.0)
        );
        // 9000 / 300 in every round.
        assert_eq!(
            flat_json::number(&json, "speedup_infer_64_vs_peer_batched"),
            Some(30.0)
        );
        assert_eq!(json.matches("\"peer_train_samples_per_s\"").count(), 3);
    }

    #[test]
    fn a_missing_peer_leaves_the_ratios_null() {
        let mut r = round(150.0, 5.0, 100.0, 200.0);
        r.peer = Err("python3 with torch is not installed".into());
        let json = combine(&[r]);
        assert_eq!(flat_json::number(&json, "train_samples_per_s"), Some(150.0));
        assert_eq!(
            flat_json::field(&json, "speedup_train").as_deref(),
            Some("null")
        );
        assert!(json.contains("\"peer_skipped\""));
    }

    #[test]
    fn median_of_even_and_odd_counts() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
    }
}
