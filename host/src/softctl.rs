//! The soft controller: the firmware's controller node ([`Node`]) on Linux, on any
//! [`CanBus`], and the clock that drives it and the other parties of a run.
//!
//! ```text
//!  Clock::advance(next_wakeup) ─> now ─┬─> SoftController::step(now)   (bus rx -> node -> bus tx)
//!   (virtual: MemBus time;             ├─> robot party poll(now)       (simulator / modules)
//!    real time: absolute deadlines)    └─> host party poll(now)        (uploader, telemetry)
//! ```
//!
//! The node is sans-IO; this module is where the I/O and the time come in. In real-time mode
//! the clock sleeps to the node's next absolute deadline (never "period after the last tick",
//! which would drift) and the controller records how late each tick started: p50 / p99 /
//! max and the missed ticks. With [`TickSource::Sync`] the node ticks on SYNC frames from
//! the simulator (lockstep) and the clock only paces the loop.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

pub use crate::simbridge::{sim_period_ns, snake_sim, SimBridge, SnakeSim};
use ganglion_firmware::nn::PolicyBank;
use ganglion_firmware::node::body::{BodyConfig, HexapodConfig, SnakeConfig};
use ganglion_firmware::node::script::ScriptedModules;
use ganglion_firmware::node::{Node, NodeConfig, NodeStats, TickSource};
use ganglion_protocol::actuator::Limits;
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use ganglion_protocol::mem::MemBus;
use ganglion_protocol::msg::Mode;
use ganglion_protocol::robot::{HexapodDescription, SnakeDescription};
use ganglion_protocol::sensors::Sync;

/// The two weight banks a node swaps between, on the heap (each is a whole bank of RAM).
pub struct Banks {
    a: Box<PolicyBank>,
    b: Box<PolicyBank>,
}

impl Default for Banks {
    fn default() -> Self {
        Banks::new()
    }
}

impl std::fmt::Debug for Banks {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Banks(a: {}, b: {})",
            self.a.plan().is_some(),
            self.b.plan().is_some()
        )
    }
}

impl Banks {
    /// Two empty banks.
    pub fn new() -> Banks {
        Banks {
            a: Box::new(PolicyBank::new()),
            b: Box::new(PolicyBank::new()),
        }
    }

    /// Bank A pre-loaded with `blob` (as if flashed), bank B empty.
    pub fn with_policy(blob: &[u8]) -> anyhow::Result<Banks> {
        let mut banks = Banks::new();
        banks
            .a
            .load_from(blob)
            .map_err(|e| anyhow::anyhow!("policy blob rejected: {e:?}"))?;
        Ok(banks)
    }
}

/// Which robot, for the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Robot {
    /// 6-legged robot, 18 modules (ids 1..=18), 50 Hz.
    Hexapod,
    /// 16-module snake (ids 1..=16), pi/160 s ticks.
    Snake,
}

impl Robot {
    /// The node's body settings.
    pub fn body(self) -> BodyConfig {
        match self {
            Robot::Hexapod => BodyConfig::Hexapod(HexapodConfig::default()),
            Robot::Snake => BodyConfig::Snake(SnakeConfig::default()),
        }
    }

    /// The modules' fixed-point ranges.
    pub fn limits(self) -> Limits {
        match self {
            Robot::Hexapod => HexapodDescription::PAPER.limits,
            Robot::Snake => SnakeDescription::PAPER.limits,
        }
    }

    /// Module ids `1..=n`.
    pub fn modules(self) -> usize {
        match self {
            Robot::Hexapod => 18,
            Robot::Snake => 16,
        }
    }
}

/// A node configuration for `robot`: `mode`, ticking on the timer or on SYNC.
pub fn node_config(robot: Robot, mode: Mode, lockstep: bool) -> NodeConfig {
    let mut cfg = NodeConfig::new(robot.body());
    cfg.mode = mode;
    cfg.tick = if lockstep {
        TickSource::Sync
    } else {
        TickSource::Timer
    };
    cfg
}

/// How late ticks started against their absolute deadlines.
#[derive(Clone, Debug, Default)]
pub struct Jitter {
    samples: Vec<u64>,
    period_ns: u64,
    missed: u64,
}

