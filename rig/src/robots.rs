//! The robot parties: what answers the controller's commands on the bus.
//!
//! - [`ScriptedRobot`]: the firmware's scripted modules (first-order position lag, spring
//!   torque, IMU wobble, mocap drift), no physics: for tests of the link, not of a gait.
//! - [`SnakeSim`]: hil-sim's snake on the bus ([`ganglion_hil_sim::node::SimNode`]).
//! - [`crate::hexapod::HexapodSim`]: hil-sim's hexapod with the rig's operator placing it for
//!   each episode.
//!
//! Every one of them can be the SYNC master in gated lockstep, through the one
//! [`SyncGate`].

use ganglion_firmware::node::script::ScriptedModules;
use ganglion_hil_sim::node::{SimNode, SimRobot, SyncGate};
use ganglion_hil_sim::snake::SnakeWorld;
use ganglion_protocol::frame::CanBus;
use ganglion_protocol::ids;
use ganglion_protocol::sensors::Sync;

use crate::controller::{Outbox, RobotKind};
use crate::sched::{Party, RigError};

/// The simulated snake on a bus.
pub type SnakeSim<B> = SimNode<B, SnakeWorld>;

impl<B: CanBus, R: SimRobot> Party for SimNode<B, R> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        SimNode::poll(self, now_ns).map_err(|e| RigError::new("simulator", e))
    }
    fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        SimNode::next_wakeup(self, now_ns)
    }
}

/// Period of a simulated robot's tick, ns.
pub fn sim_period_ns<R: SimRobot>(r: &R) -> u64 {
    (r.dt() * 1e9).round() as u64
}

/// The robot stand-in without physics: the firmware's scripted modules answering on their
/// own endpoint. Sends its IMU and mocap frames once per `period_ns`, or, as the SYNC master
/// in gated lockstep, with each SYNC.
pub struct ScriptedRobot<B: CanBus> {
    /// The modules.
    pub script: ScriptedModules,
    bus: B,
    outbox: Outbox,
    period_ns: u64,
    next_ns: u64,
    /// Commands answered.
    pub answered: u64,
    gate: Option<SyncGate>,
    tick: u32,
    /// Module ids (bit m) the scripted modules answer for.
    modules: u64,
}

impl<B: CanBus> ScriptedRobot<B> {
    /// `robot`'s modules on `bus`, sensor frames every `period_ns`.
    pub fn new(robot: RobotKind, bus: B, period_ns: u64) -> Self {
        let imu = robot == RobotKind::Hexapod;
        ScriptedRobot {
            script: ScriptedModules::new(1, robot.modules(), robot.limits(), imu, true),
            bus,
            outbox: Outbox::default(),
            period_ns,
            next_ns: period_ns,
            answered: 0,
            gate: None,
            tick: 0,
            modules: (1..=robot.modules() as u32).fold(0u64, |m, id| m | 1u64 << id),
        }
    }

    /// Be the SYNC master in gated lockstep: the next SYNC once every module got its command
    /// of the last tick (at most `timeout_ns`, at least `min_period_ns` apart).
    pub fn gated(mut self, timeout_ns: u64, min_period_ns: u64) -> Self {
        self.gate = Some(SyncGate::new(self.modules, timeout_ns, min_period_ns));
        self
    }

    /// The bus adapter.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Next time this party has something to do.
    pub fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        if !self.outbox.is_empty() {
            return Some(now_ns + 50_000);
        }
        let own = match &self.gate {
            Some(g) => g.next_wakeup(),
            None => self.next_ns,
        };
        [Some(own), self.bus.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }

    fn end_tick(&mut self, now_ns: u64) {
        for f in self.script.end_tick().into_iter().flatten() {
            self.outbox.push(f);
        }
        if self.gate.is_some() {
            self.tick = self.tick.wrapping_add(1);
            let sync = Sync {
                tick: self.tick,
                time_us: (now_ns / 1000) as u32,
            };
            if let Ok(f) = sync.to_frame() {
                self.outbox.push(f);
            }
        }
    }

    /// Answer received commands; send sensor frames (and SYNC) when their time comes.
    pub fn poll(&mut self, now_ns: u64) {
        while let Ok(Some(f)) = self.bus.try_recv(now_ns) {
            if let (Some(m), Some(g)) = (ids::cmd_module(f.id()), self.gate.as_mut()) {
                g.on_command(m);
            }
            if let Some(fb) = self.script.on_frame(&f) {
                self.answered += 1;
                self.outbox.push(fb);
            }
        }
        self.outbox.flush(now_ns, &mut self.bus);
        match self.gate {
            Some(g) => {
                if let Some(timed_out) = g.due(now_ns, self.outbox.is_empty()) {
                    if let Some(g) = self.gate.as_mut() {
                        g.sent(now_ns, timed_out);
                    }
                    self.end_tick(now_ns);
                }
            }
            None => {
                if now_ns >= self.next_ns {
                    self.end_tick(now_ns);
                    self.next_ns += self.period_ns;
                    if self.next_ns <= now_ns {
                        self.next_ns = now_ns + self.period_ns;
                    }
                }
            }
        }
        self.outbox.flush(now_ns, &mut self.bus);
    }
}

