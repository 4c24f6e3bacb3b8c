//! HIL: the soft controller drives hil-sim's snake (physics) over the bus, through the
//! bridge that answers for the modules the planar model does not simulate and re-encodes
//! the simulator's sensor frames. No deadline missed, no watchdog trip, the snake moves.

use ganglion_host::softctl::{Banks, Robot, RobotParty};
use ganglion_protocol::msg::Mode;
use ganglion_tests::{on_vcan, Hil};

#[test]
fn controller_drives_the_simulated_snake() {
    if on_vcan() {
        // The snake simulator keeps real time on its own clock; inside the emulated VM the
        // controller cannot keep up with it. Over vcan the hexapod runs gated lockstep.
        println!("skipped over vcan: the snake simulator has no gated lockstep");
        return;
    }
    let mut banks = Banks::new();
    let mut hil = Hil::new(&mut banks, Robot::Snake, Mode::Baseline).unwrap();
    let start = match &hil.rig.robot {
        RobotParty::Snake { sim, .. } => sim.robot().mocap(),
        _ => unreachable!(),
    };
    let secs = 4;
    hil.run_for(secs * 1_000_000_000, None).unwrap();
    let (end, sim_stats) = match &hil.rig.robot {
        RobotParty::Snake { sim, .. } => (sim.robot().mocap(), sim.stats()),
        _ => unreachable!(),
    };
    let st = hil.rig.ctl.stats();
    let moved = ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt();
    println!("snake: moved {moved:.3} m; controller {st:?}; sim {sim_stats:?}");
    assert!(
        st.ticks as f64 >= 0.9 * secs as f64 / (std::f64::consts::PI / 160.0),
        "{st:?}"
    );
    assert_eq!((st.overruns, st.trips), (0, 0), "{st:?}");
    assert!(
        sim_stats.commands >= 8 * u64::from(st.ticks) - 16,
        "{sim_stats:?}"
    );
    assert!(moved > 0.02, "the snake did not move: {moved}");
}