/// Summary of a [`Jitter`] record, ns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct JitterSummary {
    /// Ticks measured.
    pub ticks: u64,
    /// Median lateness.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// Largest.
    pub max_ns: u64,
    /// Ticks that started a whole period or more late (a missed tick).
    pub missed: u64,
}

impl std::fmt::Display for JitterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ticks, lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, {} missed",
            self.ticks,
            self.p50_ns as f64 / 1e6,
            self.p99_ns as f64 / 1e6,
            self.max_ns as f64 / 1e6,
            self.missed
        )
    }
}

impl Jitter {
    /// Record of ticks with period `period_ns`.
    pub fn new(period_ns: u64) -> Jitter {
        Jitter {
            samples: Vec::new(),
            period_ns,
            missed: 0,
        }
    }

    /// One tick started `late_ns` after its deadline.
    pub fn record(&mut self, late_ns: u64) {
        if self.period_ns > 0 && late_ns >= self.period_ns {
            self.missed += 1;
        }
        self.samples.push(late_ns);
    }

    /// Forget what was recorded (e.g. after a warm-up).
    pub fn clear(&mut self) {
        self.samples.clear();
        self.missed = 0;
    }

    /// Percentiles (nearest rank).
    pub fn summary(&self) -> JitterSummary {
        let mut s = self.samples.clone();
        s.sort_unstable();
        let pick = |q: f64| -> u64 {
            if s.is_empty() {
                return 0;
            }
            let rank = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len());
            s.get(rank - 1).copied().unwrap_or(0)
        };
        JitterSummary {
            ticks: s.len() as u64,
            p50_ns: pick(0.50),
            p99_ns: pick(0.99),
            max_ns: s.last().copied().unwrap_or(0),
            missed: self.missed,
        }
    }
}

/// Bus-side counters of the soft controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames received and given to the node.
    pub rx_frames: u64,
    /// Frames sent.
    pub tx_frames: u64,
    /// Frames lost because the bus refused them (bus-off): a real controller loses them too.
    pub tx_lost: u64,
    /// Receive errors (bus-off reported on receive).
    pub rx_errors: u64,
    /// Largest number of frames that waited in the outbox.
    pub outbox_max: usize,
}

/// Frames waiting for room in an adapter's transmit queue, in order.
#[derive(Debug, Default)]
pub struct Outbox {
    q: VecDeque<Frame>,
}

impl Outbox {
    /// Queue a frame.
    pub fn push(&mut self, f: Frame) {
        self.q.push_back(f);
    }
    /// Frames waiting.
    pub fn len(&self) -> usize {
        self.q.len()
    }
    /// True when nothing waits.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }
    /// Send what the bus takes; returns (sent, lost). A frame the bus refuses with an error
    /// (bus-off) is dropped, as a CAN controller drops it.
    pub fn flush<B: CanBus>(&mut self, bus: &mut B) -> (u64, u64) {
        let (mut sent, mut lost) = (0, 0);
        while let Some(f) = self.q.front() {
            match bus.try_send(f) {
                Ok(()) => {
                    sent += 1;
                    self.q.pop_front();
                }
                Err(TxError::Full) => break,
                Err(TxError::Bus(_)) => {
                    lost += 1;
                    self.q.pop_front();
                }
            }
        }
        (sent, lost)
    }
}

/// The firmware node on a bus.
pub struct SoftController<'a, B: CanBus> {
    node: Node<'a>,
    bus: B,
    outbox: Outbox,
    jitter: Jitter,
    link: LinkStats,
    /// Frames received in the current step, for callers that watch the bus through the
    /// controller (none kept unless enabled).
    tap: Option<Vec<Frame>>,
}

impl<'a, B: CanBus> SoftController<'a, B> {
    /// The node `cfg` over `banks` on `bus`.
    pub fn new(cfg: NodeConfig, banks: &'a mut Banks, bus: B) -> Self {
        let node = Node::new(cfg, &mut banks.a, &mut banks.b);
        let period = node.period_ns();
        SoftController {
            node,
            bus,
            outbox: Outbox::default(),
            jitter: Jitter::new(period),
            link: LinkStats::default(),
            tap: None,
        }
    }

