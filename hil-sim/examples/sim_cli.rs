//! `ganglion sim` on its own (compiles host/src/cmd/sim.rs without the rest of the host).
use clap::Parser;

#[path = "../../host/src/cmd/sim.rs"]
mod sim;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: sim::Args,
}

fn main() -> anyhow::Result<()> {
    sim::run(Cli::parse().args)
}
