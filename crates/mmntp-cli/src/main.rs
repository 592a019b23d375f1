//! The `mmntp` command-line tool. Each subcommand lives in its own module; errors become one
//! sentence on stderr and exit code 1.
use clap::{Parser, Subcommand};

mod predict;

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
    /// Predict trajectories for observation windows with a trained checkpoint.
    Predict(predict::PredictArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Predict(args) => predict::run(&args),
    };
    if let Err(message) = result {
        eprintln!("error: {message}");
        std::process::exit(1);
    }
}
