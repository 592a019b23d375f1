//! The `mmntp` command-line tool. Each subcommand lives in its own module; errors become one
//! sentence on stderr and exit code 1 (clap's usage errors keep exit code 2).
use clap::{Parser, Subcommand};

mod evaluate;
mod info;
mod plot;
mod predict;
mod recordings;
mod train;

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
    /// Train a model on a prepared dataset directory.
    Train(train::TrainArgs),
    /// Score checkpoints and the constant-velocity baseline on the test split (paper tables).
    Evaluate(evaluate::EvaluateArgs),
    /// Predict trajectories with a checkpoint, from a recording or from windows in JSON.
    Predict(predict::PredictArgs),
    /// Plot training curves or scenes as SVG.
    Plot(plot::PlotArgs),
    /// Show a checkpoint's configuration, parameter count and normalisation.
    Info(info::InfoArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train::run(&args),
        Command::Evaluate(args) => evaluate::run(&args),
        Command::Predict(args) => predict::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Info(args) => info::run(&args),
    };
    if let Err(message) = result {
        // One line: multi-line causes are joined so scripts can grep the message.
        eprintln!("error: {}", message.replace('\n', " "));
        std::process::exit(1);
    }
}

/// Prints to stdout; a closed pipe (`mmntp info x | head`) is not an error worth a panic.
pub fn print_stdout(text: &str) {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    let _ = stdout.write_all(text.as_bytes());
    let _ = stdout.flush();
}
