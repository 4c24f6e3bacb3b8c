//! `ganglion pil`: processor in the loop. The compiled Cortex-M7 controller image
//! (`firmware/boards/qemu-mps2`, bin `pil`) boots under `qemu-system-arm` (mps2-an500, with
//! `-icount shift=1`: 2 ns of emulated time per instruction), speaks SLCAN on its UART, and
//! drives the simulated robot on the bus.
//!
//! ```text
//! ganglion pil --robot hexapod --bus mem --lockstep --terrain slope:10 --policy p.gnw --log pil.csv
//! ganglion sim hexapod --bus mem --lockstep --controller soft --terrain slope:10 --policy p.gnw --log soft.csv
//! cmp pil.csv soft.csv      # byte-identical: the same seeded run, the image vs the Linux build
//! ```
//!
//! The image is built on first use (`cargo build --release --bin pil` in the board crate;
//! it needs `rustup target add thumbv7em-none-eabihf`) unless `--image` names one. The node
//! settings and the policy go into the image's boot block (what a flash sector would hold),
//! loaded by QEMU into PSRAM before reset; a policy that does not fit the robot boots the
//! baseline gait, reported on the bus.
//!
//! Lockstep on `--bus mem` is what runs today: the bus's virtual time, the simulator as the
//! SYNC master, the image answering each poll before time moves on. The image on its own
//! timer in real time against `--bus IFACE` (through `ganglion pil` or Linux's `slcand`) is
//! not built yet.

use std::path::PathBuf;

use anyhow::bail;
use ganglion_bus::BusSpec;
use ganglion_rig::pil::{build_image, PilConfig};
use ganglion_rig::RobotKind;

use super::sim::{self, Controller, ControllerKind};
use crate::bus::BusArgs;

/// Arguments of `ganglion pil`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which robot the image controls.
    #[arg(long, default_value = "hexapod")]
    pub robot: RobotKind,
    /// Bus (`mem`) and capture (`--candump FILE`).
    #[command(flatten)]
    pub bus: BusArgs,
    /// A policy blob (`.gnw`) in the image's flash slot; it then runs in learned mode.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Lockstep with the simulator on the bus's virtual time (the default on `--bus mem`,
    /// and the only mode built so far).
    #[arg(long)]
    pub lockstep: bool,
    /// Simulated time, s.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Seed of terrain, pegs and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Terrain: flat, slope:DEG, rocks or rocks:AMPLITUDE_M (the snake: flat or rocks, both
    /// the peg array unless `--no-pegs`).
    #[arg(long, default_value = "flat")]
    pub terrain: String,
    /// Open ground for the snake instead of the peg array.
    #[arg(long)]
    pub no_pegs: bool,
    /// Write one CSV row per control tick here (the same format as `ganglion sim --log`).
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// The hexapod's realism (default: the realistic robot).
    #[command(flatten)]
    pub realism: super::realism::RealismArgs,
    /// The `pil` ELF to boot (default: build it in this repository).
    #[arg(long)]
    pub image: Option<PathBuf>,
}

/// Run `ganglion pil`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !matches!(BusSpec::parse(&args.bus.bus), BusSpec::Mem { .. }) {
        bail!(
            "--bus {}: the image runs in lockstep on --bus mem only so far (real time on an interface is not built yet)",
            args.bus.bus
        );
    }
    let image = match &args.image {
        Some(p) => p.clone(),
        None => {
            eprintln!("pil: building the firmware image (cargo build --release --bin pil in firmware/boards/qemu-mps2)");
            build_image()?
        }
    };
    let policy = sim::read_policy(args.policy.as_deref())?;
    let sim_args = sim::Args {
        robot: args.robot,
        bus: args.bus,
        lockstep: true,
        realtime: false,
        open_loop: false,
        gate_timeout_ms: None,
        min_period_ms: None,
        seed: args.seed,
        seconds: args.seconds,
        terrain: args.terrain,
        no_pegs: args.no_pegs,
        log: args.log,
        realism: args.realism,
        controller: ControllerKind::Soft,
        policy: None,
    };
    sim::run_with(sim_args, Controller::Pil(PilConfig::new(image), policy))
}