    /// The node.
    pub fn node(&self) -> &Node<'a> {
        &self.node
    }
    /// The node, mutably (mode changes from a test).
    pub fn node_mut(&mut self) -> &mut Node<'a> {
        &mut self.node
    }
    /// The bus adapter.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }
    /// Node counters.
    pub fn stats(&self) -> NodeStats {
        self.node.stats()
    }
    /// Bus counters.
    pub fn link(&self) -> LinkStats {
        self.link
    }
    /// Tick lateness record (timer mode).
    pub fn jitter(&self) -> &Jitter {
        &self.jitter
    }
    /// Tick lateness record, mutably (to clear after a warm-up).
    pub fn jitter_mut(&mut self) -> &mut Jitter {
        &mut self.jitter
    }
    /// Keep the frames received from now on (see [`Self::take_received`]).
    pub fn keep_received(&mut self, on: bool) {
        self.tap = if on { Some(Vec::new()) } else { None };
    }
    /// Frames received since the last call (when [`Self::keep_received`] is on).
    pub fn take_received(&mut self) -> Vec<Frame> {
        self.tap.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// When the loop must wake up next for this party: the node's next tick deadline, or
    /// soon if frames wait for room on the bus.
    pub fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        if !self.outbox.is_empty() {
            return Some(now_ns + 50_000);
        }
        self.node.next_deadline()
    }

    /// One pass at `now_ns`: hand every received frame to the node, run the tick if due
    /// (recording how late it started), and send what the node produced. Returns true when
    /// a tick ran.
    pub fn step(&mut self, now_ns: u64) -> bool {
        loop {
            match self.bus.try_recv() {
                Ok(Some(f)) => {
                    self.link.rx_frames += 1;
                    self.node.on_frame(now_ns, &f);
                    if let Some(t) = self.tap.as_mut() {
                        t.push(f);
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.link.rx_errors += 1;
                    break;
                }
            }
        }
        let deadline = self.node.next_deadline();
        let before = self.node.stats().ticks;
        self.node.poll(now_ns);
        let ticked = self.node.stats().ticks != before;
        if ticked {
            if let Some(d) = deadline {
                self.jitter.record(now_ns.saturating_sub(d));
            }
        }
        while let Some(f) = self.node.pop_tx() {
            self.outbox.push(f);
        }
        self.link.outbox_max = self.link.outbox_max.max(self.outbox.len());
        let (sent, lost) = self.outbox.flush(&mut self.bus);
        self.link.tx_frames += sent;
        self.link.tx_lost += lost;
        ticked
    }
}

/// What drives time for all parties of a run.
#[derive(Debug)]
pub enum Clock {
    /// Virtual time in fixed steps (ns); an in-memory bus is advanced to it. Deterministic.
    Virtual {
        /// Current time.
        now: u64,
        /// Step.
        step_ns: u64,
    },
    /// The monotonic wall clock from the run's start, sleeping to absolute wake-up times.
    RealTime {
        /// Start of the run.
        start: Instant,
        /// Longest sleep between looks at the bus (frames arrive between ticks).
        poll_ns: u64,
        /// Spin (yield) instead of sleeping this close to a wake-up: the kernel's sleep
        /// overshoots by tens of microseconds, more under load.
        spin_ns: u64,
    },
}

impl Clock {
    /// Virtual time in `step_ns` steps from 0.
    pub fn virtual_time(step_ns: u64) -> Clock {
        Clock::Virtual { now: 0, step_ns }
    }

    /// Wall-clock time from now: looks at the bus every 0.5 ms, spins the last 0.2 ms.
    pub fn real_time() -> Clock {
        Clock::RealTime {
            start: Instant::now(),
            poll_ns: 500_000,
            spin_ns: 200_000,
        }
    }

    /// Current time, ns.
    pub fn now(&self) -> u64 {
        match self {
            Clock::Virtual { now, .. } => *now,
            Clock::RealTime { start, .. } => start.elapsed().as_nanos() as u64,
        }
    }

    /// True for wall-clock time.
    pub fn is_real_time(&self) -> bool {
        matches!(self, Clock::RealTime { .. })
    }

