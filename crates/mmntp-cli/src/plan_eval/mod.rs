//! `mmntp plan-eval`: the planners on many episodes, with the metrics of PLANNER.md section
//! 5.3 per planner (bootstrap 95 % intervals over episodes, paired differences against
//! `contingency`) in `tables.txt` and `results.json`.
//!
//! - `--set synthetic` (closed loop, the main table): seeded recordings of the synthetic
//!   highway (`--profile`, default the motorway and the on-ramp), their left lane changes and
//!   ramp merges with a left-following vehicle within 60 m as episodes
//!   (`mmntp_data::synthetic::find_lane_change_episodes`); in each the ego replaces that
//!   vehicle and is driven by the planner at 5 Hz while the others react (`episode.rs`).
//! - `--set FORMAT:PATH` (open loop, log replay): the same episodes found in real recordings;
//!   each planner plans once at the episode's start and the executed branch is checked against
//!   every vehicle's logged future (`open_loop.rs`).

use std::path::PathBuf;

use clap::Args;
use mmntp_data::synthetic::{
    find_lane_change_episodes, simulate, EpisodeConfig, LiveSimulation, Profile,
};
use mmntp_data::WindowConfig;
use mmntp_nn::load_checkpoint;
use mmntp_plan::{Params, PlannerKind};
use serde_json::{json, Value};

use crate::output::write_atomic;
use mmntp_cli::glue;

mod episode;
mod open_loop;
mod stats;

pub use episode::EpisodeOutcome;

#[derive(Args, Debug)]
#[command(after_help = "\
Writes DIR/tables.txt and DIR/results.json (rows with \"table\": \"Planning\", the planner, \
the metric, its value, its bootstrap 95 % interval `ci95`, unit, set, predictor, checkpoint and \
protocol; \"Planning (paired)\" rows \
hold contingency minus each other planner over the same episodes). A finished DIR is not \
overwritten without --force.")]
pub struct PlanEvalArgs {
    /// The predictor's checkpoint (`.safetensors`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// `synthetic` (closed loop on the simulator) or FORMAT:PATH (open loop on recordings,
    /// e.g. `commonroad:../shared/data/real/commonroad_ngsim_us101`).
    #[arg(long, default_value = "synthetic")]
    set: String,
    /// Comma-separated planners: cv, ml, robust, contingency, and on recordings oracle.
    #[arg(long, default_value = "cv,ml,robust,contingency")]
    planners: String,
    /// Closed loop (the only protocol on `synthetic`; on recordings only open loop is built).
    #[arg(long)]
    closed_loop: bool,
    /// At most this many episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the first synthetic recording (each further recording takes the next seed).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Comma-separated synthetic profiles, cycled over the recordings.
    #[arg(long, default_value = "motorway,on-ramp")]
    profile: String,
    /// Minutes per synthetic recording.
    #[arg(long, default_value_t = 3.0)]
    minutes: f64,
    /// Episode length, s.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Planner parameters (TOML; keys left out keep the defaults).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Replace the results of an earlier evaluation in DIR.
    #[arg(long)]
    force: bool,
    /// Threads for the predictor's matrix products.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

impl PlanEvalArgs {
    pub fn inputs(&self) -> Vec<PathBuf> {
        std::iter::once(self.checkpoint.clone())
            .chain(self.params.clone())
            .collect()
    }
}

/// The planners named in `list`.
fn planners(list: &str, open_loop: bool) -> Result<Vec<PlannerKind>, String> {
    let kinds: Vec<PlannerKind> = list
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .map_err(|e: mmntp_plan::PlanError| e.to_string())
        })
        .collect::<Result<_, _>>()?;
    if kinds.is_empty() {
        return Err("--planners names no planner".into());
    }
    for k in &kinds {
        match k {
            PlannerKind::Human => {
                return Err("`human` is not a planner here: every table compares progress with the logged driver".into())
            }
            PlannerKind::Oracle if !open_loop => {
                return Err("`oracle` needs the target's logged future: recordings only (the simulated target reacts to the ego)".into())
            }
            _ => {}
        }
    }
    Ok(kinds)
}

