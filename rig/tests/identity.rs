//! What is trained is what is deployed: the same robot, controller and seed give the same
//! trajectory whether the parties talk over the in-memory bus on the rig's scheduler or over
//! a bare wire in process (frames handed across directly, no bit timing, no arbitration, no
//! scheduler), bit for bit, for both robots.
//!
//! The wire run is the in-process reference: each control period the robot steps and reports
//! (IMU, mocap, SYNC), the controller ticks on the SYNC and commands, the modules answer. On
//! the bus the same exchange happens spread over the frames' real transmission times, paced
//! by the one SyncGate. Any frame the bus lost, reordered across a tick or delivered late
//! would change a command and so the trajectory.
//!
//! Between these runs and the in-process *training* environment (host/src/env/hexapod.rs)
//! one difference remains by design: the environment hands the world its commands and reads
//! its joint states as floats, where the bus carries them through the MIT actuator codec
//! (16-bit position, 12-bit velocity/torque/gains; docs/ARCHITECTURE.md §2); it is bounded by
//! the codec's resolution, not by the rig.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use ganglion_bus::mem::{BusConfig, MemBus};
use ganglion_hil_sim::hexapod::Terrain;
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::msg::Mode;
use ganglion_rig::hexapod::{HexapodSim, HexapodSimConfig};
use ganglion_rig::robots::snake_sim;
use ganglion_rig::{node_config, Banks, Party, RobotKind, Scheduler, SoftController};

/// One end of a bare wire: what one end sends, the other receives, at once, in order.
struct Wire {
    rx: Arc<Mutex<VecDeque<Frame>>>,
    tx: Arc<Mutex<VecDeque<Frame>>>,
}

fn wire() -> (Wire, Wire) {
    let a = Arc::new(Mutex::new(VecDeque::new()));
    let b = Arc::new(Mutex::new(VecDeque::new()));
    (
        Wire {
            rx: a.clone(),
            tx: b.clone(),
        },
        Wire { rx: b, tx: a },
    )
}

impl CanBus for Wire {
    type Error = ();
    fn try_send(&mut self, _now: u64, f: &Frame) -> Result<(), TxError<()>> {
        self.tx.lock().unwrap().push_back(*f);
        Ok(())
    }
    fn try_recv(&mut self, _now: u64) -> Result<Option<Frame>, ()> {
        Ok(self.rx.lock().unwrap().pop_front())
    }
}

const HEX_PERIOD: u64 = 20_000_000;
const TICKS: u32 = 150;

/// Polls `robot` and `ctl` back and forth at `now` until neither has anything to say.
fn settle(robot: &mut dyn Party, ctl: &mut dyn Party, now: u64) {
    for _ in 0..4 {
        robot.poll(now).unwrap();
        ctl.poll(now).unwrap();
    }
}

fn hexapod_sim_config() -> HexapodSimConfig {
    HexapodSimConfig {
        terrain: Terrain::Slope(10.0),
        seed: 7,
        ..HexapodSimConfig::default()
    }
}

#[test]
fn hexapod_same_trajectory_over_the_bus_and_in_process() {
    // Over the in-memory bus on the scheduler.
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut banks = Banks::new();
    let cfg = node_config(RobotKind::Hexapod, Mode::Baseline, true);
    let mut ctl = SoftController::new(cfg, &mut banks, bus.endpoint("controller"));
    let mut sim = HexapodSim::new(bus.endpoint("robot"), hexapod_sim_config());
    let mut sched = Scheduler::virtual_time(bus);
    let mut on_bus = Vec::new();
    while on_bus.len() < TICKS as usize {
        let before = sim.stats().ticks;
        sched
            .step(&mut [&mut sim as &mut dyn Party, &mut ctl], u64::MAX)
            .unwrap();
        if sim.stats().ticks != before {
            on_bus.push((sim.world().body_position(), sim.world().roll_pitch()));
        }
    }
    assert_eq!(sim.stats().timeouts, 0, "every tick went on the commands");

    // Over a bare wire, in process: one exchange per control period.
    let (a, b) = wire();
    let mut banks2 = Banks::new();
    let mut ctl2 = SoftController::new(cfg, &mut banks2, a);
    let mut sim2 = HexapodSim::new(b, hexapod_sim_config());
    let mut direct = Vec::new();
    for k in 1..=u64::from(TICKS) {
        let before = sim2.stats().ticks;
        settle(&mut sim2, &mut ctl2, k * HEX_PERIOD);
        assert_eq!(sim2.stats().ticks, before + 1, "one step per period");
        direct.push((sim2.world().body_position(), sim2.world().roll_pitch()));
    }
    // The bus run stops at the robot's last step, before the controller's tick on that SYNC.
    assert_eq!(ctl.stats().ticks + 1, ctl2.stats().ticks);
    assert_eq!(
        (ctl.stats().overruns, ctl.stats().trips),
        (0, 0),
        "{:?}",
        ctl.stats()
    );
    // The robot is not at rest (a frozen trajectory would be identical trivially).
    assert!(direct.windows(2).filter(|w| w[0] != w[1]).count() > 100);
    // Bit for bit.
    assert_eq!(on_bus, direct);
}

#[test]
fn snake_same_trajectory_over_the_bus_and_in_process() {
    let period = (core::f64::consts::PI / 160.0 * 1e9).round() as u64;
    let gated = ganglion_hil_sim::node::SimClock::Gated {
        timeout_ns: 500_000_000,
        min_period_ns: period,
    };
    let cfg = node_config(RobotKind::Snake, Mode::Baseline, true);
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut banks = Banks::new();
    let mut ctl = SoftController::new(cfg, &mut banks, bus.endpoint("controller"));
    let mut sim = snake_sim(bus.endpoint("robot"), true, 5, gated);
    let mut sched = Scheduler::virtual_time(bus);
    let mut on_bus = Vec::new();
    while on_bus.len() < TICKS as usize {
        let before = sim.ticks();
        sched
            .step(&mut [&mut sim as &mut dyn Party, &mut ctl], u64::MAX)
            .unwrap();
        if sim.ticks() != before {
            on_bus.push((sim.robot().mocap(), sim.robot().joint_angles()));
        }
    }
    assert_eq!(sim.stats().gate_timeouts, 0);

    let (a, b) = wire();
    let mut banks2 = Banks::new();
    let mut ctl2 = SoftController::new(cfg, &mut banks2, a);
    let mut sim2 = snake_sim(b, true, 5, gated);
    let mut direct = Vec::new();
    for k in 1..=u64::from(TICKS) {
        let before = sim2.ticks();
        settle(&mut sim2, &mut ctl2, k * period);
        assert_eq!(sim2.ticks(), before + 1, "one step per period");
        direct.push((sim2.robot().mocap(), sim2.robot().joint_angles()));
    }
    // The snake moved (a standing-still snake would be identical trivially).
    let (first, last) = (direct[0].0, direct[direct.len() - 1].0);
    assert!(
        (last[0] - first[0]).hypot(last[1] - first[1]) > 0.01,
        "{first:?} -> {last:?}"
    );
    assert_eq!(on_bus, direct);
}
