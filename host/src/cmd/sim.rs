//! `ganglion sim`: run a simulated robot on a bus.
//!
//! ```text
//! ganglion sim snake --seed 3 --seconds 10 --log run.csv          # in-memory bus, lockstep
//! ganglion sim hexapod --terrain slope:10 --realtime               # in-memory bus, wall clock
//! ganglion sim hexapod --bus vcan0                                 # gated lockstep: waits for
//! ganglion controller --robot hexapod --bus vcan0 --lockstep       #   this controller's commands
//! ganglion sim snake --bus vcan0 --realtime --open-loop --candump run.log
//! ```
//!
//! With `--bus mem` (and with `--open-loop` on an interface) a built-in open-loop driver
//! sends the nominal serpenoid or the hexapod's standing pose as MIT frames on every SYNC,
//! so the command moves the robot for real. On an interface without `--open-loop` a
//! controller is expected on the bus.
//!
//! Clocks: lockstep on `--bus mem` runs on the bus's virtual time (bit-for-bit repeatable
//! logs); lockstep on an interface is hil-sim's gated clock (the next SYNC goes out when the
//! controller's commands for every module are in, or after `--gate-timeout-ms`); `--realtime`
//! ticks on absolute wall-clock deadlines, sleeping until the next one.

use std::io::Write;

use anyhow::{bail, Context};
use ganglion_hil_sim::hexapod::{HexapodParams, HexapodWorld, Terrain};
use ganglion_hil_sim::node::{SimClock, SimNode, SimNodeConfig, SimRobot};
use ganglion_hil_sim::run::{HexapodRun, Logged, RunSpec, SnakeRun};
use ganglion_hil_sim::snake::{PegArrayParams, SnakeParams, SnakeWorld};
use ganglion_protocol::msg::Mode;
use ganglion_rig::run::{DriverNode, LockstepRun, TickObserver};
use ganglion_rig::{node_config, Banks, Party, RigError, RobotKind, Scheduler, SoftController};

use crate::bus::BusArgs;
use crate::record::{Backpressure, Record, RecordTx, Recorder};
use ganglion_bus::{BusSpec, Endpoint, OpenBus};

/// Arguments of `ganglion sim`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which robot.
    pub robot: RobotKind,
    /// Bus (`mem` or a SocketCAN interface) and capture (`--candump FILE`).
    #[command(flatten)]
    pub bus: BusArgs,
    /// The simulator is the SYNC master and runs as fast as the controller (default): on
    /// `--bus mem` on virtual time, on an interface gated by the controller's commands.
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Run on the wall clock (one tick per control period, absolute deadlines).
    #[arg(long)]
    pub realtime: bool,
    /// On an interface, also run the built-in open-loop driver (on its own socket) instead
    /// of waiting for a controller (always on with `--bus mem`).
    #[arg(long)]
    pub open_loop: bool,
    /// Lockstep on an interface: longest wait for the controller's commands of a tick, ms
    /// (default 500: generous, so a slow or emulated controller never loses a tick).
    #[arg(long)]
    pub gate_timeout_ms: Option<f64>,
    /// Lockstep on an interface: shortest time between two ticks, ms (default 0: as fast as
    /// the controller answers; the control period keeps real time).
    #[arg(long)]
    pub min_period_ms: Option<f64>,
    /// Seed of terrain, pegs and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulated time, s.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Terrain: flat, slope:DEG (within ±30), rocks or rocks:AMPLITUDE_M (the planar snake:
    /// flat or rocks, both the peg array unless `--no-pegs`).
    #[arg(long, default_value = "flat")]
    pub terrain: String,
    /// Open ground for the snake instead of the peg array.
    #[arg(long)]
    pub no_pegs: bool,
    /// Write one CSV row per control tick here.
    #[arg(long)]
    pub log: Option<std::path::PathBuf>,
    /// Record the run to this MCAP file, for Foxglove: the robot in 3D with its ground or
    /// pegs, its pose, joints and contacts, the command's summary and (on `--bus mem`) every
    /// CAN frame. Written by its own thread, off the tick path.
    #[arg(long)]
    pub mcap: Option<std::path::PathBuf>,
    /// The hexapod's realism (default: the realistic robot; the snake has none of these).
    #[command(flatten)]
    pub realism: super::realism::RealismArgs,
    /// What commands the robot in lockstep on `--bus mem`: the built-in open-loop driver
    /// (default), or `soft`, the firmware's controller node as a Linux library (the same
    /// run `ganglion pil` makes with the compiled image, for the identity check).
    #[arg(long, value_enum, default_value_t = ControllerKind::OpenLoop)]
    pub controller: ControllerKind,
    /// With `--controller soft`: a policy blob (`.gnw`) in its bank as if flashed, run in
    /// learned mode (a blob that does not fit the robot boots the baseline gait).
    #[arg(long, requires = "controller")]
    pub policy: Option<std::path::PathBuf>,
}

