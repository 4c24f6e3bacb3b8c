//! The simulated robot behind a CAN bus: every joint a virtual MIT-mode module with its own
//! id, plus an IMU node and a motion-capture node, and the simulator as the time master.
//!
//! Sans-IO: the node is polled with `now` (ns) by whoever owns the clock (the in-memory bus's
//! virtual time in lockstep, the wall clock in real time); it never reads a clock itself.

use crate::rng::SimRng;
use crate::wire;
use ganglion_protocol::actuator::{CodecError, Command, Feedback, Limits, Special};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;

/// What the bus side needs from a simulated robot.
pub trait SimRobot {
    /// Number of actuated joints.
    fn joint_count(&self) -> usize;
    /// CAN module id of joint `joint`.
    fn module_id(&self, joint: usize) -> u8;
    /// The modules' fixed-point ranges.
    fn limits(&self) -> Limits;
    /// Set a joint's impedance command.
    fn set_command(&mut self, joint: usize, cmd: Command);
    /// Motor mode on (follows commands) or off (limp).
    fn set_enabled(&mut self, joint: usize, on: bool);
    /// Sensed (angle rad, velocity rad/s, torque N m) of a joint.
    fn joint_feedback(&self, joint: usize) -> (f64, f64, f64);
    /// Advance one control tick.
    fn step(&mut self);
    /// Control tick, s.
    fn dt(&self) -> f64;
    /// Motion capture: body position, m.
    fn mocap(&self) -> [f64; 3];
    /// IMU: orientation quaternion (w, x, y, z) and body rates (rad/s), if fitted (noise
    /// draws advance the robot's noise stream, hence `&mut`).
    fn imu(&mut self) -> Option<([f64; 4], [f64; 3])>;
}

impl SimRobot for crate::snake::SnakeWorld {
    fn joint_count(&self) -> usize {
        crate::snake::JOINTS
    }
    fn module_id(&self, joint: usize) -> u8 {
        self.params().desc.module_id(2 * joint + 1)
    }
    fn limits(&self) -> Limits {
        self.params().desc.limits
    }
    fn set_command(&mut self, joint: usize, cmd: Command) {
        crate::snake::SnakeWorld::set_command(self, joint, cmd)
    }
    fn set_enabled(&mut self, joint: usize, on: bool) {
        crate::snake::SnakeWorld::set_enabled(self, joint, on)
    }
    fn joint_feedback(&self, joint: usize) -> (f64, f64, f64) {
        let j = self.joint(joint);
        (j.p, j.v, j.t)
    }
    fn step(&mut self) {
        crate::snake::SnakeWorld::step(self)
    }
    fn dt(&self) -> f64 {
        self.params().dt
    }
    fn mocap(&self) -> [f64; 3] {
        crate::snake::SnakeWorld::mocap(self)
    }
    fn imu(&mut self) -> Option<([f64; 4], [f64; 3])> {
        None
    }
}

/// Who keeps time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clock {
    /// The caller advances the simulation with [`SimNode::tick`]; the node sends SYNC after
    /// each step and the controller ticks on it. Bit-for-bit repeatable.
    Lockstep,
    /// [`SimNode::poll`] steps the physics whenever `now` passes the next tick time.
    RealTime,
}

/// Virtual module behaviour and faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeConfig {
    /// Who keeps time.
    pub clock: Clock,
    /// Delay between a command's arrival and the module's reply, ns.
    pub latency_ns: u64,
    /// Probability that a module does not answer a command.
    pub drop_reply: f64,
    /// Extra Gaussian noise on the reported angle, rad.
    pub position_noise: f64,
    /// Extra Gaussian noise on the reported torque, N m.
    pub torque_noise: f64,
    /// Bit m set: module id m is dead (never answers, limp).
    pub dead_modules: u64,
    /// Modules start in motor mode (true) or wait for "enter motor mode" (false).
    pub start_enabled: bool,
    /// Send IMU frames after each tick (if the robot has one).
    pub imu: bool,
    /// Send motion-capture frames after each tick.
    pub mocap: bool,
    /// Send SYNC after each tick.
    pub sync: bool,
    /// Seed of the fault and noise draws.
    pub seed: u64,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            clock: Clock::Lockstep,
            latency_ns: 50_000,
            drop_reply: 0.0,
            position_noise: 0.0,
            torque_noise: 0.0,
            dead_modules: 0,
            start_enabled: true,
            imu: true,
            mocap: true,
            sync: true,
            seed: 0,
        }
    }
}

