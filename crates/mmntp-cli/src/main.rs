//! The `mmntp` command-line tool. Each subcommand lives in its own module; errors become one
//! sentence on stderr and exit code 1 (clap's usage errors keep exit code 2).
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod evaluate;
mod info;
mod input;
mod inspect;
mod log;
mod output;
mod plan;
mod plan_eval;
mod plot;
mod predict;
mod prepare;
mod report;
mod scene;
mod simulate;
mod train;

#[derive(Parser, Debug)]
#[command(
    name = "mmntp",
    version = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("MMNTP_COMMIT"), ")"),
    about = "Multimodal manoeuvre and trajectory prediction for highways"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Say nothing on stderr but errors and warnings (no progress bars).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// Say more on stderr: the format told from the inputs, each recording read, ...
    #[arg(short, long, global = true)]
    verbose: bool,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write synthetic highway recordings in highD format.
    Simulate(simulate::SimulateArgs),
    /// Show what is in recordings: vehicles, frames, lanes and the lane changes found.
    Inspect(inspect::InspectArgs),
    /// Turn recordings into a dataset directory of training windows (and optionally an NPZ).
    Prepare(prepare::PrepareArgs),
    /// Train a model on a prepared dataset directory.
    Train(train::TrainArgs),
    /// Score checkpoints and the constant-velocity baseline on the test split (paper tables).
    Evaluate(evaluate::EvaluateArgs),
    /// Predict trajectories with a checkpoint, from a recording or from windows in JSON.
    Predict(predict::PredictArgs),
    /// Predict one target and plan the ego's contingency tree against its modes.
    Plan(plan::PlanArgs),
    /// Evaluate the planners on many episodes: closed loop on the synthetic highway, open
    /// loop on recordings (collisions, success, progress, comfort, solve time).
    PlanEval(plan_eval::PlanEvalArgs),
    /// Plot training curves or scenes as SVG.
    Plot(plot::PlotArgs),
    /// Show a checkpoint's configuration, parameter count and normalisation.
    Info(info::InfoArgs),
    /// Write one self-contained HTML page of a run or main-job folder: tables, training
    /// curves and scenes.
    Report(report::ReportArgs),
    /// Write a shell completion script to standard output (e.g. `mmntp completions bash >
    /// ~/.local/share/bash-completion/completions/mmntp`).
    Completions { shell: clap_complete::Shell },
    /// Write the manual page (roff) to standard output (`mmntp man > mmntp.1; man ./mmntp.1`).
    Man,
}

/// The files (or directories of files) a command reads besides recordings.
fn inputs(command: &Command) -> Vec<std::path::PathBuf> {
    match command {
        Command::Simulate(_)
        | Command::Inspect(_)
        | Command::Prepare(_)
        | Command::Completions { .. }
        | Command::Man => Vec::new(),
        Command::Train(args) => args.inputs(),
        Command::Evaluate(args) => args.inputs(),
        Command::Predict(args) => args.inputs(),
        Command::Plan(args) => args.inputs(),
        Command::PlanEval(args) => args.inputs(),
        Command::Plot(args) => args.inputs(),
        Command::Info(args) => args.inputs(),
        Command::Report(args) => args.inputs(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    log::set(match (cli.quiet, cli.verbose) {
        (true, _) => log::Level::Quiet,
        (false, true) => log::Level::Verbose,
        (false, false) => log::Level::Normal,
    });
    // Outputs never overwrite the command's inputs (`mmntp_io::protect`); recordings are
    // registered where they are expanded (`input::units`).
    for path in inputs(&cli.command) {
        mmntp_io::protect(&path);
    }
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Prepare(args) => prepare::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Evaluate(args) => evaluate::run(&args),
        Command::Predict(args) => predict::run(&args),
        Command::Plan(args) => plan::run(&args),
        Command::PlanEval(args) => plan_eval::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Info(args) => info::run(&args),
        Command::Report(args) => report::run(&args),
        Command::Completions { shell } => {
            let mut command = <Cli as clap::CommandFactory>::command();
            let mut out = Vec::new();
            clap_complete::generate(shell, &mut command, "mmntp", &mut out);
            output::emit(&String::from_utf8_lossy(&out))
        }
        Command::Man => {
            let mut out = Vec::new();
            clap_mangen::Man::new(<Cli as clap::CommandFactory>::command())
                .render(&mut out)
                .map_err(|e| e.to_string())
                .and_then(|()| output::emit(&String::from_utf8_lossy(&out)))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            // One line: multi-line causes are joined so scripts can grep the message.
            eprintln!("error: {}", message.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
