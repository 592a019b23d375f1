//! `cargo xtask bench [tensor|data|model] [ARGS]`: run the benchmark binaries, and for the model
//! the PyTorch peer side by side, then print one JSON object per benchmark (the model's last).
//!
//! Every result is also written to `target/bench/<name>.json` so a run can be quoted later.

use crate::{cargo, flat_json, project_root};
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
        "all" => {
            bench_target("mmntp-tensor", "tensor", &[])?;
            bench_target("mmntp-data", "simulate_read", &[])?;
            bench_target("mmntp-data", "prepare", &[])?;
            bench_target("mmntp-data", "end_to_end", &[])?;
            model(&["--preset".into(), "small".into()])?;
            model(&["--preset".into(), "paper".into()])
        }
        other => Err(format!(
            "unknown benchmark `{other}`: expected tensor, data or model"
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
        let tmp = dir.join(format!("{name}.json.tmp"));
        if fs::write(&tmp, format!("{json}\n")).is_ok() {
            let _ = fs::rename(&tmp, dir.join(format!("{name}.json")));
        }
    }
}

/// The model benchmark, then the peer with the same sizes, then one combined object.
fn model(args: &[String]) -> Result<(), String> {
    let mut ours_args: Vec<String> = args.to_vec();
    if !ours_args.iter().any(|a| a == "--json") {
        ours_args.push("--json".into());
    }
    let ours = bench_target("mmntp-nn", "model", &ours_args)?;
    let preset = flat_json::field(&ours, "preset").unwrap_or_else(|| "custom".into());
    let size = |key: &str| flat_json::field(&ours, key);
    let (Some(d), Some(heads), Some(ff)) = (size("d"), size("heads"), size("ff")) else {
        return Err("the model benchmark must report d, heads and ff".into());
    };
    let layers = size("layers").unwrap_or_else(|| "1".into());
    let modes = size("modes").unwrap_or_else(|| "6".into());
    let peer_script = project_root().join("../shared/bench/torch_mmntp.py");
    let combined = match peer(&peer_script, &[&d, &heads, &ff, &layers, &modes]) {
        Ok((one, many)) => {
            let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
                (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
                _ => "null".into(),
            };
            let train = ratio(
                flat_json::number(&ours, "train_samples_per_s"),
                flat_json::number(&one, "train_samples_per_s"),
            );
            let infer_one = ratio(
                flat_json::number(&one, "infer_modes_batched_ms"),
                flat_json::number(&ours, "infer_one_ms"),
            );
            let infer_64 = ratio(
                flat_json::number(&many, "infer_modes_batched_ms"),
                flat_json::number(&ours, "infer_64_ms"),
            );
            format!(
                "{{\"benchmark\": \"model\", \"preset\": \"{preset}\", \"machine\": \"{}\", \
                 \"mmntp\": {ours}, \"peer_infer_1\": {one}, \"peer_infer_64\": {many}, \
                 \"speedup_train\": {train}, \"speedup_infer_1_vs_peer_batched\": {infer_one}, \
                 \"speedup_infer_64_vs_peer_batched\": {infer_64}}}",
                machine()
            )
        }
        Err(why) => {
            eprintln!("xtask: PyTorch peer skipped: {why}");
            format!(
                "{{\"benchmark\": \"model\", \"preset\": \"{preset}\", \"machine\": \"{}\", \
                 \"mmntp\": {ours}, \"peer\": null, \"peer_skipped\": \"{}\"}}",
                machine(),
                why.replace('"', "'")
            )
        }
    };
    save(&format!("model-{preset}"), &combined);
    println!("{combined}");
    Ok(())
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

/// CPU model and core count, for quoting figures with their machine.
fn machine() -> String {
    let cpu = fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores").replace('"', "'")
}
