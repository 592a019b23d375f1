//! The `mmntp` command-line tool.
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod input;
mod inspect;
mod output;
mod predict;
mod prepare;
mod simulate;

#[derive(Parser, Debug)]
#[command(
    name = "mmntp",
    version,
    about = "Multimodal manoeuvre and trajectory prediction for highways"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write synthetic highway recordings in highD format.
    Simulate(simulate::SimulateArgs),
    /// Show what is in recordings: vehicles, frames, lanes and the lane changes found.
    Inspect(inspect::InspectArgs),
    /// Turn recordings into a dataset directory of training windows (and optionally an NPZ).
    Prepare(prepare::PrepareArgs),
    /// Predict trajectories for observation windows with a trained checkpoint.
    Predict(predict::PredictArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Prepare(args) => prepare::run(&args),
        Command::Predict(args) => predict::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
