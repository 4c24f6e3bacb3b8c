//! The simulated robot behind a CAN bus: every joint a virtual MIT-mode module with its own
//! id, plus an IMU node and a motion-capture node, and the simulator as the time master.
//!
//! Sans-IO: the node is polled with `now` (ns) by whoever owns the clock (the in-memory bus's
//! virtual time in lockstep, the wall clock in real time); it never reads a clock itself.

use crate::rng::SimRng;
use ganglion_protocol::actuator::{CodecError, Command, Feedback, Limits, Special};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use ganglion_protocol::sensors::{ImuAttitude, ImuRates, Mocap, Sync};

pub use crate::gate::SyncGate;

/// What a test rig does to the robot between ticks (the operator who places the hexapod in
/// each episode's start stance): it sees every frame the node receives and is called before
/// each physics step.
pub trait StepHook<R> {
    /// A frame arrived.
    fn on_frame(&mut self, frame: &Frame);
    /// The physics is about to step from tick `tick`.
    fn before_step(&mut self, robot: &mut R, tick: u32);
}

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
    /// Module ids (bit m) that are on the robot's bus but not in the model: they answer every
    /// command with feedback at the commanded angle (v 0, torque 0), so a controller that
    /// drives every module of the real robot sees all of them answer.
    fn virtual_modules(&self) -> u64 {
        0
    }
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
    /// The even modules (2, 4, ..., 16): the vertical joints the planar model holds straight.
    fn virtual_modules(&self) -> u64 {
        let desc = self.params().desc;
        (1..=desc.modules)
            .filter(|&m| !ganglion_protocol::robot::SnakeDescription::is_planar(m))
            .map(|m| 1u64.checked_shl(u32::from(desc.module_id(m))).unwrap_or(0))
            .fold(0, |a, b| a | b)
    }
}

/// Who keeps time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimClock {
    /// The caller advances the simulation with [`SimNode::tick`]; the node sends SYNC after
    /// each step and the controller ticks on it. Bit-for-bit repeatable.
    Lockstep,
    /// [`SimNode::poll`] steps the physics whenever `now` passes the next tick time.
    RealTime,
    /// Lockstep against an external controller over a real bus: [`SimNode::poll`] steps the
    /// physics and sends the next SYNC as soon as every live (non-dead) module, simulated or
    /// virtual, has received a command since the last SYNC and the replies to them are out,
    /// or after `timeout_ns`, but never sooner than `min_period_ns` after the last SYNC. A
    /// slow controller (or an emulated machine) then slows simulated time instead of missing
    /// ticks, and as long as the gate never times out the run is the same as in
    /// [`SimClock::Lockstep`] whatever the wall clock does. The first SYNC goes out at
    /// `now >= min_period_ns`.
    Gated {
        /// Longest wait for the commands of a tick, ns (a missing controller still lets the
        /// physics run, slowly).
        timeout_ns: u64,
        /// Shortest time between two SYNCs, ns (the robot's period: never faster than real
        /// time; 0: as fast as the controller answers).
        min_period_ns: u64,
    },
}

/// Virtual module behaviour and faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimNodeConfig {
    /// Who keeps time.
    pub clock: SimClock,
    /// Delay between a command's arrival and the module's reply, ns.
    pub latency_ns: u64,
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