    /// Move time on: a virtual clock by one step; a real one sleeps until `wake` (absolute)
    /// or the next look at the bus, whichever is first. An in-memory bus is then run up to
    /// the new time. Returns the new time.
    pub fn advance(&mut self, wake: Option<u64>, mem: Option<&MemBus>) -> u64 {
        let now = match self {
            Clock::Virtual { now, step_ns } => {
                *now += *step_ns;
                *now
            }
            Clock::RealTime {
                start,
                poll_ns,
                spin_ns,
            } => {
                let t0 = start.elapsed().as_nanos() as u64;
                let poll_at = t0 + *poll_ns;
                let target = wake.map_or(poll_at, |w| w.min(poll_at)).max(t0);
                // Spin only for deadlines, not for the periodic look at the bus.
                let spin = if wake.is_some_and(|w| w <= poll_at) {
                    *spin_ns
                } else {
                    0
                };
                if target > t0 + spin {
                    std::thread::sleep(Duration::from_nanos(target - t0 - spin));
                }
                loop {
                    let t = start.elapsed().as_nanos() as u64;
                    if t >= target {
                        break t;
                    }
                    std::thread::yield_now();
                }
            }
        };
        if let Some(bus) = mem {
            bus.run_until(now);
        }
        now
    }
}

/// The robot stand-in without physics: the firmware's scripted modules (first-order
/// position lag, spring torque, IMU wobble, mocap drift) answering on their own endpoint.
/// Sends its IMU and mocap frames once per `period_ns`.
pub struct ScriptedRobot<B: CanBus> {
    /// The modules (set `silent` to make modules stop answering).
    pub script: ScriptedModules,
    bus: B,
    outbox: Outbox,
    period_ns: u64,
    next_ns: u64,
    /// Commands answered.
    pub answered: u64,
    /// Lockstep: the modules are the time master and send SYNC (see [`SyncGate`]).
    pub sync: Option<SyncGate>,
}

/// Lockstep pacing for a robot party that is the SYNC master on a slow host (an emulated
/// machine): the next SYNC goes out when every module got its command of the last tick, or
/// after `timeout_ns`, so time runs as fast as the controller computes and no tick is lost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncGate {
    /// Commands per tick to wait for.
    pub commands_per_tick: u32,
    /// Longest wait for them, ns.
    pub timeout_ns: u64,
    /// Shortest tick, ns (the robot's period: never faster than real time).
    pub min_period_ns: u64,
    got: u32,
    sent_at: Option<u64>,
    tick: u32,
}

impl SyncGate {
    /// Wait for `commands_per_tick` commands, at most `timeout_ns`, at least `min_period_ns`
    /// between SYNCs.
    pub fn new(commands_per_tick: u32, timeout_ns: u64, min_period_ns: u64) -> SyncGate {
        SyncGate {
            commands_per_tick,
            timeout_ns,
            min_period_ns,
            got: 0,
            sent_at: None,
            tick: 0,
        }
    }
}

impl<B: CanBus> ScriptedRobot<B> {
    /// `robot`'s modules on `bus`, sensor frames every `period_ns`.
    pub fn new(robot: Robot, bus: B, period_ns: u64) -> Self {
        let imu = robot == Robot::Hexapod;
        ScriptedRobot {
            script: ScriptedModules::new(1, robot.modules(), robot.limits(), imu, true),
            bus,
            outbox: Outbox::default(),
            period_ns,
            next_ns: period_ns,
            answered: 0,
            sync: None,
        }
    }

    /// The bus adapter.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Next time this party has something to do.
    pub fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        if self.sync.is_some() {
            return Some(now_ns + 200_000);
        }
        if self.outbox.is_empty() {
            Some(self.next_ns)
        } else {
            Some(now_ns + 50_000)
        }
    }

    /// Answer received commands; send sensor frames when their time comes.
    pub fn poll(&mut self, now_ns: u64) {
        while let Ok(Some(f)) = self.bus.try_recv() {
            if ids::cmd_module(f.id()).is_some() {
                if let Some(g) = self.sync.as_mut() {
                    g.got += 1;
                }
            }
            if let Some(fb) = self.script.on_frame(&f) {
                self.answered += 1;
                self.outbox.push(fb);
            }
        }
        if let Some(g) = self.sync.as_mut() {
            let due = match g.sent_at {
                None => now_ns >= g.min_period_ns,
                Some(t) => {
                    let waited = now_ns.saturating_sub(t);
                    waited >= g.min_period_ns
                        && (g.got >= g.commands_per_tick || waited >= g.timeout_ns)
                }
            };
            if due {
                g.tick = g.tick.wrapping_add(1);
                g.got = 0;
                g.sent_at = Some(now_ns);
                let tick = g.tick;
                for f in self.script.end_tick().into_iter().flatten() {
                    self.outbox.push(f);
                }
                let sync = Sync {
                    tick,
                    time_us: (now_ns / 1000) as u32,
                };
                if let Ok(f) = sync.to_frame() {
                    self.outbox.push(f);
                }
            }
            self.outbox.flush(&mut self.bus);
            return;
        }
        if now_ns >= self.next_ns {
            for f in self.script.end_tick().into_iter().flatten() {
                self.outbox.push(f);
            }
            self.next_ns += self.period_ns;
            if self.next_ns <= now_ns {
                self.next_ns = now_ns + self.period_ns;
            }
        }
        self.outbox.flush(&mut self.bus);
    }
}

