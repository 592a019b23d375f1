//! `cargo xtask docs`: `docs/RESULTS.md` and `docs/BENCHMARKS.md` generated from recorded
//! results, never pasted by hand.
//!
//! The sources live in the repository under `docs/sources/` so the generated pages can be
//! checked against them (a test below does, on every `cargo test`):
//! - `docs/sources/results/<set>/tables.md` and `provenance.json`: a main-job run, recorded by
//!   `cargo xtask docs --record-run DIR` (DIR = a `train-and-evaluate` output folder);
//! - `docs/sources/bench/<name>.json` (`{"provenance": .., "result": ..}`): benchmark results,
//!   recorded by `cargo xtask docs --record-bench` from `target/bench/` (`cargo xtask bench`
//!   writes each result and its provenance there).
//!
//! Rendering is a pure function of those files, so the same sources give the same bytes.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::{project_root, write_atomic};

pub const HELP: &str = "\
usage: cargo xtask docs [--record-run DIR] [--record-bench] [--check]

Writes docs/RESULTS.md and docs/BENCHMARKS.md from the recorded sources in docs/sources/.
  --record-run DIR  first copy a `cargo xtask train-and-evaluate` output folder's tables.md and
                    provenance.json into docs/sources/results/<name of DIR>/
  --record-bench    first copy target/bench/*.json (with their provenance) into docs/sources/bench/
  --check           write nothing; fail if the generated pages differ from the files";

pub fn run(args: &[String]) -> Result<(), String> {
    let mut check = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--record-run" => {
                let dir = it.next().ok_or("--record-run needs a folder")?;
                record_run(Path::new(dir))?;
            }
            "--record-bench" => record_bench()?,
            "--check" => check = true,
            "-h" | "--help" => {
                println!("{HELP}");
                return Ok(());
            }
            other => return Err(format!("unknown option `{other}`\n\n{HELP}")),
        }
    }
    let root = project_root();
    let pages = render_all(&root.join("docs").join("sources"))?;
    for (name, text) in pages {
        let path = root.join("docs").join(name);
        if check {
            let current = fs::read_to_string(&path).unwrap_or_default();
            if current != text {
                return Err(format!(
                    "{} is not what `cargo xtask docs` generates from docs/sources/",
                    path.display()
                ));
            }
        } else {
            write_atomic(&path, &text)?;
            eprintln!("xtask: wrote {}", path.display());
        }
    }
    Ok(())
}

fn record_run(dir: &Path) -> Result<(), String> {
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| format!("{} has no folder name", dir.display()))?;
    let dest = project_root()
        .join("docs")
        .join("sources")
        .join("results")
        .join(name);
    fs::create_dir_all(&dest).map_err(|e| format!("cannot create {}: {e}", dest.display()))?;
    for file in ["tables.md", "provenance.json"] {
        let from = dir.join(file);
        let text = fs::read_to_string(&from)
            .map_err(|e| format!("cannot read {}: {e}", from.display()))?;
        write_atomic(&dest.join(file), &text)?;
    }
    Ok(())
}

fn record_bench() -> Result<(), String> {
    let from = project_root().join("target").join("bench");
    let dest = project_root().join("docs").join("sources").join("bench");
    fs::create_dir_all(&dest).map_err(|e| format!("cannot create {}: {e}", dest.display()))?;
    for path in json_files(&from)? {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.ends_with(".provenance.json") {
            continue;
        }
        let read = |p: &Path| -> Result<Value, String> {
            let text =
                fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            serde_json::from_str(&text).map_err(|e| format!("{}: not JSON: {e}", p.display()))
        };
        let result = read(&path)?;
        let provenance = read(&path.with_extension("provenance.json"))?;
        let wrapped = serde_json::json!({ "provenance": provenance, "result": result });
        let text = serde_json::to_string_pretty(&wrapped).map_err(|e| e.to_string())? + "\n";
        write_atomic(&dest.join(name), &text)?;
    }
    Ok(())
}

/// The `.json` files of a folder, sorted by name (none if it does not exist).
fn json_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    Ok(files)
}

/// Both generated pages from the sources folder, as `(file name, text)`.
pub fn render_all(sources: &Path) -> Result<Vec<(&'static str, String)>, String> {
    Ok(vec![
        ("RESULTS.md", render_results(&sources.join("results"))?),
        ("BENCHMARKS.md", render_benchmarks(&sources.join("bench"))?),
    ])
}

const GENERATED: &str =
    "<!-- Generated by `cargo xtask docs` from docs/sources/: edit those, not this file. -->\n";

fn provenance_lines(p: &Value) -> String {
    let field = |k: &str| match p.get(k) {
        Some(Value::String(s)) => s.clone(),
        Some(Value::Null) | None => "unknown".into(),
        Some(v) => v.to_string(),
    };
    format!(
        "- command: `{}`\n- commit: {}\n- date: {}\n- machine: {}\n- load average when it started: {}\n",
        field("command"),
        field("commit"),
        field("date_utc"),
        field("machine"),
        field("load_average"),
    )
}

fn render_results(dir: &Path) -> Result<String, String> {
    let mut out = String::from(GENERATED);
    out.push_str("# Results\n\nEach set below is one recorded run of `cargo xtask train-and-evaluate`; the tables are its\n`tables.md`, unchanged.\n");
    let Ok(entries) = fs::read_dir(dir) else {
        out.push_str("\nNo run has been recorded yet.\n");
        return Ok(out);
    };
    let mut sets: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    sets.sort();
    for set in sets {
        let name = set.file_name().and_then(|n| n.to_str()).unwrap_or("run");
        let read = |f: &str| {
            fs::read_to_string(set.join(f))
                .map_err(|e| format!("cannot read {}: {e}", set.join(f).display()))
        };
        let provenance: Value = serde_json::from_str(&read("provenance.json")?)
            .map_err(|e| format!("{}: not JSON: {e}", set.join("provenance.json").display()))?;
        out.push_str(&format!(
            "\n## {name}\n\n{}\n",
            provenance_lines(&provenance)
        ));
        if let Some(Value::Number(m)) = provenance.get("wall_minutes") {
            out.push_str(&format!("Wall time of the whole run: {m} min.\n\n"));
        }
        out.push_str(&demote_headings(&read("tables.md")?));
        if !out.ends_with('\n') {
            out.push('\n');
        }
    }
    Ok(out)
}

/// Markdown headings of an embedded file one level down, so they sit under the set's heading.
fn demote_headings(text: &str) -> String {
    text.lines()
        .map(|l| {
            if l.starts_with('#') {
                format!("##{l}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn render_benchmarks(dir: &Path) -> Result<String, String> {
    let mut out = String::from(GENERATED);
    out.push_str("# Benchmarks\n\nEach section is one recorded `cargo xtask bench` result (JSON in docs/sources/bench/).\nSpeed-ups compare mmntp with the PyTorch peer (`../shared/bench/torch_mmntp.py`) measured in the\nsame run; they are \"times better\" (mmntp over the peer for samples/s, the peer over mmntp for ms).\n");
    let files = json_files(dir)?;
    if files.is_empty() {
        out.push_str("\nNo benchmark has been recorded yet.\n");
    }
    for path in files {
        let text = fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not JSON: {e}", path.display()))?;
        let name = path.file_stem().and_then(|n| n.to_str()).unwrap_or("bench");
        out.push_str(&format!("\n## {name}\n\n"));
        out.push_str(&provenance_lines(
            v.get("provenance").unwrap_or(&Value::Null),
        ));
        out.push('\n');
        let result = v.get("result").unwrap_or(&Value::Null);
        out.push_str(&scalar_table(result));
        // Every list of objects (`per_round` of the model benchmark, the plan benchmark's
        // `cases` and `clarabel_cases`) as its own table.
        if let Value::Object(map) = result {
            for (key, val) in map {
                if let Value::Array(rows) = val {
                    if !rows.is_empty() && rows.iter().all(Value::is_object) {
                        let title = if key == "per_round" { "Per round" } else { key };
                        out.push_str(&format!("\n{title}:\n\n"));
                        out.push_str(&rows_table(rows));
                    }
                }
            }
        }
    }
    Ok(out)
}

fn cell(v: &Value) -> String {
    match v {
        Value::String(s) => s.replace('|', "\\|"),
        Value::Null => "-".into(),
        Value::Number(n) => match n.as_f64() {
            Some(x) if x.fract() != 0.0 => format_sig(x),
            _ => n.to_string(),
        },
        other => other.to_string(),
    }
}

/// A float with four significant digits (benchmark figures carry no more).
fn format_sig(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return x.to_string();
    }
    let digits = (3 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.digits$}")
}

/// The scalar fields of an object, nested objects' scalars as `outer.inner`, as a two-column table.
fn scalar_table(v: &Value) -> String {
    let mut rows = Vec::new();
    collect_scalars("", v, &mut rows);
    let mut out = String::from("| figure | value |\n|---|---|\n");
    for (k, val) in rows {
        out.push_str(&format!("| {k} | {val} |\n"));
    }
    out
}

fn collect_scalars(prefix: &str, v: &Value, rows: &mut Vec<(String, String)>) {
    if let Value::Object(map) = v {
        for (k, val) in map {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match val {
                Value::Object(_) => collect_scalars(&key, val, rows),
                Value::Array(_) => {}
                scalar => rows.push((key, cell(scalar))),
            }
        }
    }
}

/// A list of flat objects as a table whose columns are their keys in first-seen order.
fn rows_table(rows: &[Value]) -> String {
    let mut keys: Vec<String> = Vec::new();
    for r in rows {
        if let Value::Object(m) = r {
            for k in m.keys() {
                if !keys.contains(k) {
                    keys.push(k.clone());
                }
            }
        }
    }
    let mut out = format!("| {} |\n|{}\n", keys.join(" | "), "---|".repeat(keys.len()));
    for r in rows {
        let cells: Vec<String> = keys
            .iter()
            .map(|k| r.get(k).map(cell).unwrap_or_else(|| "-".into()))
            .collect();
        out.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed pages are what the committed sources generate (a tidy check, as
    /// rust-analyzer runs its own from `cargo test`).
    #[test]
    fn generated_docs_match_their_sources() {
        let root = project_root();
        for (name, text) in render_all(&root.join("docs").join("sources")).unwrap() {
            let path = root.join("docs").join(name);
            let current = fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e}; run `cargo xtask docs`", path.display()));
            assert!(
                current == text,
                "{} differs from its sources: run `cargo xtask docs`",
                path.display()
            );
        }
    }

    #[test]
    fn rendering_is_a_function_of_the_sources() {
        let dir = tempfile_dir();
        let bench = dir.join("bench");
        let set = dir.join("results").join("run-a");
        fs::create_dir_all(&bench).unwrap();
        fs::create_dir_all(&set).unwrap();
        fs::write(
            bench.join("model-small.json"),
            r#"{"provenance": {"command": "cargo xtask bench model", "commit": "abc1234", "date_utc": "2026-12-16 18:00 UTC", "machine": "m", "load_average": 0.5},
               "result": {"train_samples_per_s": 1234.5678, "mmntp": {"d": 64}, "per_round": [{"a": 1.5}, {"a": 2.25, "b": null}]}}"#,
        )
        .unwrap();
        fs::write(
            set.join("provenance.json"),
            r#"{"command": "cargo xtask train-and-evaluate", "commit": "abc1234", "date_utc": "d", "machine": "m", "load_average": null, "wall_minutes": 9.5}"#,
        )
        .unwrap();
        fs::write(set.join("tables.md"), "# Table I\n\n| a |\n|---|\n| 1 |\n").unwrap();
        let first = render_all(&dir).unwrap();
        assert_eq!(first, render_all(&dir).unwrap());
        let bench_page = &first[1].1;
        assert!(
            bench_page.contains("| train_samples_per_s | 1235 |"),
            "{bench_page}"
        );
        assert!(bench_page.contains("| mmntp.d | 64 |"), "{bench_page}");
        assert!(
            bench_page.contains("| a | b |\n|---|---|\n| 1.500 | - |\n| 2.250 | - |"),
            "{bench_page}"
        );
        assert!(bench_page.contains("- commit: abc1234"));
        let results_page = &first[0].1;
        assert!(results_page.contains("## run-a"));
        assert!(results_page.contains("### Table I"), "{results_page}");
        assert!(results_page.contains("Wall time of the whole run: 9.5 min."));
        fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir() -> PathBuf {
        let dir = std::env::temp_dir().join(format!("xtask-docs-test-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }
}
