//! The `ganglion` command-line tool.
use clap::Parser;

/// Learn decentralized robot controllers and run them on a microcontroller.
#[derive(Parser)]
#[command(name = "ganglion", version)]
enum Cli {
    /// Print the CAN-ID plan.
    Ids,
}

fn main() -> anyhow::Result<()> {
    match Cli::parse() {
        Cli::Ids => {
            for c in ganglion_protocol::ids::Class::ALL {
                println!("{}", c.name());
            }
        }
    }
    Ok(())
}
