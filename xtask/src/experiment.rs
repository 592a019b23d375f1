//! `cargo xtask train-and-evaluate`: the paper's experiment end to end through the `mmntp` CLI.
//!
//! simulate (or read real data) -> prepare -> train N = 1, 3, 6 and the MTP variant ->
//! evaluate all with the constant-velocity and linear baselines -> tables, curves and scene
//! plots in one folder. Each step is a plain `mmntp` command, printed before it runs, so a
//! user can repeat any of them by hand.

use crate::{cargo, project_root, run};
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
            "--dataset" => o.dataset = Some(value()?),
            "--minutes" => o.minutes = Some(value()?),
            "--preset" => o.preset = value()?,
            "--epochs" => o.epochs = Some(value()?),
            "--seed" => o.seed = value()?,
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
                                      [--preset small|paper] [--epochs E] [--minutes M] [--seed S]

With no argument: simulate the embedded synthetic highway, prepare it, train the `small`
preset with N = 1, 3, 6 and the MTP variant, evaluate them beside the constant-velocity
baseline (CV, from the recorded velocity) and the linear baseline (Linear, a ridge regression
fitted on the training split by `mmntp train`, linear.json) and write tables, curves and scene
plots to out/train-and-evaluate/.
--data highd:DIR (or ngsim:, commonroad:, exid:) runs the same protocol on real recordings;
--dataset DIR skips simulate and prepare and uses a prepared dataset directory.
Each model trains for at most --minutes M wall-clock minutes (default 2 with the small
preset, no limit with --preset paper) and --epochs E (default 50), with the trainer's early
stopping, so the default run takes about 10 minutes on 2 cores.

