//! HIL (b): a trained policy, uploaded over the bus to the soft controller (the firmware
//! core), stabilizes the simulated hexapod on a 10° slope from random start stances.
//! Simulator (rapier physics, gated lockstep), controller and host are three parties on one
//! bus: the in-memory bus, or the interface `GANGLION_VCAN` names.
//!
//! The policy is `tests/fixtures/hexapod-slope10.gnw`, made by the repo's own commands
//! (tests/fixtures/README.md): `ganglion train hexapod --terrain slope:10 --episodes 176
//! --seed 1 --deterministic` then `ganglion export` (int8). Training it here would take
//! minutes in the emulated vcan VM.

use ganglion_hil_sim::hexapod::Terrain;
use ganglion_host::bus::OpenBus;
use ganglion_host::bustrain::{run_with_simulated_robot, BusEvaluator};
use ganglion_host::hexsim::HexapodSimConfig;
use ganglion_host::uploader::UploadOptions;
use ganglion_protocol::transfer::FrameKind;
use ganglion_tests::{bus_spec, on_vcan};

fn fixture() -> Vec<u8> {
    let p = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/hexapod-slope10.gnw");
    std::fs::read(p).unwrap_or_else(|e| panic!("{p}: {e} (see tests/fixtures/README.md)"))
}

#[test]
fn uploaded_policy_stabilizes_the_hexapod_on_a_10_degree_slope() {
    let blob = fixture();
    let mut open = OpenBus::open(&bus_spec(), None).unwrap();
    let episodes = if on_vcan() { 4 } else { 10 };
    let mut ev = BusEvaluator::new(&blob, UploadOptions::classic(0), episodes, 250, 25, true)
        .expect("evaluator");
    let sim = HexapodSimConfig {
        terrain: Terrain::Slope(10.0),
        seed: 11,
        ..HexapodSimConfig::default()
    };
    // Bus time; over vcan the wall clock, which gated lockstep stretches on a slow machine.
    let limit = (episodes as u64 + 6) * 275 * 20_000_000 * if on_vcan() { 10 } else { 1 };
    let rig = run_with_simulated_robot(
        &mut open,
        0,
        FrameKind::Classic,
        sim,
        &mut ev,
        limit,
        |_| {},
    )
    .expect("run");
    let up = ev.upload.expect("upload report");
    println!("upload: {up}");
    for o in &ev.outcomes {
        println!("{o:?}");
    }
    println!("rig: {rig:?}");
    assert_eq!(up.live.version, 1);
    assert_eq!(
        up.live.crc32,
        ganglion_protocol::crc::transfer_crc(&blob),
        "the live policy is not the uploaded one"
    );
    assert_eq!(rig.controller.overruns, 0, "control deadlines missed");
    assert_eq!(rig.controller.trips, 0, "watchdog tripped");
    assert_eq!(rig.controller.swaps, 1);
    assert!(
        rig.sim.placements as usize >= episodes,
        "the robot was not placed for every episode: {:?}",
        rig.sim
    );
    // Stabilized = every leg |VE| < 7.07 mm after >= 10 ticks, within 250 ticks.
    let rate = ev.success_rate();
    assert!(
        rate >= 0.75,
        "stabilized in {:.0} % of {} episodes on the slope",
        100.0 * rate,
        ev.outcomes.len()
    );
}