impl Default for SimNodeConfig {
    fn default() -> Self {
        SimNodeConfig {
            clock: SimClock::Lockstep,
            latency_ns: 50_000,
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
pub struct SimNodeStats {
    /// Commands applied (simulated and virtual modules).
    pub commands: u64,
    /// Replies sent.
    pub replies: u64,
    /// Frames that could not be decoded.
    pub bad_frames: u64,
    /// Sends deferred because the transmit queue was full.
    pub tx_full: u64,
    /// Physics ticks.
    pub ticks: u64,
    /// Gated clock: ticks whose SYNC went out on the timeout, not on a full set of commands.
    pub gate_timeouts: u64,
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
    cfg: SimNodeConfig,
    /// module id -> joint index
    joint_of: [Option<u8>; 64],
    /// Modules answered without a model (bit m), see [`SimRobot::virtual_modules`].
    virtual_mask: u64,
    /// Last commanded angle of each virtual module, by id.
    virtual_p: [f32; 64],
    /// The gated clock (under the other clocks it only records commands and SYNCs).
    gate: SyncGate,
    /// Called before each physics step (episode placement by a test rig's operator).
    hook: Option<Box<dyn StepHook<R> + Send>>,
    /// IMU rate sample counter.
    imu_seq: u16,
    zero: Vec<f64>,
    limits: Limits,
    /// Frames waiting for their send time (reply latency) or for room in the tx queue.
    pending: Vec<(u64, Frame)>,
    next_tick_ns: u64,
    tick: u32,
    rng: SimRng,
    stats: SimNodeStats,
}

impl<B: CanBus, R: SimRobot> SimNode<B, R> {
    /// Put `robot` on `bus`.
    pub fn new(bus: B, mut robot: R, cfg: SimNodeConfig) -> SimNode<B, R> {
        let mut joint_of = [None; 64];
        let mut simulated = 0u64;
        let n = robot.joint_count();
        for j in 0..n {
            let id = robot.module_id(j) as usize;
            if let Some(slot) = joint_of.get_mut(id) {
                *slot = Some(j as u8);
                simulated |= 1u64 << id;
            }
            let dead = id < 64 && cfg.dead_modules & (1u64 << id) != 0;
            robot.set_enabled(j, cfg.start_enabled && !dead);
        }
        // A module id the model simulates is never also virtual.
        let virtual_mask = robot.virtual_modules() & !simulated;
        let dt_ns = (robot.dt() * 1e9).round() as u64;
        SimNode {
            limits: robot.limits(),
            bus,
            robot,
            cfg,
            joint_of,
            virtual_mask,
            virtual_p: [0.0; 64],
            gate: match cfg.clock {
                SimClock::Gated {
                    timeout_ns,
                    min_period_ns,
                } => SyncGate::new(
                    (simulated | virtual_mask) & !cfg.dead_modules,
                    timeout_ns,
                    min_period_ns,
                ),
                _ => SyncGate::new((simulated | virtual_mask) & !cfg.dead_modules, 0, 0),
            },
            hook: None,
            imu_seq: 0,
            zero: vec![0.0; n],
            pending: Vec::with_capacity(MAX_PENDING),
            next_tick_ns: dt_ns,
            tick: 0,
            rng: SimRng::new(cfg.seed, 0x6e6f_6465), // "node"
            stats: SimNodeStats::default(),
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
    pub fn stats(&self) -> SimNodeStats {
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

    /// Take every received frame (applying commands and scheduling replies), step the
    /// physics if the clock says so (real time: `now_ns` reached the next tick; gated: the
    /// tick's commands are in, see [`SimClock::Gated`]), and send what is due.
    pub fn poll(&mut self, now_ns: u64) -> Result<(), NodeError<B::Error>> {
        while let Some(f) = self.bus.try_recv(now_ns).map_err(NodeError::Bus)? {
            if let Some(h) = self.hook.as_mut() {
                h.on_frame(&f);
            }
            self.handle(&f, now_ns);
        }
        match self.cfg.clock {
            SimClock::Lockstep => {}
            SimClock::RealTime => {
                let dt_ns = (self.robot.dt() * 1e9).round() as u64;
                // Catch up at most a few ticks: a stalled host should not spin the physics.
                let mut n = 0;
                while now_ns >= self.next_tick_ns && n < 4 {
                    self.step_and_report(now_ns, false);
                    self.next_tick_ns += dt_ns;
                    n += 1;
                }
                if now_ns >= self.next_tick_ns {
                    self.next_tick_ns = now_ns + dt_ns;
                }
            }
            SimClock::Gated { .. } => {
                // Replies already due go out before the gate is judged, so that they precede
                // the next SYNC on the bus.
                self.flush(now_ns)?;
                if let Some(timed_out) = self.gate.due(now_ns, self.pending.is_empty()) {
                    if timed_out {
                        self.stats.gate_timeouts += 1;
                    }
                    self.step_and_report(now_ns, timed_out);
                }
            }
        }
        self.flush(now_ns)
    }

    /// When the node next wants to be polled, ns (absolute; may be `<= now_ns` if something
    /// is overdue, e.g. a frame the full transmit queue refused): the earliest queued frame,
    /// and the next tick of the real-time clock or the gated clock's earliest possible SYNC
    /// (its timeout while commands are missing). `None` in [`SimClock::Lockstep`] with nothing
    /// queued: the caller owns the ticks. An event-driven caller sleeps until this or until a
    /// frame arrives.
    pub fn next_wakeup(&self, _now_ns: u64) -> Option<u64> {
        let clock = match self.cfg.clock {
            SimClock::Lockstep => None,
            SimClock::RealTime => Some(self.next_tick_ns),
            SimClock::Gated { .. } => Some(self.gate.next_wakeup()),
        };
        [clock, self.next_due_ns(), self.bus.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }

    /// Step the physics one tick and send the sensor frames and SYNC (lockstep: the caller's
    /// tick; also usable to force a tick under the other clocks).
    pub fn tick(&mut self, now_ns: u64) -> Result<(), NodeError<B::Error>> {
        self.step_and_report(now_ns, false);
        self.flush(now_ns)
    }

    /// Call `hook` before every physics step from now on (a test rig's operator placing the
    /// robot for an episode; it sees every frame the node receives).
    pub fn set_hook(&mut self, hook: Box<dyn StepHook<R> + Send>) {
        self.hook = Some(hook);
    }

    /// The gated clock's state.
    pub fn gate(&self) -> &SyncGate {
        &self.gate
    }

    /// The gated clock's state, mutably (e.g. [`SyncGate::set_first_waits`]).
    pub fn gate_mut(&mut self) -> &mut SyncGate {
        &mut self.gate
    }

    fn step_and_report(&mut self, now_ns: u64, timed_out: bool) {
        if let Some(h) = self.hook.as_mut() {
            h.before_step(&mut self.robot, self.tick);
        }
        self.robot.step();
        self.tick = self.tick.wrapping_add(1);
        self.stats.ticks += 1;
        self.gate.sent(now_ns, timed_out);
        // The protocol's payloads (`ganglion_protocol::sensors`); the constant standard ids
        // cannot make `to_frame` fail, and a frame that did would be dropped, not sent wrong.
        if self.cfg.imu {
            if let Some((q, w)) = self.robot.imu() {
                let att = ImuAttitude {
                    quat: q.map(|x| x as f32),
                };
                let rates = ImuRates {
                    gyro: w.map(|x| x as f32),
                    seq: self.imu_seq,
                };
                self.imu_seq = self.imu_seq.wrapping_add(1);
                if let Ok(f) = att.to_frame() {
                    self.queue(now_ns, f);
                }
                if let Ok(f) = rates.to_frame() {
                    self.queue(now_ns, f);
                }
            }
        }
        if self.cfg.mocap {
            let p = self.robot.mocap();
            if let Ok(f) = (Mocap {
                xy: [p[0] as f32, p[1] as f32],
            })
            .to_frame()
            {
                self.queue(now_ns, f);
            }
        }
        if self.cfg.sync {
            let sync = Sync {
                tick: self.tick,
                // The protocol's SYNC time wraps after 71 minutes, as the master's does.
                time_us: (now_ns / 1000) as u32,
            };
            if let Ok(f) = sync.to_frame() {
                self.queue(now_ns, f);
            }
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
        let bit = 1u64.checked_shl(u32::from(m)).unwrap_or(0);
        let joint = self.joint_of.get(m as usize).copied().flatten();
        if (joint.is_none() && self.virtual_mask & bit == 0) || self.dead(m) {
            return;
        }
        let Some(j) = joint.map(usize::from) else {
            self.handle_virtual(f, m, now_ns);
            return;
        };
        match Command::decode(f.data(), &self.limits) {
            Ok(mut c) => {
                c.p_des += self.zero[j] as f32;
                self.robot.set_command(j, c);
                self.stats.commands += 1;
                self.gate.on_command(m);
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
        // A real module answers every command and special frame with its state (a module
        // that does not: ganglion_bus's fault injector, `silent` or transmit loss).
        let (p, v, t) = self.robot.joint_feedback(j);
        let fb = Feedback {
            module: m,
            p: (p - self.zero[j] + self.rng.noise(self.cfg.position_noise)) as f32,
            v: v as f32,
            t: (t + self.rng.noise(self.cfg.torque_noise)) as f32,
        };
        self.reply(fb, now_ns);
    }

    /// A module the model does not simulate: it is where it was told to be.
    fn handle_virtual(&mut self, f: &Frame, m: u8, now_ns: u64) {
        let Some(p) = self.virtual_p.get_mut(m as usize) else {
            return;
        };
        match Command::decode(f.data(), &self.limits) {
            Ok(c) => {
                *p = c.p_des;
                self.stats.commands += 1;
                self.gate.on_command(m);
            }
            Err(CodecError::Special(Special::SetZero)) => *p = 0.0,
            Err(CodecError::Special(_)) => {}
            Err(CodecError::BadLength { .. }) => {
                self.stats.bad_frames += 1;
                return;
            }
        }
        let p = *p;
        let fb = Feedback {
            module: m,
            p,
            v: 0.0,
            t: 0.0,
        };
        self.reply(fb, now_ns);
    }

    fn reply(&mut self, fb: Feedback, now_ns: u64) {
        if let Some(id) = ids::actuator_fb(fb.module) {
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
            match self.bus.try_send(now_ns, &f) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snake::{PegArray, Serpenoid, SnakeParams, SnakeWorld, JOINTS};
    use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};

    /// A controller on the bus that ticks on SYNC: `compute_ns` after each SYNC it sends the
    /// serpenoid to the 8 planar modules and 0 to the 8 vertical ones (all 16, as the real
    /// controller does). `None`: it never answers.
    struct FakeController {
        bus: MemEndpoint,
        compute_ns: Option<u64>,
        due: Option<(u64, u32)>,
        gait: Serpenoid,
        dt: f64,
        limits: Limits,
        /// (node time of the SYNC, tick) as decoded.
        syncs: Vec<(u64, u32)>,
        /// The planar commands sent after each SYNC, quantised as the node decodes them.
        sent: Vec<[Command; JOINTS]>,
    }

    impl FakeController {
        fn poll(&mut self, now: u64) {
            while let Some(f) = self.bus.try_recv(now).unwrap() {
                if f.id() == ganglion_protocol::Id::Standard(ids::SYNC) {
                    let s = Sync::decode(f.data()).unwrap();
                    self.syncs.push((u64::from(s.time_us) * 1000, s.tick));
                    if let Some(c) = self.compute_ns {
                        self.due = Some((now + c, s.tick));
                    }
                }
            }
            let Some((t, tick)) = self.due else { return };
            if now < t {
                return;
            }
            self.due = None;
            let cmds = self.gait.commands(f64::from(tick + 1) * self.dt);
            let mut q = cmds;
            for (j, c) in cmds.iter().enumerate() {
                let d = c.encode(&self.limits);
                q[j] = Command::decode(&d, &self.limits).unwrap();
                let f = Frame::new(ids::actuator_cmd((2 * j + 1) as u8).unwrap(), &d).unwrap();
                self.bus.try_send(now, &f).unwrap();
            }
            for m in (2..=16u8).step_by(2) {
                let c = Command {
                    p_des: 0.0,
                    v_des: 0.0,
                    kp: 20.0,
                    kd: 0.5,
                    t_ff: 0.0,
                };
                let f = Frame::new(ids::actuator_cmd(m).unwrap(), &c.encode(&self.limits)).unwrap();
                self.bus.try_send(now, &f).unwrap();
            }
            self.sent.push(q);
        }
    }

    /// Run the snake under `clock` against a controller that needs `compute_ns` per tick,
    /// event-driven: time jumps to the earliest of the node's `next_wakeup`, the
    /// controller's due time and the bus's next event, so a wrong `next_wakeup` shows up as
    /// late SYNCs.
    fn run_gated(
        clock: SimClock,
        compute_ns: Option<u64>,
        dead: u64,
        ticks: u32,
    ) -> (SimNode<MemEndpoint, SnakeWorld>, FakeController) {
        let params = SnakeParams::default();
        let gait = Serpenoid::default();
        let world = SnakeWorld::new(params, PegArray::empty(), gait.pose(0.0, [0.0; 2], 0.0), 5);
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut node = SimNode::new(
            bus.endpoint("sim"),
            world,
            SimNodeConfig {
                clock,
                dead_modules: dead,
                ..SimNodeConfig::default()
            },
        );
        let mut ctl = FakeController {
            bus: bus.endpoint("ctl"),
            compute_ns,
            due: None,
            gait,
            dt: params.dt,
            limits: params.desc.limits,
            syncs: Vec::new(),
            sent: Vec::new(),
        };
        let mut now = 0u64;
        while node.ticks() < ticks {
            bus.run_until(now);
            node.poll(now).unwrap();
            ctl.poll(now);
            let next = [
                node.next_wakeup(now),
                ctl.due.map(|d| d.0),
                bus.next_event_ns(),
            ]
            .into_iter()
            .flatten()
            .min()
            .unwrap();
            now = next.max(now + 1);
        }
        // Let the last SYNC reach the controller.
        bus.run_until_idle();
        ctl.poll(bus.now_ns());
        (node, ctl)
    }

    fn intervals(ctl: &FakeController) -> Vec<u64> {
        ctl.syncs.windows(2).map(|w| w[1].0 - w[0].0).collect()
    }

    #[test]
    fn gated_clock_steps_on_the_commands_and_matches_lockstep_bit_for_bit() {
        let params = SnakeParams::default();
        let period = (params.dt * 1e9).round() as u64;
        let clock = SimClock::Gated {
            timeout_ns: 100_000_000,
            min_period_ns: period,
        };
        // Module 5 (planar) and 8 (virtual) are dead: the gate must not wait for them.
        let dead = (1 << 5) | (1 << 8);
        let (node, ctl) = run_gated(clock, Some(1_000_000), dead, 80);
        let st = node.stats();
        assert_eq!(st.gate_timeouts, 0, "{st:?}");
        assert_eq!(ctl.syncs.len(), 80);
        assert!(ctl
            .syncs
            .iter()
            .enumerate()
            .all(|(k, s)| s.1 == k as u32 + 1));
        // Never faster than min_period, and no later either: the commands are in after
        // ~1.2 ms, so every SYNC goes out exactly at the period.
        // (SYNC times are whole microseconds.)
        assert_eq!(ctl.syncs[0].0, period / 1000 * 1000);
        assert!(
            intervals(&ctl).iter().all(|&d| d.abs_diff(period) < 1000),
            "{:?}",
            intervals(&ctl)
        );
        assert_eq!(st.commands, 79 * 14);
        // Same physics as the world stepped in process with the same commands: tick 1 with
        // none, tick k + 1 with those sent on SYNC k.
        let gait = Serpenoid::default();
        let mut reference =
            SnakeWorld::new(params, PegArray::empty(), gait.pose(0.0, [0.0; 2], 0.0), 5);
        reference.set_enabled(2, false);
        reference.step();
        for c in &ctl.sent[..79] {
            reference.step_with(c);
        }
        assert_eq!(node.robot().joint_angles(), reference.joint_angles());
        assert_eq!(node.robot().mocap(), reference.mocap());
    }

    #[test]
    fn gated_clock_follows_a_slow_controller_and_times_out_without_one() {
        let period = 19_634_954;
        let clock = SimClock::Gated {
            timeout_ns: 100_000_000,
            min_period_ns: period,
        };
        // 50 ms of compute per tick: time runs at the controller's pace, no tick lost.
        let (node, ctl) = run_gated(clock, Some(50_000_000), 0, 20);
        assert_eq!(node.stats().gate_timeouts, 0);
        for d in intervals(&ctl) {
            // 50 ms + the SYNC, 16 commands and their replies on the bus (~110 us each).
            assert!((50_000_000..56_000_000).contains(&d), "{d}");
        }
        // No controller: one tick per timeout.
        let (node, ctl) = run_gated(clock, None, 0, 6);
        assert_eq!(node.stats().gate_timeouts, 5);
        assert!(intervals(&ctl).iter().all(|&d| d == 100_000_000));
        // min_period 0: as fast as the controller answers (here 1 ms + the bus).
        let fast = SimClock::Gated {
            timeout_ns: 100_000_000,
            min_period_ns: 0,
        };
        let (node, ctl) = run_gated(fast, Some(1_000_000), 0, 20);
        assert_eq!(node.stats().gate_timeouts, 0);
        for d in intervals(&ctl) {
            assert!((1_000_000..6_000_000).contains(&d), "{d}");
        }
    }

    #[test]
    fn next_wakeup_follows_the_clock() {
        let world = SnakeWorld::new(
            SnakeParams::default(),
            PegArray::empty(),
            Serpenoid::default().pose(0.0, [0.0; 2], 0.0),
            1,
        );
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let node = SimNode::new(bus.endpoint("sim"), world, SimNodeConfig::default());
        assert_eq!(
            node.next_wakeup(0),
            None,
            "lockstep: the caller owns the ticks"
        );
        assert_eq!(node.robot().virtual_modules().count_ones(), 8);
        assert_eq!(
            node.robot().virtual_modules() & 0xAAAA,
            0,
            "odd ids are simulated"
        );
    }
}