/// The robot party of a run: the scripted modules (hexapod; no hexapod physics on the bus
/// yet) or the snake simulator.
pub enum RobotParty<B: CanBus> {
    /// Scripted modules.
    Scripted(ScriptedRobot<B>),
    /// The simulated hexapod (rapier physics) in gated lockstep.
    Hexapod(Box<crate::hexsim::HexapodSim<B>>),
    /// The snake simulator; in lockstep it steps when `next_tick_ns` passes and sends SYNC.
    Snake {
        /// The simulator behind its bridge.
        sim: Box<SnakeSim<B>>,
        /// Lockstep (the party steps the physics) or real time (the simulator does).
        lockstep: bool,
        /// Next physics tick in lockstep, ns.
        next_tick_ns: u64,
    },
}

impl<B: CanBus> RobotParty<B> {
    /// The snake simulator in gated lockstep (the SYNC master: the next tick once every
    /// module has its command, or after `timeout_ns`, never sooner than the snake's period),
    /// for a controller ticking on SYNC over a real interface.
    pub fn snake_gated(bus: B, seed: u64, timeout_ns: u64) -> RobotParty<B> {
        let period = (core::f64::consts::PI / 160.0 * 1e9).round() as u64;
        let clock = ganglion_hil_sim::node::Clock::Gated {
            timeout_ns,
            min_period_ns: period,
        };
        let sim = crate::simbridge::snake_sim_with(bus, false, seed, clock);
        RobotParty::Snake {
            sim: Box::new(sim),
            lockstep: false,
            next_tick_ns: period,
        }
    }

    /// The in-process robot for `robot`: scripted hexapod modules sending sensor frames every
    /// 20 ms, or the snake on open ground.
    pub fn new(robot: Robot, bus: B, lockstep: bool, seed: u64) -> RobotParty<B> {
        match robot {
            Robot::Hexapod => RobotParty::Scripted(ScriptedRobot::new(robot, bus, 20_000_000)),
            Robot::Snake => {
                let sim = snake_sim(bus, false, seed, lockstep);
                let p = sim_period_ns(sim.robot());
                RobotParty::Snake {
                    sim: Box::new(sim),
                    lockstep,
                    next_tick_ns: p,
                }
            }
        }
    }

    /// One pass at `now`; returns when it wants to run next.
    pub fn poll(&mut self, now: u64) -> anyhow::Result<Option<u64>> {
        match self {
            RobotParty::Scripted(r) => {
                r.poll(now);
                Ok(r.next_wakeup(now))
            }
            RobotParty::Hexapod(h) => h.poll(now),
            RobotParty::Snake {
                sim,
                lockstep,
                next_tick_ns,
            } => {
                sim.bus_mut().now_ns = now;
                let p = sim_period_ns(sim.robot());
                if *lockstep && now >= *next_tick_ns {
                    sim.tick(now)
                        .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
                    *next_tick_ns += p;
                }
                sim.poll(now)
                    .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
                if !*lockstep {
                    // Real time or gated lockstep: the simulator keeps its own clock.
                    return Ok(sim.next_wakeup(now));
                }
                let next = *next_tick_ns;
                Ok(Some(sim.next_due_ns().map_or(next, |d| d.min(next))))
            }
        }
    }
}

/// The controller and the robot of an in-process run, polled together (the host side —
/// uploader, telemetry collection — is the caller's, on its own endpoint).
pub struct Rig<'a, B: CanBus, R: CanBus = B> {
    /// The soft controller.
    pub ctl: SoftController<'a, B>,
    /// The robot.
    pub robot: RobotParty<R>,
}

