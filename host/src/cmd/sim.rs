//! `ganglion sim`: run a simulated robot on a bus.
//!
//! With `--bus mem` and no controller attached, a built-in open-loop driver sends the nominal
//! serpenoid as MIT frames, so the command moves the robot for real.

use anyhow::{bail, Context};
use ganglion_hil_sim::hexapod::{HexapodParams, Terrain};
use ganglion_hil_sim::run::{run_hexapod_mem, run_snake_mem, HexapodRun, SnakeRun};
use ganglion_hil_sim::snake::{PegArrayParams, SnakeParams};

/// Which robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Robot {
    /// The 16-module SEA snake.
    Snake,
    /// The 18-module hexapod.
    Hexapod,
}

/// Arguments of `ganglion sim`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which robot.
    #[arg(value_enum)]
    pub robot: Robot,
    /// `mem` (in-memory bus) or a SocketCAN interface name.
    #[arg(long, default_value = "mem")]
    pub bus: String,
    /// The simulator is the SYNC master and runs as fast as it can (default).
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Run on the wall clock.
    #[arg(long)]
    pub realtime: bool,
    /// Seed of terrain, pegs and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulated time, s.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Terrain: flat, slope:DEG or rocks (snake: flat = open ground, rocks = peg array).
    #[arg(long, default_value = "flat")]
    pub terrain: String,
    /// Peg array for the snake (on by default; `--terrain flat` still uses pegs unless
    /// `--no-pegs`).
    #[arg(long)]
    pub no_pegs: bool,
    /// Write one CSV row per control tick here.
    #[arg(long)]
    pub log: Option<std::path::PathBuf>,
}

/// Run `ganglion sim`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.bus != "mem" {
        bail!(
            "--bus {}: SocketCAN is not wired into `ganglion sim` yet; use --bus mem",
            args.bus
        );
    }
    if args.realtime {
        bail!("--realtime is not implemented for --bus mem (the in-memory bus has no wall clock); use --lockstep");
    }
    match args.robot {
        Robot::Hexapod => {
            let terrain = match args.terrain.as_str() {
                "flat" => Terrain::Flat,
                "rocks" => Terrain::Rocks {
                    seed: args.seed,
                    amplitude: 0.02,
                },
                t => match t.strip_prefix("slope:").map(str::parse::<f32>) {
                    Some(Ok(deg)) => Terrain::Slope(deg),
                    _ => bail!("--terrain {t}: expected flat, slope:DEG or rocks"),
                },
            };
            let spec = HexapodRun {
                params: HexapodParams {
                    terrain,
                    ..HexapodParams::default()
                },
                seed: args.seed,
                seconds: args.seconds,
                ..HexapodRun::default()
            };
            let end = with_log(&args.log, |w| run_hexapod_mem(&spec, w))?;
            println!(
                "hexapod, {} s, seed {}, {}: body at ({:.4}, {:.4}, {:.4}) m",
                args.seconds, args.seed, args.terrain, end[0], end[1], end[2]
            );
        }
        Robot::Snake => {
            if args.terrain.starts_with("slope") {
                bail!(
                    "--terrain {} does not apply to the planar snake",
                    args.terrain
                );
            }
            let spec = SnakeRun {
                params: SnakeParams::default(),
                pegs: if args.no_pegs {
                    None
                } else {
                    Some(PegArrayParams::default())
                },
                seed: args.seed,
                seconds: args.seconds,
                ..SnakeRun::default()
            };
            let end = with_log(&args.log, |w| run_snake_mem(&spec, w))?;
            println!(
                "snake, {} s, seed {}: centroid moved to ({:.4}, {:.4}) m",
                args.seconds, args.seed, end[0], end[1]
            );
        }
    }
    Ok(())
}

fn with_log<T>(
    path: &Option<std::path::PathBuf>,
    f: impl FnOnce(&mut dyn std::io::Write) -> Result<T, ganglion_hil_sim::run::RunError>,
) -> anyhow::Result<T> {
    match path {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            let out = f(&mut w)?;
            std::io::Write::flush(&mut w)?;
            Ok(out)
        }
        None => Ok(f(&mut std::io::sink())?),
    }
}