/// `--controller`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerKind {
    /// The built-in open-loop driver (nominal serpenoid, standing pose).
    OpenLoop,
    /// The firmware's controller node on Linux, ticking on the simulator's SYNC.
    Soft,
}

/// What commands the robot in a lockstep run on the in-memory bus.
pub(crate) enum Controller {
    /// The built-in driver.
    OpenLoop,
    /// The soft controller with this blob (if any) as if flashed.
    Soft(Option<Vec<u8>>),
    /// The compiled image under QEMU with this blob (if any) in its flash slot.
    Pil(ganglion_rig::pil::PilConfig, Option<Vec<u8>>),
}

/// How the run keeps time.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Pace {
    /// Lockstep on the in-memory bus's virtual time.
    Virtual,
    /// hil-sim's gated clock on the wall clock.
    Gated { timeout_ns: u64, min_period_ns: u64 },
    /// One tick per period on absolute wall-clock deadlines.
    Deadlines,
}

fn ms_to_ns(name: &str, ms: f64) -> anyhow::Result<u64> {
    if !(0.0..=3.6e6).contains(&ms) {
        bail!("--{name} {ms}: expected a duration in ms between 0 and 3600000");
    }
    Ok((ms * 1e6).round() as u64)
}

/// Run `ganglion sim`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let controller = match args.controller {
        ControllerKind::OpenLoop if args.policy.is_some() => {
            bail!("--policy needs --controller soft (the open-loop driver runs no policy)")
        }
        ControllerKind::OpenLoop => Controller::OpenLoop,
        ControllerKind::Soft => Controller::Soft(read_policy(args.policy.as_deref())?),
    };
    run_with(args, controller)
}

/// A policy file's bytes, with its name in the error.
pub(crate) fn read_policy(path: Option<&std::path::Path>) -> anyhow::Result<Option<Vec<u8>>> {
    path.map(|p| std::fs::read(p).with_context(|| format!("reading the policy {}", p.display())))
        .transpose()
}