impl<'a, B: CanBus, R: CanBus> Rig<'a, B, R> {
    /// Poll both parties at `now`; returns the earliest time either wants to run again.
    pub fn poll(&mut self, now: u64) -> anyhow::Result<Option<u64>> {
        let r = self.robot.poll(now)?;
        self.ctl.step(now);
        Ok([r, self.ctl.next_wakeup(now)].into_iter().flatten().min())
    }

    /// Run until `clock` reaches `until_ns`, calling `host(now)` each pass (return its next
    /// wake-up).
    pub fn run_until(
        &mut self,
        clock: &mut Clock,
        mem: Option<&MemBus>,
        until_ns: u64,
        mut host: impl FnMut(u64) -> Option<u64>,
    ) -> anyhow::Result<()> {
        while clock.now() < until_ns {
            let now = clock.now();
            let w = self.poll(now)?;
            let h = host(now);
            let wake = [w, h, Some(until_ns)].into_iter().flatten().min();
            clock.advance(wake, mem);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_protocol::mem::BusConfig;

    #[test]
    fn jitter_percentiles_and_missed_ticks() {
        let mut j = Jitter::new(20_000_000);
        for i in 1..=100u64 {
            j.record(i * 1000);
        }
        j.record(25_000_000);
        let s = j.summary();
        assert_eq!(s.ticks, 101);
        assert_eq!(s.p50_ns, 51_000);
        assert_eq!(s.p99_ns, 100_000);
        assert_eq!(s.max_ns, 25_000_000);
        assert_eq!(s.missed, 1);
    }

    #[test]
    fn hexapod_controller_walks_scripted_modules_without_misses() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut banks = Banks::new();
        let cfg = node_config(Robot::Hexapod, Mode::Baseline, false);
        let mut ctl = SoftController::new(cfg, &mut banks, bus.endpoint("ctrl"));
        let mut robot = ScriptedRobot::new(Robot::Hexapod, bus.endpoint("modules"), 20_000_000);
        let mut clock = Clock::virtual_time(100_000);
        while clock.now() < 2_000_000_000 {
            let now = clock.now();
            ctl.step(now);
            robot.poll(now);
            clock.advance(None, Some(&bus));
        }
        let st = ctl.stats();
        assert!(st.ticks >= 99, "{st:?}");
        assert_eq!((st.overruns, st.trips), (0, 0), "{st:?}");
        assert!(robot.answered >= 18 * 98, "{}", robot.answered);
        assert_eq!(ctl.jitter().summary().missed, 0);
        assert!(!ctl.node().is_safe_state());
    }

    #[test]
    fn snake_controller_drives_the_simulated_snake_in_lockstep() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut banks = Banks::new();
        let cfg = node_config(Robot::Snake, Mode::Baseline, true);
        let mut ctl = SoftController::new(cfg, &mut banks, bus.endpoint("ctrl"));
        let mut sim = snake_sim(bus.endpoint("sim"), false, 3, true);
        let period = sim_period_ns(sim.robot());
        let mut clock = Clock::virtual_time(100_000);
        let mut next_tick = period;
        let start = sim.robot().mocap();
        // Forward = along the body's tail-to-head axis at the start (the snake eval's
        // definition): sideways sway or a turn-away is no progress.
        let dir = crate::snake::eval::travel_direction(sim.robot());
        while sim.ticks() < 250 {
            let now = clock.now();
            sim.bus_mut().now_ns = now;
            if now >= next_tick {
                sim.tick(now).unwrap();
                next_tick += period;
            }
            sim.poll(now).unwrap();
            ctl.step(now);
            clock.advance(None, Some(&bus));
        }
        let st = ctl.stats();
        assert!(st.ticks >= 245, "{st:?}");
        assert_eq!((st.overruns, st.trips), (0, 0), "{st:?}");
        assert!(sim.stats().commands >= 8 * 240, "{:?}", sim.stats());
        let end = sim.robot().mocap();
        let forward = crate::snake::eval::forward_progress(dir, start, end);
        println!(
            "snake moved {forward:.3} m forward in {} ticks; {st:?}",
            sim.ticks()
        );
        // About 0.26 m is expected in these 250 ticks (4.9 s) on open ground; 0.1 m is well
        // clear of a snake that only sways in place.
        assert!(forward >= 0.1, "the snake did not advance: {forward:.3} m");
    }
}
