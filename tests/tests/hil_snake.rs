//! HIL: the soft controller drives hil-sim's snake (physics) over the bus: the simulator's
//! 16 modules (8 simulated planar joints, 8 virtual ones) answer its commands. No deadline
//! missed, no watchdog trip, the snake advances (forward, along its start axis). On the in-memory bus the simulator keeps real
//! time on its own clock; over an interface it is the SYNC master in gated lockstep.

use ganglion_host::snake::eval::{forward_progress, travel_direction};
use ganglion_protocol::msg::Mode;
use ganglion_rig::{Banks, RobotKind, RobotParty};
use ganglion_tests::Hil;

#[test]
fn controller_drives_the_simulated_snake() {
    let mut banks = Banks::new();
    let mut hil = Hil::new(&mut banks, RobotKind::Snake, Mode::Baseline).unwrap();
    // Forward = along the body's tail-to-head axis at the start (the snake eval's
    // definition): sideways sway or a turn-away is no progress.
    let (start, dir) = match &hil.robot {
        RobotParty::Snake(sim) => (sim.robot().mocap(), travel_direction(sim.robot())),
        _ => unreachable!(),
    };
    let secs = 4;
    let target = (0.9 * secs as f64 / (std::f64::consts::PI / 160.0)) as u32;
    hil.run_for(secs * 1_000_000_000, None).unwrap();
    // In gated lockstep on a slow machine (the emulated VM) time runs slower than the wall
    // clock: give it up to a minute for the same number of ticks.
    let mut spent = secs;
    while hil.stats().ticks < target && spent < 60 {
        hil.run_for(1_000_000_000, None).unwrap();
        spent += 1;
    }
    let (end, sim_stats) = match &hil.robot {
        RobotParty::Snake(sim) => (sim.robot().mocap(), sim.stats()),
        _ => unreachable!(),
    };
    let st = hil.stats();
    let forward = forward_progress(dir, start, end);
    println!("snake: moved {forward:.3} m forward; controller {st:?}; sim {sim_stats:?}");
    assert!(st.ticks >= target, "{st:?}");
    assert_eq!((st.overruns, st.trips), (0, 0), "{st:?}");
    assert!(
        sim_stats.commands >= 8 * u64::from(st.ticks) - 16,
        "{sim_stats:?}"
    );
    // About 0.26 m is expected in 4 s on open ground; 0.1 m is well clear of a snake that
    // only sways in place.
    assert!(forward >= 0.1, "the snake did not advance: {forward:.3} m");
}