/// `ganglion sim` with `controller` commanding the robot (`ganglion pil` runs this with the
/// image).
pub(crate) fn run_with(args: Args, controller: Controller) -> anyhow::Result<()> {
    if !args.seconds.is_finite() || args.seconds <= 0.0 || args.seconds > 1e6 {
        bail!(
            "--seconds {}: expected a simulated time in seconds, > 0",
            args.seconds
        );
    }
    let spec = BusSpec::parse(&args.bus.bus);
    let on_iface = matches!(spec, BusSpec::Iface(_));
    let pace = match (on_iface, args.realtime) {
        (_, true) => Pace::Deadlines,
        (false, false) => Pace::Virtual,
        (true, false) => Pace::Gated {
            timeout_ns: ms_to_ns("gate-timeout-ms", args.gate_timeout_ms.unwrap_or(500.0))?,
            min_period_ns: ms_to_ns("min-period-ms", args.min_period_ms.unwrap_or(0.0))?,
        },
    };
    if !matches!(pace, Pace::Gated { .. })
        && (args.gate_timeout_ms.is_some() || args.min_period_ms.is_some())
    {
        bail!("--gate-timeout-ms and --min-period-ms apply to lockstep on an interface only");
    }
    if let Pace::Gated { timeout_ns: 0, .. } = pace {
        bail!("--gate-timeout-ms 0: the gate needs time to wait for the controller");
    }
    let driver_on = (!on_iface || args.open_loop) && matches!(controller, Controller::OpenLoop);
    if !matches!(controller, Controller::OpenLoop) && (pace != Pace::Virtual || args.open_loop) {
        bail!("a controller in the loop (--controller soft, ganglion pil) runs in lockstep on --bus mem only");
    }
    let mut open = args.bus.open()?;
    // On virtual time the run waits for the writer (nothing lost); on the wall clock it
    // never does (what does not fit is counted).
    let recorder = match &args.mcap {
        Some(p) => Some(Recorder::create(
            p,
            if pace == Pace::Virtual {
                Backpressure::Block
            } else {
                Backpressure::Drop
            },
        )?),
        None => None,
    };
    if let (Some(rec), Some(mem)) = (&recorder, open.mem()) {
        let tx = rec.tx();
        mem.add_tap(Box::new(move |d| {
            tx.record(Record::Frame {
                t_ns: d.done_ns,
                frame: d.frame,
            })
        }));
    }
    let rec = recorder.as_ref().map(Recorder::tx);
    let log_name = args.log.as_ref().map(|p| p.display().to_string());
    let mut log = open_log(&args.log)?;
    let line = match args.robot {
        RobotKind::Hexapod => {
            if args.no_pegs {
                bail!("--no-pegs applies to the snake only");
            }
            let terrain: Terrain = args
                .terrain
                .parse()
                .map_err(|e| anyhow::anyhow!("--terrain: {e}"))?;
            let realism = args
                .realism
                .apply(&crate::train::config::RealismConfig::default());
            let run = HexapodRun {
                params: HexapodParams {
                    terrain,
                    terrain_seed: args.seed,
                    realism: realism.world(),
                    ..HexapodParams::default()
                },
                seed: args.seed,
                seconds: args.seconds,
                ..HexapodRun::default()
            };
            let (node, stats) = run_on(
                &mut open,
                &run,
                driver_on,
                pace,
                &controller,
                args.robot,
                &mut *log,
                rec.as_ref(),
            )?;
            let w: &HexapodWorld = node.robot();
            let p = w.body_position();
            let (r, pi) = w.roll_pitch();
            format!(
                "hexapod, {:.2} s, seed {}, {}: body at ({:.4}, {:.4}, {:.4}) m, roll {:.2} pitch {:.2} deg; {}",
                w.time(),
                args.seed,
                args.terrain,
                p[0],
                p[1],
                p[2],
                r.to_degrees(),
                pi.to_degrees(),
                stats.describe(&node)
            )
        }
        RobotKind::Snake => {
            let r = &args.realism;
            if r.clean || r.noise.is_some() || r.latency.is_some() || r.randomize.is_some() {
                bail!("--noise, --latency, --randomize and --clean apply to the hexapod only (the snake's realism is issue #14)");
            }
            // The planar snake's ground is the peg array: flat or plain rocks name it.
            let terrain: Terrain = args
                .terrain
                .parse()
                .map_err(|e| anyhow::anyhow!("--terrain: {e}"))?;
            let plain_rocks = Terrain::Rocks {
                amplitude: Terrain::ROCKS_AMPLITUDE,
            };
            if terrain != Terrain::Flat && terrain != plain_rocks {
                bail!(
                    "--terrain {}: the planar snake takes flat or rocks (both the peg array unless --no-pegs)",
                    args.terrain
                );
            }
            let run = SnakeRun {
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
            let (node, stats) = run_on(
                &mut open,
                &run,
                driver_on,
                pace,
                &controller,
                args.robot,
                &mut *log,
                rec.as_ref(),
            )?;
            let w: &SnakeWorld = node.robot();
            let m = w.mocap();
            format!(
                "snake, {:.2} s, seed {}: centroid moved to ({:.4}, {:.4}) m; {}",
                w.time(),
                args.seed,
                m[0],
                m[1],
                stats.describe(&node)
            )
        }
    };
    log.flush()
        .with_context(|| format!("writing {}", log_name.as_deref().unwrap_or("the log")))?;
    println!("{line}");
    open.flush()?;
    if open.logged_lines() > 0 {
        println!("candump: {} frames logged", open.logged_lines());
    }
    if let (Some(r), Some(rx), Some(path)) = (recorder, rec, &args.mcap) {
        rx.record(Record::Log {
            t_ns: (args.seconds * 1e9).round() as u64,
            level: 2,
            message: line,
        });
        let st = r.finish()?;
        println!("mcap: {}: {st}", path.display());
    }
    Ok(())
}

fn open_log(path: &Option<std::path::PathBuf>) -> anyhow::Result<Box<dyn Write>> {
    Ok(match path {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            Box::new(std::io::BufWriter::new(file))
        }
        None => Box::new(std::io::sink()),
    })
}

