//! hil-sim's snake on the controller's bus, and the constructor of the simulated snake party.
//!
//! hil-sim now does on its own what this bridge used to do for the host: its `SimNode`
//! answers for the 8 vertical modules the planar model does not simulate (feedback at the
//! commanded angle) and sends the protocol's SYNC, IMU and mocap payloads
//! (`ganglion_protocol::sensors`). [`SimBridge`] is therefore a pass-through, kept with its
//! old public surface so that its users compile unchanged; only [`SimBridge::silent`] still
//! acts (a fault injector that drops the chosen modules' feedback).

use ganglion_hil_sim::node::SimRobot;
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;

/// The simulator's bus adapter: passes every frame through, except the feedback of the
/// modules in [`SimBridge::silent`].
pub struct SimBridge<B: CanBus> {
    inner: B,
    /// Deprecated, no effect: hil-sim's `SimNode` answers for the unsimulated modules itself
    /// (`SimRobot::virtual_modules`). Kept so existing code that sets it compiles.
    pub virtual_modules: u64,
    /// Modules (bit m) whose feedback frames the bridge drops, for fault tests (any module,
    /// simulated or virtual; for a module that is also limp use `NodeConfig::dead_modules`).
    pub silent: u64,
    /// Deprecated, no effect: hil-sim stamps its SYNC frames with the `now` it is ticked at.
    /// Kept so existing code that sets it compiles.
    pub now_ns: u64,
    /// Deprecated, no effect: hil-sim sends the protocol's payloads, there is nothing to
    /// re-encode. Kept so existing code that sets it compiles.
    pub translate_wire: bool,
}

impl<B: CanBus> SimBridge<B> {
    /// Bridge for the snake on `inner` (a pass-through; see the module doc).
    pub fn snake(inner: B) -> Self {
        SimBridge {
            inner,
            virtual_modules: 0,
            silent: 0,
            now_ns: 0,
            translate_wire: false,
        }
    }

    /// The bus underneath.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }
}

impl<B: CanBus> CanBus for SimBridge<B> {
    type Error = B::Error;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<B::Error>> {
        if let Some(m) = ids::fb_module(frame.id()) {
            if self.silent & 1u64.checked_shl(u32::from(m)).unwrap_or(0) != 0 {
                // Swallowed as if sent: a silent module, not a full queue.
                return Ok(());
            }
        }
        self.inner.try_send(frame)
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, B::Error> {
        self.inner.try_recv()
    }
}

/// The simulated snake on a bus, behind a [`SimBridge`].
pub type SnakeSim<B> =
    ganglion_hil_sim::node::SimNode<SimBridge<B>, ganglion_hil_sim::snake::SnakeWorld>;

/// The snake simulator (open ground unless `pegs`) on `bus`, ticking in lockstep (the
/// caller calls `tick`) or on its own clock.
pub fn snake_sim<B: CanBus>(bus: B, pegs: bool, seed: u64, lockstep: bool) -> SnakeSim<B> {
    use ganglion_hil_sim::node::Clock as SimClock;
    let clock = if lockstep {
        SimClock::Lockstep
    } else {
        SimClock::RealTime
    };
    snake_sim_with(bus, pegs, seed, clock)
}

/// The snake simulator on `bus` under `clock` (e.g. gated lockstep against a controller
/// ticking on its SYNC, on a real interface).
pub fn snake_sim_with<B: CanBus>(
    bus: B,
    pegs: bool,
    seed: u64,
    clock: ganglion_hil_sim::node::Clock,
) -> SnakeSim<B> {
    use ganglion_hil_sim::node::{NodeConfig as SimConfig, SimNode};
    use ganglion_hil_sim::snake::{PegArrayParams, Serpenoid, SnakeParams};
    let pegs = pegs.then(PegArrayParams::default);
    let pose = Serpenoid::default().pose(0.0, [0.0, 0.0], 0.0);
    let world =
        ganglion_hil_sim::world::build_snake(SnakeParams::default(), pegs.as_ref(), pose, seed);
    let cfg = SimConfig {
        clock,
        seed,
        ..SimConfig::default()
    };
    SimNode::new(SimBridge::snake(bus), world, cfg)
}

/// Period of a simulated robot's tick, ns.
pub fn sim_period_ns<R: SimRobot>(r: &R) -> u64 {
    (r.dt() * 1e9).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use ganglion_protocol::actuator::{Command, Feedback};
    use ganglion_protocol::mem::{BusConfig, MemBus};
    use ganglion_protocol::robot::SnakeDescription;
    use ganglion_protocol::sensors::{Mocap, Sync};

    /// Through the pass-through the controller sees all 16 modules answer and decodes the
    /// simulator's SYNC and mocap with the protocol's codecs; `silent` still mutes modules.
    #[test]
    fn all_sixteen_modules_answer_and_payloads_are_the_protocols() {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut sim = snake_sim(bus.endpoint("sim"), false, 1, true);
        sim.bus_mut().silent = 1 << 3;
        let mut ctl = bus.endpoint("ctl");
        let l = SnakeDescription::PAPER.limits;
        let c = Command {
            p_des: 0.25,
            v_des: 0.0,
            kp: 20.0,
            kd: 0.5,
            t_ff: 0.0,
        };
        for m in 1..=16u8 {
            let f = Frame::new(ids::actuator_cmd(m).unwrap(), &c.encode(&l)).unwrap();
            ctl.try_send(&f).unwrap();
        }
        bus.run_until_idle();
        let now = bus.now_ns();
        sim.poll(now).unwrap();
        bus.run_until(now + 100_000);
        sim.poll(bus.now_ns()).unwrap();
        let t = bus.run_until_idle();
        sim.tick(t).unwrap();
        bus.run_until_idle();
        let (mut answered, mut sync, mut mocap) = (0u32, None, None);
        while let Some(f) = ctl.try_recv().unwrap() {
            if let Some(m) = ids::fb_module(f.id()) {
                answered |= 1 << m;
                let fb = Feedback::decode(f.data(), &l).unwrap();
                if m % 2 == 0 {
                    assert!((fb.p - 0.25).abs() < 1e-3, "virtual module {m}: {fb:?}");
                }
            } else if f.id() == ganglion_protocol::Id::Standard(ids::SYNC) {
                sync = Some(Sync::decode(f.data()).unwrap());
            } else if f.id() == ganglion_protocol::Id::Standard(ids::MOCAP) {
                mocap = Some(Mocap::decode(f.data()).unwrap());
            }
        }
        assert_eq!(answered, 0x1fffe & !(1 << 3));
        assert_eq!(
            sync,
            Some(Sync {
                tick: 1,
                time_us: (t / 1000) as u32
            })
        );
        let p = sim.robot().mocap();
        let m = mocap.unwrap().xy;
        assert!((f64::from(m[0]) - p[0]).abs() < 2e-6 && (f64::from(m[1]) - p[1]).abs() < 2e-6);
    }
}
