//! `cargo xtask train-and-evaluate`: the paper's experiment end to end through the `mmntp` CLI.
//!
//! simulate (or read real data) -> prepare -> train N = 1 (the plain encoder-decoder), 3, 6
//! and the MTP variant ->
//! evaluate all with the constant-velocity and linear baselines -> tables, curves and scene
//! plots in one folder. Each step is a plain `mmntp` command, printed before it runs, so a
//! user can repeat any of them by hand.

use crate::{cargo, copy_atomic, project_root, run, write_atomic};
use mmntp_vocab::run_dir::{BEST_CHECKPOINT, LINEAR, TRAINING_PLOT};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

struct Options {
    out: PathBuf,
    data: Option<(String, String)>,
    dataset: Option<String>,
    preset: String,
    minutes: Option<String>,
    epochs: Option<String>,
    seed: String,
    force: bool,
    /// Extra evaluation sets (`--eval FORMAT:PATH`), in the order given.
    evals: Vec<(String, String)>,
    /// Closed-loop planning episodes per predictor (`--plan-episodes`; 0 = no planning table).
    plan_episodes: String,
}

fn parse(args: &[String]) -> Result<Options, String> {
    let mut o = Options {
        out: project_root().join("out").join("train-and-evaluate"),
        data: None,
        dataset: None,
        preset: "small".into(),
        minutes: None,
        epochs: None,
        seed: "1".into(),
        force: false,
        evals: Vec::new(),
        plan_episodes: "100".into(),
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| format!("`{a}` needs a value"))
        };
        match a.as_str() {
            "--out" => o.out = PathBuf::from(value()?),
            "--data" => {
                let v = value()?;
                let (format, path) = v
                    .split_once(':')
                    .ok_or_else(|| format!("--data takes FORMAT:PATH, got `{v}`"))?;
                o.data = Some((format.to_string(), path.to_string()));
            }
            "--eval" => {
                let v = value()?;
                let (format, path) = v
                    .split_once(':')
                    .ok_or_else(|| format!("--eval takes FORMAT:PATH, got `{v}`"))?;
                o.evals.push((format.to_string(), path.to_string()));
            }
            "--dataset" => o.dataset = Some(value()?),
            "--minutes" => o.minutes = Some(value()?),
            "--preset" => o.preset = value()?,
            "--epochs" => o.epochs = Some(value()?),
            "--seed" => o.seed = value()?,
            "--plan-episodes" => o.plan_episodes = value()?,
            "--force" => o.force = true,
            "-h" | "--help" => {
                println!("{HELP}");
                std::process::exit(0);
            }
            other => return Err(format!("unknown option `{other}`\n\n{HELP}")),
        }
    }
    Ok(o)
}

const HELP: &str = "\
usage: cargo xtask train-and-evaluate [--out DIR] [--data FORMAT:PATH | --dataset DIR]
                                      [--preset small|paper|paper-exid] [--epochs E] [--minutes M]
                                      [--seed S]
                                      [--eval FORMAT:PATH]... [--plan-episodes N] [--force]

--force replaces the recordings and runs of an earlier run in the same --out (without it,
`mmntp simulate` and `mmntp train` refuse to overwrite finished work).