/// What a wall-clock run measured.
#[derive(Clone, Debug, Default)]
struct WallStats {
    /// Wall time, s (0 on virtual time).
    wall_s: f64,
    /// Deadline pacing: worst lateness of a tick, ns.
    max_late_ns: u64,
    /// Deadline pacing: times the run fell more than 4 periods behind and restarted its
    /// deadlines from now (the skipped time is not simulated).
    resyncs: u64,
    /// Clock name.
    clock: &'static str,
    /// What the controller in the loop reported (soft controller, emulated board).
    controller: Option<String>,
}

impl WallStats {
    fn describe<R: Logged>(&self, node: &SimNode<Endpoint, R>) -> String {
        let st = node.stats();
        let mut s = format!(
            "{} ticks ({}), {} commands, {} replies",
            st.ticks, self.clock, st.commands, st.replies
        );
        if self.clock == "gated lockstep" {
            s.push_str(&format!(", {} gate timeouts", st.gate_timeouts));
        }
        if self.wall_s > 0.0 {
            let sim_s = st.ticks as f64 * node.robot().dt();
            s.push_str(&format!(
                "; wall {:.2} s ({:.2}x real time)",
                self.wall_s,
                sim_s / self.wall_s
            ));
        }
        if self.clock == "real time" {
            s.push_str(&format!(
                ", worst tick lateness {:.2} ms, {} resyncs",
                self.max_late_ns as f64 / 1e6,
                self.resyncs
            ));
        }
        if let Some(c) = &self.controller {
            s.push('\n');
            s.push_str(c);
        }
        s
    }
}

