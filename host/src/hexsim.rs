//! The simulated hexapod (hil-sim's rapier model) as a party on the controller's bus: 18
//! virtual modules, the IMU and motion-capture nodes, the SYNC master in gated lockstep, and
//! the test rig's "operator" that places the robot in each online-training episode's start
//! stance.
//!
//! ```text
//!  controller ── commands ─────────────┐
//!             ── CtrlMsg::Episode ──┐  │   EpisodeTap: remembers each module's last
//!                                   v  v   command and the announced episode start
//!  SimNode (modules answer, physics) <─ tap <─ bus
//!  gate: all 18 commands of the tick in (or timeout), >= one period since the last SYNC
//!        -> [episode announced: rebuild the world in the commanded stance, drop it on the
//!            ground, turned by yaw_step] -> step -> IMU, mocap, SYNC
//! ```
//!
//! Gated lockstep makes time run as fast as the slowest party and no faster than real time
//! (`min_period_ns`), so a slow machine (the emulated vcan VM) slows time instead of making
//! the controller miss deadlines, and a run on the in-memory bus repeats bit for bit.

use ganglion_hil_sim::hexapod::{HexapodParams, HexapodWorld, Terrain};
use ganglion_hil_sim::node::{Clock as SimClock, NodeConfig as SimConfig, SimNode};
use ganglion_hil_sim::world::HexapodSetup;
use ganglion_protocol::actuator::{Command, Limits};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use ganglion_protocol::msg::CtrlMsg;
use ganglion_protocol::robot::HexapodDescription;
use ganglion_protocol::transfer::Reassembler;

use crate::simbridge::SimBridge;

/// Joints of the hexapod.
pub const JOINTS: usize = 18;

/// Watches the controller's traffic for the rig: each module's last command and the
/// episode starts the controller announces.
pub struct EpisodeTap<B: CanBus> {
    inner: B,
    node: u8,
    first_module: u8,
    limits: Limits,
    reasm: Reassembler<64, 1>,
    /// Last command received per joint.
    pub last: [Option<Command>; JOINTS],
    /// Episode announced (index, first tick), waiting for its commands.
    pub announced: Option<(u32, u32)>,
    /// Joints (bit j) commanded since the announcement.
    pub commanded: u32,
}

impl<B: CanBus> EpisodeTap<B> {
    /// Tap `inner` for controller `node`'s announcements.
    pub fn new(inner: B, node: u8, desc: &HexapodDescription) -> Self {
        EpisodeTap {
            inner,
            node,
            first_module: desc.first_module_id,
            limits: desc.limits,
            reasm: Reassembler::new(),
            last: [None; JOINTS],
            announced: None,
            commanded: 0,
        }
    }

    /// The wrapped bus.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }

    fn inspect(&mut self, f: &Frame) {
        if let Some(m) = ids::cmd_module(f.id()) {
            let j = m.wrapping_sub(self.first_module) as usize;
            if j < JOINTS {
                if let Ok(c) = Command::decode(f.data(), &self.limits) {
                    self.last[j] = Some(c);
                    if self.announced.is_some() {
                        self.commanded |= 1 << j;
                    }
                }
            }
        } else if Some(f.id()) == ids::heartbeat(self.node) {
            if let Ok(Some(t)) = self.reasm.push(f) {
                if let Ok(CtrlMsg::Episode { index, tick, .. }) = CtrlMsg::decode(t.payload) {
                    self.announced = Some((index, tick));
                    self.commanded = 0;
                }
            }
        }
    }
}

impl<B: CanBus> CanBus for EpisodeTap<B> {
    type Error = B::Error;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<B::Error>> {
        self.inner.try_send(frame)
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, B::Error> {
        let f = self.inner.try_recv()?;
        if let Some(f) = &f {
            self.inspect(f);
        }
        Ok(f)
    }
}

/// Settings of the simulated hexapod party.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HexapodSimConfig {
    /// Ground.
    pub terrain: Terrain,
    /// Seed of the world, the rocks and the module noise.
    pub seed: u64,
    /// Controller node whose episode announcements place the robot.
    pub node: u8,
    /// Longest wait for a tick's commands before the next SYNC, ns.
    pub timeout_ns: u64,
    /// Shortest tick, ns (never faster than the robot's real period).
    pub min_period_ns: u64,
    /// Yaw added at every episode start, rad (docs/ARCHITECTURE.md §3: π/4).
    pub yaw_step: f32,
}

impl Default for HexapodSimConfig {
    fn default() -> Self {
        HexapodSimConfig {
            terrain: Terrain::Flat,
            seed: 1,
            node: 0,
            timeout_ns: 500_000_000,
            min_period_ns: 20_000_000,
            yaw_step: core::f32::consts::FRAC_PI_4,
        }
    }
}