/// Counters of what the node saw and did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Commands applied.
    pub commands: u64,
    /// Replies sent.
    pub replies: u64,
    /// Replies dropped by fault injection.
    pub dropped: u64,
    /// Frames that could not be decoded.
    pub bad_frames: u64,
    /// Sends deferred because the transmit queue was full.
    pub tx_full: u64,
    /// Physics ticks.
    pub ticks: u64,
}

/// Why polling failed.
#[derive(Debug)]
pub enum NodeError<E> {
    /// The bus adapter failed.
    Bus(E),
}

impl<E: core::fmt::Debug> core::fmt::Display for NodeError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            NodeError::Bus(e) => write!(f, "bus error: {e:?}"),
        }
    }
}

impl<E: core::fmt::Debug> std::error::Error for NodeError<E> {}

const MAX_PENDING: usize = 128;

/// The simulated robot on a bus.
pub struct SimNode<B: CanBus, R: SimRobot> {
    bus: B,
    robot: R,
    cfg: NodeConfig,
    /// module id -> joint index
    joint_of: [Option<u8>; 64],
    zero: Vec<f64>,
    limits: Limits,
    /// Frames waiting for their send time (reply latency) or for room in the tx queue.
    pending: Vec<(u64, Frame)>,
    next_tick_ns: u64,
    tick: u32,
    rng: SimRng,
    stats: NodeStats,
}

impl<B: CanBus, R: SimRobot> SimNode<B, R> {
    /// Put `robot` on `bus`.
    pub fn new(bus: B, mut robot: R, cfg: NodeConfig) -> SimNode<B, R> {
        let mut joint_of = [None; 64];
        let n = robot.joint_count();
        for j in 0..n {
            let id = robot.module_id(j) as usize;
            if let Some(slot) = joint_of.get_mut(id) {
                *slot = Some(j as u8);
            }
            let dead = id < 64 && cfg.dead_modules & (1u64 << id) != 0;
            robot.set_enabled(j, cfg.start_enabled && !dead);
        }
        let dt_ns = (robot.dt() * 1e9).round() as u64;
        SimNode {
            limits: robot.limits(),
            bus,
            robot,
            cfg,
            joint_of,
            zero: vec![0.0; n],
            pending: Vec::with_capacity(MAX_PENDING),
            next_tick_ns: dt_ns,
            tick: 0,
            rng: SimRng::new(cfg.seed, 0x6e6f_6465), // "node"
            stats: NodeStats::default(),
        }
    }

    /// The robot.
    pub fn robot(&self) -> &R {
        &self.robot
    }
    /// The robot, mutably (e.g. to read or change parameters between ticks).
    pub fn robot_mut(&mut self) -> &mut R {
        &mut self.robot
    }
    /// The bus adapter.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }
    /// Counters.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }
    /// Ticks done.
    pub fn ticks(&self) -> u32 {
        self.tick
    }
    /// Time of the next physics tick in real-time mode, ns.
    pub fn next_tick_ns(&self) -> u64 {
        self.next_tick_ns
    }

    fn dead(&self, module: u8) -> bool {
        module < 64 && self.cfg.dead_modules & (1u64 << module) != 0
    }

    /// Take every received frame (applying commands and scheduling replies), send what is
    /// due, and in real-time mode step the physics when `now_ns` reaches the next tick.
    pub fn poll(&mut self, now_ns: u64) -> Result<(), NodeError<B::Error>> {
        while let Some(f) = self.bus.try_recv().map_err(NodeError::Bus)? {
            self.handle(&f, now_ns);
        }
        if self.cfg.clock == Clock::RealTime {
            let dt_ns = (self.robot.dt() * 1e9).round() as u64;
            // Catch up at most a few ticks: a stalled host should not spin the physics.
            let mut n = 0;
            while now_ns >= self.next_tick_ns && n < 4 {
                self.step_and_report(now_ns);
                self.next_tick_ns += dt_ns;
                n += 1;
            }
            if now_ns >= self.next_tick_ns {
                self.next_tick_ns = now_ns + dt_ns;
            }
        }
        self.flush(now_ns)
    }