/// Put `world` on the opened bus and run `ticks` control ticks at `pace`, with the open-loop
/// driver if given, logging one row per tick.
#[allow(clippy::too_many_arguments)]
fn run_on<S: RunSpec>(
    open: &mut OpenBus,
    spec: &S,
    driver_on: bool,
    pace: Pace,
    controller: &Controller,
    robot: RobotKind,
    out: &mut dyn Write,
    rec: Option<&RecordTx>,
) -> anyhow::Result<(SimNode<Endpoint, S::World>, WallStats)>
where
    S::World: 'static,
{
    let (world, seed, ticks) = (spec.world(), spec.seed(), spec.ticks());
    // The recording: the ground and pegs once, the robot after every tick.
    let observer = rec.map(|r| {
        r.record(Record::Scene {
            t_ns: 0,
            shapes: world.scene(),
        });
        robot_observer::<S::World>(r.clone())
    });
    let driver = driver_on.then(|| spec.driver());
    let mut cfg = SimNodeConfig {
        seed,
        ..SimNodeConfig::default()
    };
    if let Pace::Gated {
        timeout_ns,
        min_period_ns,
    } = pace
    {
        cfg.clock = SimClock::Gated {
            timeout_ns,
            min_period_ns,
        };
    }
    let dt = world.dt();
    if let Pace::Virtual = pace {
        let Some(mem) = open.mem().cloned() else {
            bail!("lockstep on virtual time needs the in-memory bus");
        };
        let clock = "lockstep, virtual time";
        // The node and the controller are endpoints of the opened bus, so a --candump tap
        // sees their traffic; the run is the library's, bit for bit.
        let sim = open.endpoint("sim")?;
        let (node, note) =
            match controller {
                Controller::OpenLoop => {
                    let Some(driver) = driver else {
                        bail!("lockstep on the in-memory bus needs the built-in driver");
                    };
                    let drv = open.endpoint("driver")?;
                    let node = LockstepRun::with_driver(&mem, sim, drv, world, driver, cfg)
                        .observe(observer)
                        .run(ticks, out)?;
                    (node, None)
                }
                Controller::Soft(policy) => {
                    let ncfg = soft_config(robot, policy.is_some());
                    let mut banks = soft_banks(policy.as_deref());
                    let ctl = SoftController::new(ncfg, &mut banks, open.endpoint("controller")?);
                    let (node, ctl) = LockstepRun::new(&mem, sim, ctl, world, cfg)
                        .observe(observer)
                        .run_both(ticks, out)?;
                    let st = ctl.stats();
                    let note =
                        format!(
                    "soft controller: {} ticks, {} overruns, {} watchdog trips, live policy {}",
                    st.ticks,
                    st.overruns,
                    st.trips,
                    if ctl.node().live_policy().is_some() { "yes" } else { "none (baseline gait)" }
                );
                    (node, Some(note))
                }
                Controller::Pil(pil, policy) => {
                    let ncfg = soft_config(robot, policy.is_some());
                    let ep = open.endpoint("controller")?;
                    let ctl =
                        ganglion_rig::pil::PilController::start(pil, &ncfg, policy.as_deref(), ep)?;
                    let (node, ctl) = LockstepRun::new(&mem, sim, ctl, world, cfg)
                        .observe(observer)
                        .run_both(ticks, out)?;
                    let note = pil_note(&ctl, ticks as f64 * dt);
                    let printed = ctl.finish()?;
                    (node, Some(format!("{}{note}", printed)))
                }
            };
        return Ok((
            node,
            WallStats {
                clock,
                controller: note,
                ..WallStats::default()
            },
        ));
    }
    // On an interface open every socket before any frame is sent.
    let sim_bus = open.endpoint("sim")?;
    let mut drv = match driver {
        Some(d) => Some(DriverNode::new(open.endpoint("driver")?, d, dt)),
        None => None,
    };
    writeln!(out, "{}", world.log_header())?;
    if pace == Pace::Deadlines {
        // The robot keeps its own absolute deadlines (catching up at most 4 late ticks).
        cfg.clock = SimClock::RealTime;
    }
    let node = SimNode::new(sim_bus, world, cfg);
    let period = (dt * 1e9).round() as u64;
    let mut sim = LoggedSim {
        node,
        out,
        observer,
        period,
        max_late_ns: 0,
        resyncs: 0,
        error: None,
    };
    let mut sched = Scheduler::real_time_on(open.mem().cloned());
    let t0 = std::time::Instant::now();
    while u64::from(sim.node.ticks()) < ticks {
        match drv.as_mut() {
            Some(d) => sched.step(&mut [d as &mut dyn Party, &mut sim], u64::MAX)?,
            None => sched.step(&mut [&mut sim as &mut dyn Party], u64::MAX)?,
        };
        if let Some(e) = sim.error.take() {
            return Err(e.into());
        }
    }
    // Let the last replies and SYNC out.
    let end = sched.now() + 1_000_000;
    while sim.node.next_wakeup(sched.now()).is_some_and(|w| w <= end) && sched.now() < end {
        sched.step(&mut [&mut sim.node as &mut dyn Party], end)?;
    }
    let stats = WallStats {
        clock: if pace == Pace::Deadlines {
            "real time"
        } else {
            "gated lockstep"
        },
        wall_s: t0.elapsed().as_secs_f64(),
        max_late_ns: sim.max_late_ns,
        resyncs: sim.resyncs,
        controller: None,
    };
    Ok((sim.node, stats))
}

/// After each tick: the robot's snapshot to the recording, stamped with its simulated time.
fn robot_observer<R: Logged + 'static>(r: RecordTx) -> TickObserver<R> {
    Box::new(move |_, w: &R| {
        let snap = w.snapshot();
        r.record(Record::Robot {
            t_ns: (snap.time_s * 1e9).round() as u64,
            snap: Box::new(snap),
        })
    })
}

/// The node settings of a controller in the loop: SYNC ticks, learned mode with a policy.
fn soft_config(robot: RobotKind, policy: bool) -> ganglion_firmware::node::NodeConfig {
    let mode = if policy {
        Mode::Learned
    } else {
        Mode::Baseline
    };
    node_config(robot, mode, true)
}

/// The soft controller's banks: `policy` in bank A as if flashed, or (a blob that does not
/// load) empty, which boots the baseline gait as the board does.
fn soft_banks(policy: Option<&[u8]>) -> Banks {
    match policy {
        Some(p) => Banks::with_policy(p).unwrap_or_else(|e| {
            eprintln!("sim: the policy does not load ({e}); the controller runs the baseline gait");
            Banks::new()
        }),
        None => Banks::new(),
    }
}

