//! Whole runs for `ganglion sim`: a simulated robot and the built-in open-loop driver
//! ([`ganglion_hil_sim::run::Driver`]) as two parties on the scheduler, one CSV log row per
//! control tick.
//!
//! Lockstep is the one gate: the robot is the SYNC master with no minimum period, the first
//! tick waiting for the driver's commands too, so each tick steps once every module has its
//! command and the replies are out: bit for bit repeatable, as fast as it computes.

use std::io::Write;

use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};
use ganglion_hil_sim::node::{SimClock, SimNode, SimNodeConfig};
use ganglion_hil_sim::run::{Driver, HexapodRun, Logged, RunError, SnakeRun};
use ganglion_protocol::frame::{CanBus, Id};
use ganglion_protocol::ids;
use ganglion_protocol::sensors::Sync;

use crate::sched::{Party, RigError, Scheduler};

fn bus_err(e: &dyn core::fmt::Debug) -> RunError {
    RunError::Bus(format!("{e:?}"))
}

/// The driver on its own bus endpoint, ticking on the simulator's SYNC like a controller:
/// the first tick's commands at once, then on SYNC `k` the commands for tick `k + 1`.
pub struct DriverNode<B: CanBus> {
    bus: B,
    driver: Driver,
    dt: f64,
    started: bool,
    /// Command frames sent.
    pub sent: u64,
}

impl<B: CanBus> DriverNode<B> {
    /// `driver` on `bus`, for a robot ticking every `dt` s.
    pub fn new(bus: B, driver: Driver, dt: f64) -> DriverNode<B> {
        DriverNode {
            bus,
            driver,
            dt,
            started: false,
            sent: 0,
        }
    }

    fn send_for(&mut self, now: u64, tick: u32) -> Result<(), RunError> {
        for f in self.driver.frames(f64::from(tick + 1) * self.dt)? {
            self.bus.try_send(now, &f).map_err(|e| bus_err(&e))?;
            self.sent += 1;
        }
        Ok(())
    }

    /// Take what arrived (answering SYNC with the next tick's commands; feedback and sensor
    /// frames are dropped: the driver is open loop).
    pub fn poll(&mut self, now: u64) -> Result<(), RunError> {
        if !self.started {
            self.started = true;
            self.send_for(now, 0)?;
        }
        while let Some(f) = self.bus.try_recv(now).map_err(|e| bus_err(&e))? {
            if f.id() == Id::Standard(ids::SYNC) {
                if let Ok(s) = Sync::decode(f.data()) {
                    self.send_for(now, s.tick)?;
                }
            }
        }
        Ok(())
    }
}

impl<B: CanBus> Party for DriverNode<B> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        DriverNode::poll(self, now_ns).map_err(|e| RigError::new("driver", e))
    }
    fn next_wakeup(&self, _now_ns: u64) -> Option<u64> {
        // It acts on SYNC frames only (and once at the start), and on frames its endpoint
        // holds back (a fault injector's delay).
        let start = (!self.started).then_some(0);
        [start, self.bus.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }
}

/// Longest a lockstep tick waits for the driver's commands, ns of virtual time (they come
/// within microseconds; a missing driver still lets the physics run).
const LOCKSTEP_TIMEOUT_NS: u64 = 1_000_000_000;

/// Run `world` in lockstep on a fresh in-memory bus with `driver`, `ticks` control ticks,
/// writing the CSV log to `out`; returns the node (for the final state and counters).
pub fn run_lockstep_mem<R: Logged>(
    world: R,
    driver: Driver,
    cfg: SimNodeConfig,
    ticks: u64,
    out: &mut dyn Write,
) -> Result<SimNode<MemEndpoint, R>, RunError> {
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let (sim, drv) = (bus.endpoint("sim"), bus.endpoint("driver"));
    LockstepRun::with_driver(&bus, sim, drv, world, driver, cfg).run(ticks, out)
}

/// A lockstep run built and ready: the node (the SYNC master through the one gate) and the
/// party that commands the robot (the open-loop driver, the soft controller, the emulated
/// board of `ganglion pil`) on the scheduler. [`LockstepRun::tick`] runs one control tick;
/// the whole-run functions, `sim`, `pil` and the simulator bench all step it.
pub struct LockstepRun<B: CanBus, C: Party, R: Logged> {
    /// The simulated robot.
    pub node: SimNode<B, R>,
    /// What commands it.
    pub controller: C,
    sched: Scheduler,
    logged: u64,
    observer: Option<TickObserver<R>>,
}

/// Called after each control tick with its number (1-based) and the robot, beside the CSV
/// row (e.g. a recording: `ganglion sim --mcap`).
pub type TickObserver<R> = Box<dyn FnMut(u64, &R) + Send>;

impl<B: CanBus, D: CanBus, R: Logged> LockstepRun<B, DriverNode<D>, R> {
    /// `world` behind `node_bus`, `driver` behind `driver_bus`, both endpoints of `bus`
    /// (possibly wrapped); `cfg.clock` is replaced by the lockstep gate. The driver commands
    /// tick 0 unprompted, so the first SYNC waits for it too.
    pub fn with_driver(
        bus: &MemBus,
        node_bus: B,
        driver_bus: D,
        world: R,
        driver: Driver,
        cfg: SimNodeConfig,
    ) -> Self {
        let dt = world.dt();
        let mut run = LockstepRun::new(
            bus,
            node_bus,
            DriverNode::new(driver_bus, driver, dt),
            world,
            cfg,
        );
        run.node.gate_mut().set_first_waits(true);
        run
    }
}

