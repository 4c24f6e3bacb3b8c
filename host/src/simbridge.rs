//! hil-sim's snake on the controller's bus: the bridge that answers for the modules the
//! planar model does not simulate and re-encodes hil-sim's sensor payloads as the
//! protocol's, and the constructor of the simulated snake party.

use std::collections::VecDeque;

use ganglion_hil_sim::node::SimRobot;
use ganglion_protocol::actuator::{Command, Feedback, Limits};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use ganglion_protocol::robot::SnakeDescription;
use ganglion_protocol::sensors::{ImuAttitude, Mocap, Sync};

/// Puts hil-sim's snake (8 planar modules, odd ids) in front of a controller that drives all
/// 16 modules and decodes `ganglion_protocol::sensors` payloads:
///
/// - the modules the simulation does not model (even ids 2..=16, the vertical joints of the
///   planar model) answer every command with feedback at the commanded angle;
/// - hil-sim's own SYNC (4-byte tick), IMU (i16/32767) and mocap (i24 10 µm) payloads are
///   re-encoded as the protocol's Sync (tick + time µs), ImuAttitude (Q14) and Mocap (i32 µm).
///
/// When hil-sim sends the protocol's payloads itself, turn `translate_wire` off.
pub struct SimBridge<B: CanBus> {
    inner: B,
    pending: VecDeque<Frame>,
    limits: Limits,
    /// Module ids (bit m) answered here instead of by the simulation.
    pub virtual_modules: u64,
    /// Virtual modules that stop answering (bit m), for fault tests.
    pub silent: u64,
    /// Time stamped into re-encoded SYNC frames, ns (set by the caller each poll).
    pub now_ns: u64,
    /// Re-encode hil-sim's sensor payloads (turn off once hil-sim sends the protocol's).
    pub translate_wire: bool,
}

impl<B: CanBus> SimBridge<B> {
    /// Bridge for the snake on `inner`.
    pub fn snake(inner: B) -> Self {
        let mut virt = 0u64;
        for m in (2..=16).step_by(2) {
            virt |= 1 << m;
        }
        SimBridge {
            inner,
            pending: VecDeque::new(),
            limits: SnakeDescription::PAPER.limits,
            virtual_modules: virt,
            silent: 0,
            now_ns: 0,
            translate_wire: true,
        }
    }

    fn translate(&self, f: &Frame) -> Frame {
        use ganglion_hil_sim::wire;
        if !self.translate_wire || f.id().is_extended() {
            return *f;
        }
        let d = f.data();
        let out = match f.id().raw() as u16 {
            ids::SYNC => wire::decode_sync(d).ok().and_then(|tick| {
                Sync {
                    tick,
                    time_us: (self.now_ns / 1000) as u32,
                }
                .to_frame()
                .ok()
            }),
            ids::IMU => wire::decode_imu(d).ok().and_then(|q| {
                ImuAttitude {
                    quat: [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32],
                }
                .to_frame()
                .ok()
            }),
            ids::MOCAP => wire::decode_mocap(d).ok().and_then(|m| {
                Mocap {
                    xy: [m[0] as f32, m[1] as f32],
                }
                .to_frame()
                .ok()
            }),
            _ => None,
        };
        out.unwrap_or(*f)
    }
}

impl<B: CanBus> CanBus for SimBridge<B> {
    type Error = B::Error;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<B::Error>> {
        let f = self.translate(frame);
        self.inner.try_send(&f)
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, B::Error> {
        // Flush the virtual modules' answers first.
        while let Some(f) = self.pending.front() {
            match self.inner.try_send(f) {
                Ok(()) => {
                    self.pending.pop_front();
                }
                Err(_) => break,
            }
        }
        let f = self.inner.try_recv()?;
        if let Some(f) = &f {
            if let Some(m) = ids::cmd_module(f.id()) {
                let bit = 1u64.checked_shl(u32::from(m)).unwrap_or(0);
                if self.virtual_modules & bit != 0 && self.silent & bit == 0 {
                    if let Ok(c) = Command::decode(f.data(), &self.limits) {
                        let fb = Feedback {
                            module: m,
                            p: c.p_des,
                            v: 0.0,
                            t: 0.0,
                        };
                        if let Some(id) = ids::actuator_fb(m) {
                            if let Ok(ff) = Frame::new(id, &fb.encode(&self.limits)) {
                                self.pending.push_back(ff);
                            }
                        }
                    }
                }
            }
        }
        Ok(f)
    }
}

/// The simulated snake on a bus, behind a [`SimBridge`].
pub type SnakeSim<B> =
    ganglion_hil_sim::node::SimNode<SimBridge<B>, ganglion_hil_sim::snake::SnakeWorld>;

/// The snake simulator (open ground unless `pegs`) on `bus`, ticking in lockstep (the
/// caller calls `tick`) or on its own clock.
pub fn snake_sim<B: CanBus>(bus: B, pegs: bool, seed: u64, lockstep: bool) -> SnakeSim<B> {
    use ganglion_hil_sim::node::{Clock as SimClock, NodeConfig as SimConfig, SimNode};
    use ganglion_hil_sim::snake::{PegArray, PegArrayParams, Serpenoid, SnakeParams, SnakeWorld};
    let peg_array = if pegs {
        PegArray::generate(&PegArrayParams::default(), seed)
    } else {
        PegArray::empty()
    };
    let pose = Serpenoid::default().pose(0.0, [0.0, 0.0], 0.0);
    let world = SnakeWorld::new(SnakeParams::default(), peg_array, pose, seed);
    let cfg = SimConfig {
        clock: if lockstep {
            SimClock::Lockstep
        } else {
            SimClock::RealTime
        },
        seed,
        ..SimConfig::default()
    };
    SimNode::new(SimBridge::snake(bus), world, cfg)
}

/// Period of a simulated robot's tick, ns.
pub fn sim_period_ns<R: SimRobot>(r: &R) -> u64 {
    (r.dt() * 1e9).round() as u64
}