    /// Lockstep: step the physics one tick and send the sensor frames and SYNC.
    pub fn tick(&mut self, now_ns: u64) -> Result<(), NodeError<B::Error>> {
        self.step_and_report(now_ns);
        self.flush(now_ns)
    }

    fn step_and_report(&mut self, now_ns: u64) {
        self.robot.step();
        self.tick = self.tick.wrapping_add(1);
        self.stats.ticks += 1;
        if self.cfg.imu {
            if let Some((q, w)) = self.robot.imu() {
                self.queue(now_ns, wire::imu_frame(q));
                self.queue(now_ns, wire::imu_rates_frame(w));
            }
        }
        if self.cfg.mocap {
            self.queue(now_ns, wire::mocap_frame(self.robot.mocap()));
        }
        if self.cfg.sync {
            self.queue(now_ns, wire::sync_frame(self.tick));
        }
    }

    fn queue(&mut self, at: u64, f: Frame) {
        if self.pending.len() < MAX_PENDING {
            self.pending.push((at, f));
        }
    }

    fn handle(&mut self, f: &Frame, now_ns: u64) {
        let Some(m) = ids::cmd_module(f.id()) else {
            return;
        };
        let Some(j) = self.joint_of.get(m as usize).copied().flatten() else {
            return;
        };
        if self.dead(m) {
            return;
        }
        let j = j as usize;
        match Command::decode(f.data(), &self.limits) {
            Ok(mut c) => {
                c.p_des += self.zero[j] as f32;
                self.robot.set_command(j, c);
                self.stats.commands += 1;
            }
            Err(CodecError::Special(s)) => match s {
                Special::EnterMotorMode => self.robot.set_enabled(j, true),
                Special::ExitMotorMode => self.robot.set_enabled(j, false),
                Special::SetZero => self.zero[j] = self.robot.joint_feedback(j).0,
            },
            Err(CodecError::BadLength { .. }) => {
                self.stats.bad_frames += 1;
                return;
            }
        }
        // A real module answers every command and special frame with its state.
        if self.rng.chance(self.cfg.drop_reply) {
            self.stats.dropped += 1;
            return;
        }
        let (p, v, t) = self.robot.joint_feedback(j);
        let fb = Feedback {
            module: m,
            p: (p - self.zero[j] + self.rng.noise(self.cfg.position_noise)) as f32,
            v: v as f32,
            t: (t + self.rng.noise(self.cfg.torque_noise)) as f32,
        };
        if let Some(id) = ids::actuator_fb(m) {
            if let Ok(frame) = Frame::new(id, &fb.encode(&self.limits)) {
                self.queue(now_ns + self.cfg.latency_ns, frame);
            }
        }
    }

    fn flush(&mut self, now_ns: u64) -> Result<(), NodeError<B::Error>> {
        // Due frames go out in the order they were queued; the bus arbitrates by id.
        let mut i = 0;
        while i < self.pending.len() {
            let (at, f) = self.pending[i];
            if at > now_ns {
                i += 1;
                continue;
            }
            match self.bus.try_send(&f) {
                Ok(()) => {
                    if ids::fb_module(f.id()).is_some() {
                        self.stats.replies += 1;
                    }
                    self.pending.remove(i);
                }
                Err(TxError::Full) => {
                    self.stats.tx_full += 1;
                    return Ok(());
                }
                Err(TxError::Bus(e)) => return Err(NodeError::Bus(e)),
            }
        }
        Ok(())
    }

    /// Earliest time a queued frame becomes due, ns (for an event-driven caller).
    pub fn next_due_ns(&self) -> Option<u64> {
        self.pending.iter().map(|p| p.0).min()
    }
}
