//! `ganglion pil`: processor in the loop. The compiled Cortex-M7 controller image
//! (`firmware/boards/qemu-mps2`, bin `pil`) boots under `qemu-system-arm` (mps2-an500, with
//! `-icount shift=1`: 2 ns of emulated time per instruction), speaks SLCAN in Ethernet frames
//! (`--link eth`, the default) or on its UART (`--link uart`, a byte per trip through QEMU:
//! 6 to 20 times slower here), and drives the simulated robot on the bus.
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
//! Two ways to run:
//! - `--bus mem` (lockstep): the bus's virtual time, the simulator in this process as the
//!   SYNC master, the image answering each poll before time moves on (`sim`'s `--seed`,
//!   `--terrain`, `--log`).
//! - `--bus IFACE` (real time): the image runs its own main loop (the STM32 image's
//!   `board::run`), ticking on the SYNC of whatever simulator or robot is on the interface,
//!   and this process bridges its SLCAN line to the interface for `--seconds` of wall time:
//!
//! ```text
//! ganglion sim hexapod --bus vcan0 --seconds 20 &        # the gated simulator (SYNC master)
//! ganglion pil --robot hexapod --bus vcan0 --seconds 30  # the image, bridged by us
//! ```
//!
//!   Linux's own `slcand` can be the bridge instead: boot the image with its UART on a
//!   pseudo-terminal and attach it (README.md, "The emulated board on a Linux CAN bus").

use std::path::PathBuf;

use anyhow::bail;
use ganglion_bus::BusSpec;
use ganglion_protocol::msg::Mode;
use ganglion_rig::pil::{build_image, ImageLink, PilBridge, PilConfig};
use ganglion_rig::{node_config, Party, RobotKind, Scheduler};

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
    /// The public key (`ganglion keygen`'s NAME.pub), provisioned in the
    /// boot block's key record policies must be signed with: the
    /// image then runs only signed blobs, uploaded or flashed.
    #[arg(long)]
    pub key: Option<PathBuf>,
    /// Lockstep with the simulator on the bus's virtual time (what `--bus mem` runs; on an
    /// interface the image runs in real time).
    #[arg(long)]
    pub lockstep: bool,
    /// Simulated time, s (on an interface: wall time the bridge runs).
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
    /// With `--bus mem`: record the run to this MCAP file (as `ganglion sim --mcap`).
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// The hexapod's realism (default: the realistic robot).
    #[command(flatten)]
    pub realism: super::realism::RealismArgs,
    /// The `pil` ELF to boot (default: build it in this repository).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// The board's link to this process: `eth` (SLCAN in Ethernet frames, a frame per trip
    /// through QEMU) or `uart` (a byte per trip; what Linux's `slcand` attaches to).
    #[arg(long, default_value = "eth")]
    pub link: ImageLink,
}

/// Run `ganglion pil`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let image = match &args.image {
        Some(p) => p.clone(),
        None => {
            eprintln!("pil: building the firmware image (cargo build --release --bin pil in firmware/boards/qemu-mps2)");
            build_image()?
        }
    };
    let policy = sim::read_policy(args.policy.as_deref())?;
    if !matches!(BusSpec::parse(&args.bus.bus), BusSpec::Mem { .. }) {
        if args.mcap.is_some() {
            anyhow::bail!("--mcap records a run on --bus mem (on an interface, record with `ganglion sim --mcap`)");
        }
        return bridge(&args, image, policy);
    }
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
        mcap: args.mcap,
        realism: args.realism,
        controller: ControllerKind::Soft,
        policy: None,
    };
    let cfg = PilConfig {
        link: args.link,
        ..PilConfig::new(image)
    };
    sim::run_with(sim_args, Controller::Pil(cfg, policy))
}

/// Real time on an interface: the image on its own loop, ticking on the bus's SYNC, bridged
/// to the interface for `--seconds` of wall time.
fn bridge(args: &Args, image: PathBuf, policy: Option<Vec<u8>>) -> anyhow::Result<()> {
    if args.lockstep {
        bail!("--lockstep: on an interface the image runs in real time, ticking on the bus's SYNC (the simulator's gated lockstep keeps the tick rate)");
    }
    if args.log.is_some() || args.terrain != "flat" || args.no_pegs || args.seed != 0 {
        bail!("--log, --terrain, --no-pegs and --seed belong to the simulator; on an interface run it as its own process (ganglion sim ROBOT --bus IFACE)");
    }
    if !args.seconds.is_finite() || args.seconds <= 0.0 {
        bail!(
            "--seconds {}: expected a wall time in seconds, > 0",
            args.seconds
        );
    }
    let mut open = args.bus.open()?;
    let mode = if policy.is_some() {
        Mode::Learned
    } else {
        Mode::Baseline
    };
    let mut cfg = node_config(args.robot, mode, true);
    cfg.policy_key = args
        .key
        .as_deref()
        .map(crate::signing::read_public)
        .transpose()?;
    let mut bridge = PilBridge::start(
        &PilConfig {
            link: args.link,
            ..PilConfig::new(image)
        },
        &cfg,
        policy.as_deref(),
        open.endpoint("pil")?,
    )?;
    println!(
        "pil: the {} image on {} (SYNC ticks), bridged over its {} for {} s",
        args.robot, args.bus.bus, args.link, args.seconds
    );
    let mut sched = Scheduler::real_time();
    let until = (args.seconds * 1e9) as u64;
    while sched.now() < until {
        sched.step(&mut [&mut bridge as &mut dyn Party], until)?;
    }
    let (link, serial, (eth_lost, _)) = (bridge.link(), bridge.serial(), bridge.frame_losses());
    print!("{}", bridge.finish());
    println!(
        "pil: {} frames from the bus to the image, {} from the image to the bus ({} lost); SLCAN {} B in, {} B out; {} Ethernet frames from the image lost",
        link.rx_frames, link.tx_frames, link.tx_lost, serial.to_image, serial.from_image, eth_lost
    );
    open.flush()?;
    Ok(())
}