impl<B: CanBus> Party for ScriptedRobot<B> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        ScriptedRobot::poll(self, now_ns);
        Ok(())
    }
    fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        ScriptedRobot::next_wakeup(self, now_ns)
    }
}

/// The robot party of a run.
pub enum RobotParty<B: CanBus> {
    /// Scripted modules.
    Scripted(Box<ScriptedRobot<B>>),
    /// The simulated hexapod.
    Hexapod(Box<crate::hexapod::HexapodSim<B>>),
    /// The simulated snake.
    Snake(Box<SnakeSim<B>>),
}

impl<B: CanBus> RobotParty<B> {
    /// SYNCs the robot sent on its gate's timeout rather than on the tick's commands (0
    /// when not gated): each is a tick the controller did not finish within the gate's wait.
    pub fn gate_timeouts(&self) -> u64 {
        match self {
            RobotParty::Scripted(r) => r.gate.as_ref().map_or(0, SyncGate::timeouts),
            RobotParty::Hexapod(h) => h.stats().timeouts,
            RobotParty::Snake(s) => s.stats().gate_timeouts,
        }
    }

    /// The snake simulator on open ground as the SYNC master in gated lockstep (the next tick
    /// once every module has its command, or after `timeout_ns`, never sooner than the
    /// snake's period), for a controller ticking on its SYNC.
    pub fn snake_gated(bus: B, seed: u64, timeout_ns: u64) -> RobotParty<B> {
        let period = (core::f64::consts::PI / 160.0 * 1e9).round() as u64;
        let clock = ganglion_hil_sim::node::SimClock::Gated {
            timeout_ns,
            min_period_ns: period,
        };
        RobotParty::Snake(Box::new(snake_sim(bus, false, seed, clock)))
    }

    /// The in-process robot for `robot` on its own timer: scripted hexapod modules sending
    /// sensor frames every 20 ms, or the snake on open ground.
    pub fn new(robot: RobotKind, bus: B, seed: u64) -> RobotParty<B> {
        match robot {
            RobotKind::Hexapod => {
                RobotParty::Scripted(Box::new(ScriptedRobot::new(robot, bus, 20_000_000)))
            }
            RobotKind::Snake => RobotParty::Snake(Box::new(snake_sim(
                bus,
                false,
                seed,
                ganglion_hil_sim::node::SimClock::RealTime,
            ))),
        }
    }

    /// The scripted modules, if this is that party.
    pub fn script(&mut self) -> Option<&mut ScriptedRobot<B>> {
        match self {
            RobotParty::Scripted(r) => Some(r.as_mut()),
            _ => None,
        }
    }
}

impl<B: CanBus> Party for RobotParty<B> {
    fn poll(&mut self, now_ns: u64) -> Result<(), RigError> {
        match self {
            RobotParty::Scripted(r) => Party::poll(r.as_mut(), now_ns),
            RobotParty::Hexapod(h) => Party::poll(h.as_mut(), now_ns),
            RobotParty::Snake(s) => Party::poll(s.as_mut(), now_ns),
        }
    }
    fn next_wakeup(&self, now_ns: u64) -> Option<u64> {
        match self {
            RobotParty::Scripted(r) => Party::next_wakeup(r.as_ref(), now_ns),
            RobotParty::Hexapod(h) => Party::next_wakeup(h.as_ref(), now_ns),
            RobotParty::Snake(s) => Party::next_wakeup(s.as_ref(), now_ns),
        }
    }
}

/// The snake simulator (open ground unless `pegs`) on `bus` under `clock`.
pub fn snake_sim<B: CanBus>(
    bus: B,
    pegs: bool,
    seed: u64,
    clock: ganglion_hil_sim::node::SimClock,
) -> SnakeSim<B> {
    use ganglion_hil_sim::node::SimNodeConfig;
    use ganglion_hil_sim::snake::{PegArrayParams, Serpenoid, SnakeParams};
    let pegs = pegs.then(PegArrayParams::default);
    let pose = Serpenoid::default().pose(0.0, [0.0, 0.0], 0.0);
    let world =
        ganglion_hil_sim::world::build_snake(SnakeParams::default(), pegs.as_ref(), pose, seed);
    let cfg = SimNodeConfig {
        clock,
        seed,
        ..SimNodeConfig::default()
    };
    SimNode::new(bus, world, cfg)
}