Short-run protocol of the small preset (written to short-run.toml and passed to every
`mmntp train`; --preset paper trains with the SPEC's settings instead, the paper's protocol;
the SPEC's defaults are for long runs, these are for a few thousand CPU steps):
  dropout 0        the runs under-fit, they do not over-fit; at d = 64, dropout on the
                   decoder's input embedding blurs the last displacement that the decoder
                   must reproduce to centimetres, and autoregressive decoding compounds
                   the blur over 25 steps into metres at 5 s.
  warm-up 30       the learning rate peaks at once and decays as 1/sqrt(step) (about 1e-4
                   after 3000 steps): a high late learning rate leaves a small per-step
                   bias in the displacements that decoding also compounds (with a 300-step
                   warm-up, validation jumped between 1.5 and 5.6 m from epoch to epoch).
  1000 val windows validation on a fixed, evenly spaced subset: cheap enough to run each
                   epoch, the same windows every time.
  patience 6       the clock, not the patience, ends these runs.
The simulated default is prepared with `mmntp prepare --no-balance`: the synthetic highway
changes lanes so often that the lane-change windows alone hold as many LK steps as LC steps,
so the SPEC's balancing (item 1.2.10) would keep no pure lane-keep window and the model would
predict a lane change for nearly every vehicle of the (unbalanced) test split. Real data
(--data) keeps the SPEC's balancing.";

/// Settings for the short CPU runs; the reasons are in [`HELP`] and in the file itself, which
/// sits beside the results.
const SHORT_RUN_CONFIG: &str = "\
# `cargo xtask train-and-evaluate`'s protocol for short CPU runs (a few thousand optimiser
# steps per model; the SPEC's defaults are for the paper's long GPU runs). Measured on the
# default synthetic highway with MMnTP-N1, d 64, about 2400 steps (see the xtask's --help).

[model]
# The runs under-fit rather than over-fit. At d = 64, dropout on the decoder's input embedding
# blurs the last displacement the decoder must reproduce: teacher-forced one-step
# longitudinal error 0.08 m with dropout 0.1, 0.025 m with 0 (copying the previous step:
# 0.014 m); autoregressive decoding compounds it over 25 steps.
dropout = 0.0

[training]
# Peak after 30 steps, then 1/sqrt(step): 2e-4 after 600 steps, 1e-4 after 3000. With a
# 300-step warm-up (4e-4 after 1800 steps) validation minRMSE-1 at 5 s jumped between 1.5 and
# 5.6 m from one epoch to the next: a high late rate leaves a per-step displacement bias
# (0.035 m measured) that decoding compounds into metres.
warmup_steps = 30
# The clock (--max-minutes), not the patience, ends these runs.
patience = 6
# A fixed, evenly spaced validation subset: cheap enough for every epoch, same windows each time.
max_val_samples = 1000
";

/// The models of the experiment: (run name, extra `mmntp train` arguments).
const MODELS: [(&str, &[&str]); 4] = [
    ("MMnTP-N1", &["--modes", "1"]),
    ("MMnTP-N3", &["--modes", "3"]),
    ("MMnTP-N6", &["--modes", "6"]),
    ("MMnTP-MTP-N3", &["--modes", "3", "--loss", "mtp"]),
];

pub fn run_experiment(args: &[String]) -> Result<(), String> {
    let o = parse(args)?;
    let started = Instant::now();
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
                    mmntp(&["simulate", "--out", &out("recordings"), "--seed", &o.seed])?;
                    ("highd".to_string(), out("recordings"))
                }
            };
            let dataset = out("dataset");
            let mut prepare = vec![
                "prepare", "--format", &format, &input, "--out", &dataset, "--seed", &o.seed,
            ];
            // See HELP: balancing keeps no lane-keep window of the synthetic highway.
            if o.data.is_none() {
                prepare.push("--no-balance");
            }
            mmntp(&prepare)?;
            dataset
        }
    };
    // The short-run protocol belongs to the CPU preset; `--preset paper` trains with the
    // SPEC's settings and, unless --minutes is given, without a clock.
    let short_run = o.preset == "small";
    let config_file = out("short-run.toml");
    if short_run {
        let tmp = format!("{config_file}.tmp");
        std::fs::write(&tmp, SHORT_RUN_CONFIG)
            .and_then(|()| std::fs::rename(&tmp, &config_file))
            .map_err(|e| format!("cannot write {config_file}: {e}"))?;
    }
    let minutes = o
        .minutes
        .clone()
        .or_else(|| short_run.then(|| "2".to_string()));
    let epochs = o.epochs.clone().unwrap_or_else(|| "50".into());

    let mut checkpoints = Vec::new();
    for (name, extra) in MODELS {
        let run_dir = out(&format!("runs/{name}"));
        let mut args = vec![
            "train", "--data", &dataset, "--out", &run_dir, "--preset", &o.preset, "--seed",
            &o.seed, "--name", name, "--epochs", &epochs,
        ];
        if short_run {
            args.extend_from_slice(&["--config", &config_file]);
        }
        if let Some(m) = &minutes {
            args.extend_from_slice(&["--max-minutes", m]);
        }
        args.extend_from_slice(extra);
        mmntp(&args)?;
        mmntp(&[
            "plot",
            "training",
            &run_dir,
            "--out",
            &format!("{run_dir}/training.svg"),
        ])?;
        checkpoints.push(format!("{run_dir}/best.safetensors"));
    }

    // Every run fits the same linear baseline on the same data (deterministic); the main
    // job's folder keeps the first one's.
    let linear = out("linear.json");
    let fitted = o.out.join("runs").join(MODELS[0].0).join("linear.json");
    let tmp = format!("{linear}.tmp");
    std::fs::copy(&fitted, &tmp)
        .and_then(|_| std::fs::rename(&tmp, &linear))
        .map_err(|e| format!("cannot copy {} to {linear}: {e}", fitted.display()))?;
    let mut eval = vec![
        "evaluate",
        "--data",
        &dataset,
        "--out",
        &o.out.to_str().unwrap_or("."),
        "--baseline",
        &linear,
    ];
    eval.push("--checkpoint");
    eval.extend(checkpoints.iter().map(String::as_str));
    mmntp(&eval)?;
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
    report(&o.out, started.elapsed().as_secs_f64());
    Ok(())
}

fn report(out: &Path, seconds: f64) {
    println!(
        "\ntrain-and-evaluate finished in {:.1} min. Results in {}:",
        seconds / 60.0,
        out.display()
    );
    for f in [
        "tables.txt",
        "tables.md",
        "results.json",
        "linear.json",
        "scenes/",
        "runs/<model>/training.svg",
        "runs/<model>/best.safetensors",
    ] {
        println!("  {}", out.join(f).display());
    }
}