/// Counters of the party.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HexapodSimStats {
    /// Physics ticks (SYNCs sent).
    pub ticks: u64,
    /// Ticks whose SYNC went out on the timeout, not on the commands.
    pub timeouts: u64,
    /// Episode starts the robot was placed for.
    pub placements: u64,
}

/// The simulated hexapod on the bus.
pub struct HexapodSim<B: CanBus> {
    sim: SimNode<EpisodeTap<SimBridge<B>>, HexapodWorld>,
    params: HexapodParams,
    cfg: HexapodSimConfig,
    sent_at: Option<u64>,
    commands_at_sync: u64,
    stats: HexapodSimStats,
}

impl<B: CanBus> HexapodSim<B> {
    /// The robot standing in the default stance on `cfg.terrain`, on `bus`.
    pub fn new(bus: B, cfg: HexapodSimConfig) -> Self {
        let desc = HexapodDescription::PAPER;
        // hil-sim's one hexapod builder, as the training environment's
        // (host/src/env/hexapod.rs): a policy meets the same physics and placement in process
        // and on the bus. The rocks come from the party's seed.
        let params = HexapodSetup::new(desc, cfg.terrain, cfg.seed).params();
        let world = ganglion_hil_sim::world::standing_hexapod(params, cfg.seed);
        let mut bridge = SimBridge::snake(bus);
        bridge.virtual_modules = 0; // every hexapod joint is simulated
        let tap = EpisodeTap::new(bridge, cfg.node, &desc);
        let sim = SimNode::new(
            tap,
            world,
            SimConfig {
                clock: SimClock::Lockstep,
                seed: cfg.seed,
                ..SimConfig::default()
            },
        );
        HexapodSim {
            sim,
            params,
            cfg,
            sent_at: None,
            commands_at_sync: 0,
            stats: HexapodSimStats::default(),
        }
    }

    /// The world.
    pub fn world(&self) -> &HexapodWorld {
        self.sim.robot()
    }

    /// The simulator node (module counters).
    pub fn node(&self) -> &SimNode<EpisodeTap<SimBridge<B>>, HexapodWorld> {
        &self.sim
    }

    /// Counters.
    pub fn stats(&self) -> HexapodSimStats {
        self.stats
    }

    /// Place the robot in the announced episode's stance once all its commands are in.
    fn place_if_announced(&mut self) {
        let tap = self.sim.bus_mut();
        if tap.announced.is_none() || tap.commanded != (1 << JOINTS) - 1 {
            return;
        }
        let last = tap.last;
        tap.announced = None;
        tap.commanded = 0;
        let mut q = [[0.0f32; 3]; 6];
        for (j, c) in last.iter().enumerate() {
            if let Some(c) = c {
                q[j / 3][j % 3] = c.p_des;
            }
        }
        self.stats.placements += 1;
        let yaw = (self.stats.placements as f64 * self.cfg.yaw_step as f64)
            .rem_euclid(core::f64::consts::TAU) as f32;
        let seed = self.cfg.seed ^ self.stats.placements.wrapping_mul(0x9E37_79B9);
        let mut w = ganglion_hil_sim::world::build_hexapod(self.params, &q, yaw, seed);
        for (j, c) in last.iter().enumerate() {
            if let Some(c) = c {
                w.set_command(j, *c);
            }
        }
        *self.sim.robot_mut() = w;
    }

    /// Take frames, answer them, and step + send SYNC when the gate opens. Returns when it
    /// wants to run again.
    pub fn poll(&mut self, now: u64) -> anyhow::Result<Option<u64>> {
        self.sim.bus_mut().inner_mut().now_ns = now;
        self.sim
            .poll(now)
            .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
        let got = self.sim.stats().commands - self.commands_at_sync;
        let (due, timeout) = match self.sent_at {
            None => (now >= self.cfg.min_period_ns, false),
            Some(t) => {
                let waited = now.saturating_sub(t);
                let all = got >= JOINTS as u64;
                let timeout = waited >= self.cfg.timeout_ns;
                (waited >= self.cfg.min_period_ns && (all || timeout), !all)
            }
        };
        if due {
            self.place_if_announced();
            if timeout {
                self.stats.timeouts += 1;
            }
            self.sim
                .tick(now)
                .map_err(|e| anyhow::anyhow!("simulator: {e}"))?;
            self.stats.ticks += 1;
            self.sent_at = Some(now);
            self.commands_at_sync = self.sim.stats().commands;
        }
        let gate = match self.sent_at {
            None => self.cfg.min_period_ns,
            Some(t) => {
                let earliest = t + self.cfg.min_period_ns;
                if now < earliest {
                    earliest
                } else {
                    // Waiting for commands: look again soon.
                    now + 200_000
                }
            }
        };
        Ok(Some(self.sim.next_due_ns().map_or(gate, |d| d.min(gate))))
    }
}