With no argument: simulate the embedded synthetic highway, prepare it, train the `small`
preset as ED-N1, MMnTP-N3, MMnTP-N6 and MMnTP-MTP-N3, evaluate them beside the constant-velocity
baseline (CV, from the recorded velocity) and the linear baseline (Linear, a ridge regression
fitted on the training split by `mmntp train`, linear.json) and write tables, curves and scene
plots to out/train-and-evaluate/, all of them on one page in report.html (`mmntp report`).
--data highd:DIR (or ngsim:, commonroad:, exid:) runs the same protocol on real recordings;
--dataset DIR skips simulate and prepare and uses a prepared dataset directory.
--eval FORMAT:PATH (repeatable; PATH a file or a directory, for commonroad a directory of XML
files) also scores the trained models and CV on every window of those recordings (`mmntp
evaluate --format FORMAT PATH`, no split): their tables are appended to tables.txt and
tables.md under `set FORMAT:NAME` (NAME = PATH's last component), their results.json rows
get `\"set\": \"FORMAT:NAME\"` (the main test split's rows have no `set`), and each set's own
files are in eval-sets/FORMAT-NAME/.
Planning (issue 15, paper section V): `mmntp plan-eval` runs the planners cv, ml, robust and
contingency closed loop on --plan-episodes N (default 100) synthetic lane-change and on-ramp
merge episodes, once with MMnTP-N3 and once with MMnTP-MTP-N3 as the predictor (the same number
of modes, trained with and without MMP), and appends both tables to tables.txt and tables.md
(their rows to results.json; each run's own files are in planning/MODEL/). 0 skips them.
The models, as every table names them: ED-N1 is the paper's single-modal variant (section
IV-F, \"N = 1 ... transformer encoder decoder only\"): `--modes 1 --loss mtp`, the LK head at
every step and no manoeuvre conditioning. MMnTP-N3 and MMnTP-N6 are MMnTP with N modes;
MMnTP-MTP-N3 is the MTP ablation (Table IV) with 3 modes.

Each model trains for at most --minutes M wall-clock minutes (default 2 with the small
preset, no limit with the paper presets) and --epochs E (default 50 with the small preset,
the preset's otherwise), so the default run takes about 10 minutes on 2 cores.

--preset paper (paper-exid: the same with 2 layers, the paper's exiD model) trains with the
paper's model and the whole protocol of `mmntp train --preset paper`: 300 epochs, batch 32,
Adam 1e-3 after a 75,000-batch warm-up, then the continuous lr sqrt(75000 / step) (a
documented deviation; the reference's drop to 1e-3 / sqrt(step + 1) is `lr_decay =
\"reference\"`), patience 300, no validation in the first 151 epochs, and the paper's losses.
That is days of CPU time; a --minutes cap stops each model early (it is then validated once
at its end), so the protocol is the paper's only where the cap does not bite.

Short-run protocol of the small preset (written to short-run.toml and passed to every
`mmntp train`; it departs from the paper where listed, and keeps the paper's losses: the
change-time loss ||V - V^||_2, the trajectory NLL summed over the steps, the MTP winner by
the final position in metres; the paper's protocol is for long runs, these settings for a few
thousand CPU steps):
  traj_nll position  every decoder input is the anchor (below) and each step's
                   Gaussian is over the position, trained with the NLL of the positions
                   (a deviation; the paper's teacher-forced per-step displacement NLL made
                   sigmas of the next displacement given the true previous one, then summed
                   them as if independent while autoregressive errors accumulate: meanNLL
                   at 5 s 31-1786 nats, no truth inside the 1-sigma ellipse on real scenes).
  cv_residual      each mean displacement is the decoder input plus the head's output.
  anchor velocity  the decoder input is the recorded velocity times 0.2 s where the format
                   records one (the last observed displacement carries the position jitter:
                   as a constant velocity it scores 0.65 m < 1 s on the synthetic test split,
                   the recorded velocity 0.31 m).
  distances proximity  the longitudinal gaps as 10 / (10 + d) before normalisation.
  prior linear     the network predicts the residual of the run's linear baseline (the ridge
                   regression `Linear` of the tables, fitted before training and stored in the
                   checkpoints): the transformers under-fit the closed-form ridge in
                   1500 steps (at f5096c2 without it: 3.41-3.86 m against the ridge's 3.10 m
                   on the real US-101 scenes).
  dropout 0        the runs under-fit, they do not over-fit (0.1 gave 3.05 m against 2.65 m
                   validation minRMSE-1 at 5 s after 1500 steps).
  1500 steps       cosine decay from 1e-3 (after a 30-step warm-up) to 1e-5 at step 1500,
                   so every run ends at a small rate: the inverse-sqrt schedule left a high
                   late rate and validation jumped between 1.2 and 2.1 m from one epoch to
                   the next; patience 50 (the step budget ends the run; --minutes is a cap).
  1000 val windows validation on a fixed, evenly spaced subset, the same windows every time.
The simulated default is prepared with `mmntp prepare --no-balance`: the synthetic highway
changes lanes so often that the lane-change windows alone hold as many LK steps as LC steps,
so the SPEC's balancing (item 1.2.10) would keep no pure lane-keep window and the model would
predict a lane change for nearly every vehicle of the (unbalanced) test split. Real data
(--data) keeps the SPEC's balancing. The simulated default is split by shuffled tracks
(`--split tracks`); real data gets `prepare`'s default, the paper's CS-LSTM split (by vehicle
id per recording) for highD and NGSIM. Table III is computed on the validation split.";

/// Settings for the short CPU runs; the reasons are in [`HELP`] and in the file itself, which
/// sits beside the results.
const SHORT_RUN_CONFIG: &str = "\
# `cargo xtask train-and-evaluate`'s protocol for short CPU runs (1500 optimiser steps per
# model; the SPEC's defaults are for the paper's long GPU runs). See the xtask's --help.

[model]
# Deviation from the paper (its form: traj_nll = \"paper\"): every decoder input is the last
# observed displacement, each step's Gaussian is over the position at that step and the NLL
# is taken on positions, so the sigmas see the error that builds up over 5 s.
traj_nll = \"position\"
# Each mean displacement = the decoder input (the anchor below) + the head's output.
cv_residual = true
# Deviation: the decoder input is the recorded velocity times 0.2 s where the format records
# one, not the last observed displacement, which carries the tracker's position jitter.
anchor = \"velocity\"
# Deviation: the longitudinal gaps enter as the proximity 10 / (10 + d): in metres, with absent
# vehicles at 400 m, the gaps a driver reacts to span a tenth of the normalised range.
distances = \"proximity\"
# The runs under-fit rather than over-fit.
dropout = 0.0
# Deviation: the network predicts the residual of the run's linear baseline (ridge regression,
# fitted before training, stored in the checkpoints), so it starts from the baseline.
prior = \"linear\"
# Not set, so the paper's: time_loss = \"paper\" (||V - V^||_2), traj_reduction = \"sum\" (over the
# 25 steps), change_time_decoding = \"reference\" (`mmntp train --help`).
# Not the paper's: its MTP winner (L1 of the final position in metres) lets the longitudinal
# error pick the winner, so in a 1500-step run one head always wins and the other two never
# train (measured at 0468623: MTP-N3's minRMSE-1, -2 and -3 all 3.41 m on the real US-101
# scenes, 45 % of its top-3 modes off the road). The winner by normalised displacements does
# not collapse. Only the MTP model reads this key.
mtp_winner = \"normalised\"

[training]
# Peak 1e-3 after 30 steps, then half a cosine down to 1e-5 at step 1500: the run ends at a
# small rate instead of the inverse square root's 1e-4 and more.
warmup_steps = 30
max_steps = 1500
lr_decay = \"cosine\"
final_lr = 1e-5
# The step budget, not the patience, ends these runs.
patience = 50
# A fixed, evenly spaced validation subset: cheap enough for every epoch, same windows each time.
max_val_samples = 1000
";

/// The models of the experiment: (run name, extra `mmntp train` arguments).
const MODELS: [(&str, &[&str]); 4] = [
    // The paper's N = 1: a plain encoder-decoder (MTP with one mode: the LK head).
    ("ED-N1", &["--modes", "1", "--loss", "mtp"]),
    ("MMnTP-N3", &["--modes", "3"]),
    ("MMnTP-N6", &["--modes", "6"]),
    ("MMnTP-MTP-N3", &["--modes", "3", "--loss", "mtp"]),
];

pub fn run_experiment(args: &[String]) -> Result<(), String> {
    let o = parse(args)?;
    let started = Instant::now();
    let command = format!("cargo xtask train-and-evaluate {}", args.join(" "));
    let provenance = crate::provenance::now(command.trim_end());
    let mut build = cargo();
    build.args(["build", "--release", "--quiet", "-p", "mmntp-cli"]);
    run(build)?;
    let exe = project_root().join("target").join("release").join("mmntp");
    std::fs::create_dir_all(&o.out)
        .map_err(|e| format!("cannot create {}: {e}", o.out.display()))?;
    let mmntp = |args: &[&str]| {
        let mut cmd = Command::new(&exe);
        cmd.args(args);
        run(cmd)
    };
    let out = |p: &str| o.out.join(p).display().to_string();

    let dataset = match &o.dataset {
        Some(dir) => dir.clone(),
        None => {
            let (format, input) = match &o.data {
                Some((format, path)) => (format.clone(), path.clone()),
                None => {
                    // One recording of each traffic profile (see `mmntp simulate --help`).
                    let recordings = out("recordings");
                    let mut simulate = vec![
                        "simulate",
                        "--out",
                        &recordings,
                        "--seed",
                        &o.seed,
                        "--recordings",
                        "5",
                        "--minutes",
                        "2",
                    ];
                    if o.force {
                        simulate.push("--force");
                    }
                    mmntp(&simulate)?;
                    ("highd".to_string(), out("recordings"))
                }
            };
            let dataset = out("dataset");
            let mut prepare = vec![
                "prepare", "--format", &format, &input, "--out", &dataset, "--seed", &o.seed,
            ];
            // See HELP: balancing keeps no lane-keep window of the synthetic highway. Real
            // data gets `prepare`'s default split (the paper's CS-LSTM split for highD and
            // NGSIM); the synthetic highway, which the paper never used, keeps the track
            // split its recorded runs were made with.
            if o.data.is_none() {
                prepare.extend_from_slice(&["--no-balance", "--split", "tracks"]);
            }
            mmntp(&prepare)?;
            dataset
        }
    };
    // The short-run protocol belongs to the CPU preset; the paper presets train with the
    // paper's protocol and, unless --minutes is given, without a clock.
    let short_run = o.preset == "small";
    let config_file = out("short-run.toml");
    if short_run {
        write_atomic(Path::new(&config_file), SHORT_RUN_CONFIG)?;
    }
    let minutes = o
        .minutes
        .clone()
        .or_else(|| short_run.then(|| "2".to_string()));
    // The paper presets bring their own epoch count (300).
    let epochs = o
        .epochs
        .clone()
        .or_else(|| short_run.then(|| "50".to_string()));

    let mut checkpoints = Vec::new();
    for (name, extra) in MODELS {
        let run_dir = out(&format!("runs/{name}"));
        let mut args = vec![
            "train", "--data", &dataset, "--out", &run_dir, "--preset", &o.preset, "--seed",
            &o.seed, "--name", name,
        ];
        if let Some(e) = &epochs {
            args.extend_from_slice(&["--epochs", e]);
        }
        if short_run {
            args.extend_from_slice(&["--config", &config_file]);
        }
        if let Some(m) = &minutes {
            args.extend_from_slice(&["--max-minutes", m]);
        }
        args.extend_from_slice(extra);
        if o.force {
            args.push("--force");
        }
        mmntp(&args)?;
        mmntp(&[
            "plot",
            "training",
            &run_dir,
            "--out",
            &format!("{run_dir}/{TRAINING_PLOT}"),
        ])?;
        checkpoints.push(format!("{run_dir}/{BEST_CHECKPOINT}"));
    }

    // Every run fits the same linear baseline on the same data (deterministic); the main
    // job's folder keeps the first one's.
    let linear = out(LINEAR);
    let fitted = o.out.join("runs").join(MODELS[0].0).join(LINEAR);
    copy_atomic(&fitted, Path::new(&linear))?;
    let mut eval = vec![
        "evaluate",
        "--data",
        &dataset,
        // An evenly spaced subset keeps the scoring within the main job's budget.
        "--max-samples",
        "6000",
        "--out",
        &o.out.to_str().unwrap_or("."),
        "--baseline",
        &linear,
    ];
    eval.push("--checkpoint");
    eval.extend(checkpoints.iter().map(String::as_str));
    mmntp(&eval)?;
    let mut labels: Vec<String> = Vec::new();
    for (format, path) in &o.evals {
        let label = set_label(format, path, &labels);
        let dir = out(&format!("eval-sets/{}", file_safe(&label)));
        let mut args = vec![
            "evaluate",
            "--format",
            format,
            path,
            "--set",
            &label,
            "--out",
            &dir,
            "--baseline",
            &linear,
        ];
        args.push("--checkpoint");
        args.extend(checkpoints.iter().map(String::as_str));
        mmntp(&args)?;
        append_set(&o.out, Path::new(&dir))?;
        labels.push(label);
    }
    if o.plan_episodes != "0" {
        // The MMP-trained and the MTP-trained predictor with the same number of modes.
        for k in [1, 3] {
            let dir = out(&format!("planning/{}", MODELS[k].0));
            let mut args = vec![
                "plan-eval",
                "--checkpoint",
                &checkpoints[k],
                "--episodes",
                &o.plan_episodes,
                "--seed",
                &o.seed,
                "--out",
                &dir,
            ];
            if o.force {
                args.push("--force");
            }
            mmntp(&args)?;
            append_planning(&o.out, Path::new(&dir))?;
        }
    }
    mmntp(&[
        "plot",
        "scenes",
        "--data",
        &dataset,
        "--checkpoint",
        &checkpoints[2],
        "--count",
        "4",
        "--out",
        &out("scenes"),
    ])?;
    let seconds = started.elapsed().as_secs_f64();
    write_provenance(&o.out, provenance, seconds)?;
    // One page with the tables, curves and scenes: report.html.
    mmntp(&["report", o.out.to_str().unwrap_or(".")])?;
    report(&o.out, seconds);
    Ok(())
}

/// `provenance.json` beside the tables: the command, commit, date and machine of this run, for
/// `cargo xtask docs --record-run`.
fn write_provenance(
    out: &Path,
    mut provenance: serde_json::Value,
    seconds: f64,
) -> Result<(), String> {
    provenance["wall_minutes"] = ((seconds / 6.0).round() / 10.0).into();
    write_atomic(&out.join("provenance.json"), &format!("{provenance:#}\n"))
}

/// `FORMAT:NAME` with NAME the path's last component, made unique among `taken`.
fn set_label(format: &str, path: &str, taken: &[String]) -> String {
    let name = Path::new(path)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.to_string());
    let base = format!("{format}:{name}");
    let mut label = base.clone();
    let mut k = 2;
    while taken.contains(&label) {
        label = format!("{base}#{k}");
        k += 1;
    }
    label
}

/// A label as a directory name.
fn file_safe(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '.' {
                c
            } else {
                '-'
            }
        })
        .collect()
}

fn read(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

/// The rows of a `{"rows": [...]}` file, as the text between the brackets (trimmed).
fn rows_text(json: &str) -> Option<&str> {
    let key = json.find("\"rows\"")?;
    let open = key + json[key..].find('[')?;
    let close = json.rfind(']')?;
    (close > open).then(|| json[open + 1..close].trim())
}

/// `main`'s rows followed by `extra`'s, as one `{"rows": [...]}` document.
fn merge_rows(main: &str, extra: &str) -> Option<String> {
    let parts: Vec<&str> = [rows_text(main)?, rows_text(extra)?]
        .into_iter()
        .filter(|p| !p.is_empty())
        .collect();
    Some(format!(
        "{{\n  \"rows\": [\n    {}\n  ]\n}}",
        parts.join(",\n    ")
    ))
}

/// Appends one evaluation set's tables and results.json rows to the main job's files in `out`.
fn append_set(out: &Path, set_dir: &Path) -> Result<(), String> {
    for file in ["tables.txt", "tables.md"] {
        let main = read(&out.join(file))?;
        let extra = read(&set_dir.join(file))?;
        let heading = if file.ends_with(".md") {
            let first = read(&set_dir.join("tables.txt"))?;
            format!("\n\n## {}\n\n", first.lines().next().unwrap_or(""))
        } else {
            "\n\n".to_string()
        };
        write_atomic(
            &out.join(file),
            &format!("{}{heading}{extra}", main.trim_end()),
        )?;
    }
    let main = read(&out.join("results.json"))?;
    let extra = read(&set_dir.join("results.json"))?;
    let merged = merge_rows(&main, &extra).ok_or_else(|| {
        format!(
            "{} or {}: not a {{\"rows\": [...]}} file",
            out.join("results.json").display(),
            set_dir.join("results.json").display()
        )
    })?;
    write_atomic(&out.join("results.json"), &merged)
}

/// Appends one planning evaluation's table (tables.txt; in tables.md as a preformatted block)
/// and results.json rows to the main job's files in `out`.
fn append_planning(out: &Path, dir: &Path) -> Result<(), String> {
    let table = read(&dir.join("tables.txt"))?;
    let main = read(&out.join("tables.txt"))?;
    write_atomic(
        &out.join("tables.txt"),
        &format!("{}\n\n{table}", main.trim_end()),
    )?;
    let md = read(&out.join("tables.md"))?;
    let heading = table.lines().next().unwrap_or("Planning");
    let body: String = table.lines().skip(1).map(|l| format!("{l}\n")).collect();
    write_atomic(
        &out.join("tables.md"),
        &format!("{}\n\n## {heading}\n\n```\n{body}```\n", md.trim_end()),
    )?;
    let merged = merge_rows(
        &read(&out.join("results.json"))?,
        &read(&dir.join("results.json"))?,
    )
    .ok_or_else(|| {
        format!(
            "{}: not a {{\"rows\": [...]}} file",
            dir.join("results.json").display()
        )
    })?;
    write_atomic(&out.join("results.json"), &merged)
}

fn report(out: &Path, seconds: f64) {
    println!(
        "\ntrain-and-evaluate finished in {:.1} min. Results in {}:",
        seconds / 60.0,
        out.display()
    );
    for f in [
        "report.html",
        "tables.txt",
        "tables.md",
        "results.json",
        LINEAR,
        "scenes/",
        &format!("runs/<model>/{TRAINING_PLOT}"),
        &format!("runs/<model>/{BEST_CHECKPOINT}"),
    ] {
        println!("  {}", out.join(f).display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merges_the_rows_of_two_results_files() {
        let main = "{\n  \"rows\": [\n    {\"model\": \"CV\", \"value\": [1.0]},\n    {\"model\": \"N1\"}\n  ]\n}";
        let extra = "{\n  \"rows\": [\n    {\"model\": \"CV\", \"set\": \"commonroad:x\"}\n  ]\n}";
        let merged = merge_rows(main, extra).unwrap();
        assert_eq!(merged.matches("\"model\"").count(), 3);
        assert!(merged.find("\"N1\"").unwrap() < merged.find("commonroad:x").unwrap());
        let inner = rows_text(&merged).unwrap();
        assert!(inner.starts_with('{') && inner.ends_with('}'), "{inner}");
        // An empty side adds no stray comma.
        let empty = "{\"rows\": []}";
        assert_eq!(
            rows_text(&merge_rows(empty, extra).unwrap()).unwrap(),
            rows_text(extra).unwrap()
        );
        assert!(merge_rows("{}", extra).is_none());
    }

    #[test]
    fn the_ablations_n1_is_the_plain_encoder_decoder() {
        // The paper's N = 1 (IV-F) is MTP with one mode, the LK head at every step (what
        // `mtp_inference_uses_head_n_for_mode_n_and_matches_the_autograd_forward` checks for
        // one mode), not MMnTP with one manoeuvre vector, which still switches heads.
        let (name, args) = MODELS[0];
        assert_eq!(name, "ED-N1");
        let value = |flag: &str| {
            let i = args.iter().position(|a| *a == flag).expect(flag);
            args[i + 1]
        };
        assert_eq!((value("--modes"), value("--loss")), ("1", "mtp"));
        assert!(MODELS[1..].iter().all(|(_, a)| !a.contains(&"1")));
    }

    #[test]
    fn labels_are_unique_and_file_safe() {
        let a = set_label("commonroad", "/data/real/us101/", &[]);
        assert_eq!(a, "commonroad:us101");
        let b = set_label("commonroad", "/other/us101", std::slice::from_ref(&a));
        assert_eq!(b, "commonroad:us101#2");
        assert_eq!(file_safe(&b), "commonroad-us101-2");
    }
}