/// The emulated board's figures: instructions per tick against the budget at 480 MHz, and
/// what the SLCAN line carried per second of simulated time.
fn pil_note<B: ganglion_protocol::frame::CanBus>(
    ctl: &ganglion_rig::pil::PilController<B>,
    sim_s: f64,
) -> String {
    let (p50, p99, max) = ctl.cost().percentiles();
    let s = ctl.serial();
    let per_s = |b: u64| b as f64 / sim_s.max(1e-9);
    format!(
        "image: {} ticks; instructions per tick p50 {p50} p99 {p99} max {max}; \
         SLCAN {:.1} kB/s to the image, {:.1} kB/s from it ({:.2} Mbit/s at 10 bits a byte), {} round trips",
        ctl.ticks(),
        per_s(s.to_image) / 1e3,
        per_s(s.from_image) / 1e3,
        per_s(s.from_image) * 10.0 / 1e6,
        s.polls
    )
}

/// The simulated robot as a party that logs a row per tick and records, on its own
/// deadlines, how late each tick ran.
struct LoggedSim<'o, R: Logged> {
    node: SimNode<Endpoint, R>,
    out: &'o mut dyn Write,
    observer: Option<TickObserver<R>>,
    period: u64,
    max_late_ns: u64,
    resyncs: u64,
    error: Option<std::io::Error>,
}

impl<R: Logged> Party for LoggedSim<'_, R> {
    fn poll(&mut self, now: u64) -> Result<(), RigError> {
        let before = self.node.ticks();
        let due = self.node.next_tick_ns();
        self.node
            .poll(now)
            .map_err(|e| RigError::new("simulator", e))?;
        for k in before..self.node.ticks() {
            let late = now.saturating_sub(due + u64::from(k - before) * self.period);
            self.max_late_ns = self.max_late_ns.max(late);
            if late > 4 * self.period {
                self.resyncs += 1;
            }
            if let Err(e) = self.node.robot().log_row(u64::from(k) + 1, self.out) {
                self.error.get_or_insert(e);
            }
            if let Some(f) = self.observer.as_mut() {
                f(u64::from(k) + 1, self.node.robot());
            }
        }
        Ok(())
    }
    fn next_wakeup(&self, now: u64) -> Option<u64> {
        self.node.next_wakeup(now)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    fn args(line: &str) -> Args {
        Cli::try_parse_from(std::iter::once("sim").chain(line.split_whitespace()))
            .unwrap()
            .args
    }

    #[test]
    fn same_seed_same_log_file() {
        let dir = std::env::temp_dir().join(format!("ganglion-sim-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b, c) = (dir.join("a.csv"), dir.join("b.csv"), dir.join("c.csv"));
        for (p, seed) in [(&a, 4), (&b, 4), (&c, 5)] {
            run(args(&format!(
                "snake --seconds 1 --seed {seed} --log {}",
                p.display()
            )))
            .unwrap();
        }
        let (ta, tb, tc) = (
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            std::fs::read(&c).unwrap(),
        );
        assert_eq!(ta, tb);
        assert_ne!(ta, tc);
        assert_eq!(String::from_utf8(ta).unwrap().lines().count(), 1 + 51);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn realtime_on_the_mem_bus_keeps_the_wall_clock() {
        let dir = std::env::temp_dir().join(format!("ganglion-simrt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rt.csv");
        let t0 = std::time::Instant::now();
        run(args(&format!(
            "hexapod --realtime --seconds 0.2 --log {}",
            p.display()
        )))
        .unwrap();
        // 10 ticks of 20 ms on absolute deadlines: the last at 200 ms.
        assert!(t0.elapsed().as_secs_f64() >= 0.2);
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 1 + 10);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_input_is_one_clear_line() {
        for (line, want) in [
            ("snake --seconds 0", "--seconds 0"),
            ("snake --terrain slope:5", "planar snake"),
            (
                "hexapod --terrain hills",
                "expected flat, slope:DEG or rocks",
            ),
            ("hexapod --terrain slope:80", "within ±30"),
            ("hexapod --no-pegs", "snake only"),
            ("snake --noise 1", "hexapod only"),
            ("snake --gate-timeout-ms 10", "interface only"),
            ("snake --bus gnglnnope0", "gnglnnope0"),
        ] {
            let e = run(args(line)).unwrap_err();
            let msg = format!("{e:#}");
            assert!(msg.contains(want), "{line}: {msg}");
            assert!(!msg.contains('\n'), "{line}: {msg}");
        }
    }
}
