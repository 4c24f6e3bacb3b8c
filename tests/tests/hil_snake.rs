//! HIL: the soft controller drives hil-sim's snake (physics) over the bus: the simulator's
//! 16 modules (8 simulated planar joints, 8 virtual ones) answer its commands. No deadline
//! missed, no watchdog trip, the snake moves. On the in-memory bus the simulator keeps real
//! time on its own clock; over an interface it is the SYNC master in gated lockstep.

use ganglion_host::softctl::{Banks, Robot, RobotParty};
use ganglion_protocol::msg::Mode;
use ganglion_tests::Hil;

#[test]
fn controller_drives_the_simulated_snake() {
    let mut banks = Banks::new();
    let mut hil = Hil::new(&mut banks, Robot::Snake, Mode::Baseline).unwrap();
    let start = match &hil.rig.robot {
        RobotParty::Snake { sim, .. } => sim.robot().mocap(),
        _ => unreachable!(),
    };
    let secs = 4;
    let target = (0.9 * secs as f64 / (std::f64::consts::PI / 160.0)) as u32;
    hil.run_for(secs * 1_000_000_000, None).unwrap();
    // In gated lockstep on a slow machine (the emulated VM) time runs slower than the wall
    // clock: give it up to a minute for the same number of ticks.
    let mut spent = secs;
    while hil.rig.ctl.stats().ticks < target && spent < 60 {
        hil.run_for(1_000_000_000, None).unwrap();
        spent += 1;
    }
    let (end, sim_stats) = match &hil.rig.robot {
        RobotParty::Snake { sim, .. } => (sim.robot().mocap(), sim.stats()),
        _ => unreachable!(),
    };
    let st = hil.rig.ctl.stats();
    let moved = ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt();
    println!("snake: moved {moved:.3} m; controller {st:?}; sim {sim_stats:?}");
    assert!(st.ticks >= target, "{st:?}");
    assert_eq!((st.overruns, st.trips), (0, 0), "{st:?}");
    assert!(
        sim_stats.commands >= 8 * u64::from(st.ticks) - 16,
        "{sim_stats:?}"
    );
    assert!(moved > 0.02, "the snake did not move: {moved}");
}