pub fn run(args: &PlanEvalArgs) -> Result<(), String> {
    let results = args.out.join("results.json");
    if results.exists() && !args.force {
        return Err(format!(
            "{} holds a finished evaluation: pass --force to replace it",
            args.out.display()
        ));
    }
    let params = match &args.params {
        Some(p) => Params::from_toml_file(p).map_err(|e| e.to_string())?,
        None => Params::default(),
    };
    let open = args.set != "synthetic";
    if open && args.closed_loop {
        return Err("--closed-loop on recordings is not built: their other vehicles replay their logs, so only the open-loop protocol is offered there".into());
    }
    let kinds = planners(&args.planners, open)?;
    let checkpoint = load_checkpoint(&args.checkpoint)
        .map_err(|e| format!("{}: {e}", args.checkpoint.display()))?;
    let predictor = episode::Predictor {
        checkpoint: &checkpoint,
        forecaster: glue::Forecaster::new(&checkpoint, args.threads)
            .map_err(|e| format!("{}: {e}", args.checkpoint.display()))?,
        window: WindowConfig {
            observed: checkpoint.config.obs_len,
            ..WindowConfig::default()
        },
    };
    if params.horizon != checkpoint.config.pred_len {
        return Err(format!(
            "the checkpoint predicts {} steps, the planner's horizon is {} (set `horizon` in --params)",
            checkpoint.config.pred_len, params.horizon
        ));
    }
    let name = glue::model_name(&checkpoint.config);
    let (set, outcomes) = if open {
        open_loop::evaluate(args, &kinds, &predictor, &params)?
    } else {
        let outcomes = synthetic(args, &kinds, &predictor, &params)?;
        ("synthetic".to_string(), outcomes)
    };
    let labelled: Vec<(String, Vec<EpisodeOutcome>)> = kinds
        .iter()
        .map(|k| k.name().to_string())
        .zip(outcomes)
        .collect();
    let protocol = if open {
        "open loop"
    } else {
        "closed loop at 5 Hz"
    };
    let (rows, text) = stats::report(&set, protocol, &name, &labelled);
    crate::output::emit(&text)?;
    mmntp_io::create_dir(&args.out)
        .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    write_atomic(&args.out.join("tables.txt"), text.as_bytes())?;
    // One `{"rows": [...]}` document like `mmntp evaluate`'s, each row saying where it is from.
    let checkpoint = args.checkpoint.display().to_string();
    let rows: Vec<Value> = rows
        .into_iter()
        .map(|mut r| {
            r["checkpoint"] = json!(checkpoint);
            r["protocol"] = json!(protocol);
            r
        })
        .collect();
    let doc: Value = json!({ "rows": rows });
    let json = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    write_atomic(&results, json.as_bytes())?;
    crate::log::note!(
        "wrote {} and results.json",
        args.out.join("tables.txt").display()
    );
    Ok(())
}

/// The closed-loop episodes on the synthetic highway: per planner, one outcome per episode
/// (the same episodes, in the same order, for every planner).
fn synthetic(
    args: &PlanEvalArgs,
    kinds: &[PlannerKind],
    predictor: &episode::Predictor<'_>,
    params: &Params,
) -> Result<Vec<Vec<EpisodeOutcome>>, String> {
    let profiles: Vec<Profile> = args
        .profile
        .split(',')
        .map(|p| {
            Profile::parse(p.trim()).ok_or_else(|| format!("unknown profile `{p}` (--profile)"))
        })
        .collect::<Result<_, _>>()?;
    if profiles.is_empty() || args.episodes == 0 {
        return Err("--profile and --episodes must name at least one".into());
    }
    let mut out: Vec<Vec<EpisodeOutcome>> = vec![Vec::new(); kinds.len()];
    let bar = crate::log::bar(
        args.episodes as u64,
        "{prefix} [{bar:30}] {pos}/{len} episodes {elapsed_precise} (eta {eta})",
    )?;
    bar.set_prefix("plan-eval");
    let mut found = 0;
    for r in 0..1000u64 {
        if found >= args.episodes {
            break;
        }
        let profile = profiles[r as usize % profiles.len()];
        let mut config = profile
            .config(args.seed + r, args.minutes)
            .without_measurement_noise();
        // The ego and its target stay in the recorded section for history and episode.
        config.section_length = config.section_length.max(1200.0);
        let batch = simulate(&config, "plan-eval")
            .map_err(|e| e.to_string())?
            .recording;
        let mut episodes =
            find_lane_change_episodes(&batch, &EpisodeConfig::for_simulation(&config));
        episodes.sort_by_key(|e| (e.start_frame, e.ego));
        let mut live = LiveSimulation::new(&config).map_err(|e| e.to_string())?;
        let dec = (config.frame_rate * params.step_s).round().max(1.0) as i64;
        for ep in episodes {
            if found >= args.episodes {
                break;
            }
            // The first planning frame: the episode's start on the 5 Hz grid.
            let start = (ep.start_frame + dec - 1).div_euclid(dec) * dec;
            while live.frame() < start {
                live.step_frame();
            }
            let track = batch.tracks.iter().find(|t| t.id == ep.ego);
            let human = track.and_then(|t| {
                let a = t.row_of(start)?;
                let b = t.row_of(start + (args.seconds * config.frame_rate).round() as i64)?;
                Some(live.state_of_row(t, b).s - live.state_of_row(t, a).s)
            });
            let road = episode::road_of(&batch, ep.direction);
            for (k, kind) in kinds.iter().enumerate() {
                let o = episode::run(
                    &live,
                    &ep,
                    *kind,
                    Some(predictor),
                    params,
                    args.seconds,
                    human,
                    &road,
                )?;
                out[k].push(o);
            }
            found += 1;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    if found == 0 {
        return Err("no episode found in the synthetic recordings (raise --minutes)".into());
    }
    Ok(out)
}
