//! The `mmntp` command-line tool.
use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "mmntp",
    version,
    about = "Multimodal manoeuvre and trajectory prediction for highways"
)]
struct Cli {}

fn main() {
    let _cli = Cli::parse();
}