impl<B: CanBus, C: Party, R: Logged> LockstepRun<B, C, R> {
    /// `world` behind `node_bus` (an endpoint of `bus`, possibly wrapped) and `controller`
    /// on its own endpoint of `bus`; `cfg.clock` is replaced by the lockstep gate. A
    /// controller ticking on SYNC gets the first SYNC at once.
    pub fn new(bus: &MemBus, node_bus: B, controller: C, world: R, cfg: SimNodeConfig) -> Self {
        let cfg = SimNodeConfig {
            clock: SimClock::Gated {
                timeout_ns: LOCKSTEP_TIMEOUT_NS,
                min_period_ns: 0,
            },
            ..cfg
        };
        LockstepRun {
            node: SimNode::new(node_bus, world, cfg),
            controller,
            sched: Scheduler::virtual_time(bus.clone()),
            logged: 0,
            observer: None,
        }
    }

    /// Call `f` (if any) after every tick, beside the CSV row.
    pub fn observe(mut self, f: Option<TickObserver<R>>) -> Self {
        self.observer = f;
        self
    }

    /// Write the CSV header, run `ticks` ticks writing a row each, and hand back the node
    /// (for the final state and counters).
    pub fn run(self, ticks: u64, out: &mut dyn Write) -> Result<SimNode<B, R>, RunError> {
        Ok(self.run_both(ticks, out)?.0)
    }

    /// [`Self::run`], handing back the controller too.
    pub fn run_both(
        mut self,
        ticks: u64,
        out: &mut dyn Write,
    ) -> Result<(SimNode<B, R>, C), RunError> {
        writeln!(out, "{}", self.node.robot().log_header())?;
        for _ in 0..ticks {
            self.tick(out)?;
        }
        Ok((self.node, self.controller))
    }

    /// Run until the physics stepped once more, then write its CSV row to `out`.
    pub fn tick(&mut self, out: &mut dyn Write) -> Result<(), RunError> {
        let target = self.logged + 1;
        while u64::from(self.node.ticks()) < target {
            self.sched
                .step(
                    &mut [&mut self.controller as &mut dyn Party, &mut self.node],
                    u64::MAX,
                )
                .map_err(|e| bus_err(&e))?;
        }
        self.logged = target;
        self.node.robot().log_row(target, out)?;
        if let Some(f) = self.observer.as_mut() {
            f(target, self.node.robot());
        }
        Ok(())
    }
}

/// Run the snake on an in-memory bus in lockstep with the built-in serpenoid driver,
/// writing the CSV log to `out`. Returns the final mocap position.
pub fn run_snake_mem(spec: &SnakeRun, out: &mut dyn Write) -> Result<[f64; 3], RunError> {
    let cfg = SimNodeConfig {
        seed: spec.seed,
        ..SimNodeConfig::default()
    };
    let node = run_lockstep_mem(spec.world(), spec.driver(), cfg, spec.ticks(), out)?;
    Ok(node.robot().mocap())
}

/// Run the hexapod standing (see [`HexapodRun`]), logging to `out`; returns the final body
/// position.
pub fn run_hexapod_mem(spec: &HexapodRun, out: &mut dyn Write) -> Result<[f64; 3], RunError> {
    let cfg = SimNodeConfig {
        seed: spec.seed,
        ..SimNodeConfig::default()
    };
    let node = run_lockstep_mem(spec.world(), spec.driver(), cfg, spec.ticks(), out)?;
    Ok(node.robot().body_position().map(f64::from))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_hil_sim::snake::SnakeParams;
    use ganglion_protocol::actuator::Command;

    #[test]
    fn two_runs_give_identical_logs() {
        let spec = SnakeRun {
            seconds: 2.0,
            seed: 11,
            params: SnakeParams {
                torque_noise: 0.05,
                ..SnakeParams::default()
            },
            ..SnakeRun::default()
        };
        let mut a = Vec::new();
        let mut b = Vec::new();
        run_snake_mem(&spec, &mut a).unwrap();
        run_snake_mem(&spec, &mut b).unwrap();
        assert_eq!(a, b);
        let text = String::from_utf8(a).unwrap();
        assert_eq!(text.lines().count(), 1 + 102);
        assert!(
            text.starts_with("step,current_time_s,currentpos_x,currentpos_y,currentpos_z,angle_0")
        );
        let mut c = Vec::new();
        run_snake_mem(&SnakeRun { seed: 12, ..spec }, &mut c).unwrap();
        assert_ne!(text.as_bytes(), &c[..]);
    }

    /// The driver over the bus gives the world the same commands, one tick ahead, as the
    /// serpenoid fed in process.
    #[test]
    fn driver_run_matches_the_gait_in_process() {
        let spec = SnakeRun {
            seconds: 1.0,
            seed: 2,
            ..SnakeRun::default()
        };
        let node = run_lockstep_mem(
            spec.world(),
            spec.driver(),
            SimNodeConfig::default(),
            spec.ticks(),
            &mut std::io::sink(),
        )
        .unwrap();
        let mut w = spec.world();
        let l = spec.params.desc.limits;
        for k in 0..spec.ticks() {
            let c = spec
                .gait
                .commands((k + 1) as f64 * spec.params.dt)
                .map(|c| Command::decode(&c.encode(&l), &l).unwrap());
            w.step_with(&c);
        }
        assert_eq!(node.robot().joint_angles(), w.joint_angles());
        assert_eq!(node.stats().commands, 16 * spec.ticks());
        assert_eq!(node.stats().replies, 16 * spec.ticks());
    }

    #[test]
    fn hexapod_logs_are_identical_and_it_stands() {
        let spec = HexapodRun {
            seconds: 1.0,
            ..HexapodRun::default()
        };
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let end = run_hexapod_mem(&spec, &mut a).unwrap();
        run_hexapod_mem(&spec, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(end[2] > 0.15, "standing at {end:?}");
        assert_eq!(String::from_utf8(a).unwrap().lines().count(), 1 + 50);
    }
}
