//! `ganglion upload`: stream a policy blob to a controller.
//!
//! ```text
//! ganglion upload policy.gnw --bus can0 --node 0
//! ganglion upload policy.gnw --bus vcan0 --lossy --candump upload.log
//! ganglion upload policy.gnw --bus mem          # to a soft controller + robot in process
//! ```
//!
//! Shows a progress bar, resumes after faults (a sender that times out is replaced by a new
//! one whose BEGIN resumes the transfer), and succeeds only when the controller reports the
//! blob's CRC-32 and version as its live policy. Prints throughput and bus share.

use std::path::PathBuf;

use anyhow::Context;
use ganglion_protocol::msg::Mode;
use ganglion_protocol::transfer::FrameKind;

use crate::bus::BusArgs;
use crate::uploader::{upload_blocking, UploadOptions};
use ganglion_bus::BusSpec;
use ganglion_rig::{node_config, Banks, RobotKind, RobotParty, Scheduler, SoftController};

/// Arguments of `ganglion upload`.
#[derive(clap::Args, Clone, Debug)]
pub struct Args {
    /// The policy blob (`.gnw`, from `ganglion export`).
    pub policy: PathBuf,
    /// Bus and capture.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Controller node number.
    #[arg(long, default_value_t = 0)]
    pub node: u8,
    /// Use CAN FD frames (64 bytes, bit-rate switch).
    #[arg(long)]
    pub fd: bool,
    /// The link loses frames: small chunks.
    #[arg(long)]
    pub lossy: bool,
    /// Bytes per chunk (default: by frame kind and `--lossy`).
    #[arg(long)]
    pub chunk: Option<u16>,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 120.0)]
    pub timeout: f64,
    /// With `--bus mem`: the robot of the in-process controller (`hexapod` or `snake`).
    #[arg(long, default_value = "hexapod")]
    pub robot: RobotKind,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Run the upload.
pub fn run(args: Args) -> anyhow::Result<()> {
    let blob =
        std::fs::read(&args.policy).with_context(|| format!("read {}", args.policy.display()))?;
    let mut open = args.bus.open()?;
    let host = open.endpoint("host")?;
    let mut opts = UploadOptions::classic(args.node);
    if args.fd {
        opts.kind = FrameKind::Fd { brs: true };
    }
    opts.lossy = args.lossy;
    opts.chunk_size = args.chunk;
    opts.progress_bar = !args.quiet;
    let timeout = (args.timeout * 1e9) as u64;
    let what = || {
        format!(
            "uploading {} to node {} on `{}`",
            args.policy.display(),
            args.node,
            args.bus.bus
        )
    };
    let report = match open.spec() {
        BusSpec::Mem { fd } => {
            // A controller and its robot in this process, on virtual time.
            if args.fd && !fd {
                anyhow::bail!("--fd needs `--bus mem-fd`");
            }
            let mem = open.mem().cloned();
            let mut banks = Banks::new();
            let mut cfg = node_config(args.robot, Mode::Learned, false);
            cfg.node = args.node;
            if args.fd {
                cfg.link = FrameKind::Fd { brs: true };
            }
            let mut ctl = SoftController::new(cfg, &mut banks, open.endpoint("controller")?);
            let mut robot = RobotParty::new(args.robot, open.endpoint("robot")?, 1);
            let mut sched = Scheduler::for_bus(&open);
            let r = upload_blocking(
                host,
                &blob,
                opts,
                &mut sched,
                mem.as_ref(),
                timeout,
                &mut [&mut ctl, &mut robot],
            );
            let st = ctl.stats();
            println!(
                "in-process controller: {} ticks, {} overruns, {} trips, {} swaps (last at tick {})",
                st.ticks, st.overruns, st.trips, st.swaps, st.last_swap_tick
            );
            if let Some(m) = &mem {
                println!("{}", m.load().table());
            }
            r.with_context(what)?.0
        }
        BusSpec::Iface(_) => {
            let mut sched = Scheduler::real_time();
            upload_blocking(host, &blob, opts, &mut sched, None, timeout, &mut [])
                .with_context(what)?
                .0
        }
    };
    println!("uploaded: {report}");
    open.flush()?;
    Ok(())
}
