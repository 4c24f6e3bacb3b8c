//! The snake behind the in-memory bus: a minimal controller endpoint sends the serpenoid as
//! MIT frames on every SYNC; the run must match the in-process world fed the same
//! (quantised) commands bit for bit.

use ganglion_bus::mem::{BusConfig, MemBus};
use ganglion_hil_sim::node::{SimNode, SimNodeConfig};
use ganglion_hil_sim::snake::*;
use ganglion_protocol::actuator::{Command, Feedback};
use ganglion_protocol::frame::{CanBus, Frame};
use ganglion_protocol::ids;
use ganglion_protocol::sensors::{Mocap, Sync};

fn quantised(c: &[Command; JOINTS], l: &ganglion_protocol::actuator::Limits) -> [Command; JOINTS] {
    c.map(|x| Command::decode(&x.encode(l), l).unwrap())
}

#[test]
fn lockstep_over_mem_bus_matches_in_process() {
    let params = SnakeParams::default();
    let gait = Serpenoid::default();
    let pegs = PegArray::generate(&PegArrayParams::default(), 4);
    let pose = gait.pose(0.0, [0.0, 0.0], 0.0);
    let limits = params.desc.limits;
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut node = SimNode::new(
        bus.endpoint("sim"),
        SnakeWorld::new(params, pegs.clone(), pose, 3),
        SimNodeConfig {
            // One simulated and one virtual (even, vertical) module dead.
            dead_modules: (1 << 5) | (1 << 6),
            ..SimNodeConfig::default()
        },
    );
    let mut ctrl = bus.endpoint("ctrl");
    let mut reference = SnakeWorld::new(params, pegs, pose, 3);
    reference.set_enabled(2, false); // module 5 is dead
    let mut fb_seen = [0u32; 17];
    let mut syncs = 0;
    for tick in 0..60u32 {
        // Controller: on SYNC (or at start) send the commands for the next tick.
        let t = (tick + 1) as f64 * params.dt;
        let cmds = gait.commands(t);
        for (j, c) in cmds.iter().enumerate() {
            let f = Frame::new(
                ids::actuator_cmd((2 * j + 1) as u8).unwrap(),
                &c.encode(&limits),
            )
            .unwrap();
            ctrl.try_send(bus.now_ns(), &f).unwrap();
        }
        // The even modules, which the planar model does not simulate, answer too.
        for m in (2..=16u8).step_by(2) {
            let c = Command {
                p_des: 0.05 * f32::from(m) - 0.4,
                v_des: 0.0,
                kp: 20.0,
                kd: 0.5,
                t_ff: 0.0,
            };
            let f = Frame::new(ids::actuator_cmd(m).unwrap(), &c.encode(&limits)).unwrap();
            ctrl.try_send(bus.now_ns(), &f).unwrap();
        }
        bus.run_until_idle();
        node.poll(bus.now_ns()).unwrap();
        bus.run_until(bus.now_ns() + 100_000);
        node.poll(bus.now_ns()).unwrap();
        bus.run_until_idle();
        let tick_ns = bus.now_ns();
        node.tick(tick_ns).unwrap();
        bus.run_until_idle();
        reference.step_with(&quantised(&cmds, &limits));
        while let Some(f) = ctrl.try_recv(bus.now_ns()).unwrap() {
            if let Some(m) = ids::fb_module(f.id()) {
                let fb = Feedback::decode(f.data(), &limits).unwrap();
                assert_eq!(fb.module, m);
                fb_seen[m as usize] += 1;
                if m % 2 == 0 {
                    // Quantised twice (command and feedback): within two steps of 16 bits.
                    assert!((fb.p - (0.05 * f32::from(m) - 0.4)).abs() < 1e-3, "{fb:?}");
                    assert!(fb.v.abs() < 0.02 && fb.t.abs() < 0.01, "{fb:?}");
                }
            } else if f.id() == ganglion_protocol::Id::Standard(ids::SYNC) {
                syncs += 1;
                let s = Sync::decode(f.data()).unwrap();
                assert_eq!(s.tick, tick + 1);
                assert_eq!(u64::from(s.time_us), tick_ns / 1000);
            } else if f.id() == ganglion_protocol::Id::Standard(ids::MOCAP) {
                let m = Mocap::decode(f.data()).unwrap().xy;
                let r = reference.mocap();
                // f32 metres: 2 um of rounding within a few metres of the origin.
                assert!(
                    (f64::from(m[0]) - r[0]).abs() < 2e-6 && (f64::from(m[1]) - r[1]).abs() < 2e-6
                );
            }
        }
    }
    assert_eq!(syncs, 60);
    assert_eq!(fb_seen[1], 60);
    assert_eq!(fb_seen[5], 0, "dead module answers nothing");
    assert_eq!(fb_seen[6], 0, "dead virtual module answers nothing");
    for m in [2, 4, 8, 10, 12, 14, 16] {
        assert_eq!(fb_seen[m], 60, "virtual module {m}");
    }
    assert_eq!(node.stats().commands, 60 * 14);
    assert_eq!(node.robot().mocap(), reference.mocap());
    assert_eq!(node.robot().joint_angles(), reference.joint_angles());
}
