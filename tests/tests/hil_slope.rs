//! HIL (b): a trained policy, uploaded over the bus to the soft controller (the firmware
//! core), stabilizes the simulated hexapod on a 10° slope from random start stances.
//! Simulator (rapier physics, gated lockstep), controller and host are three parties on one
//! bus: the in-memory bus, or the interface `GANGLION_VCAN` names.
//!
//! The policy is evaluated at the deployed action range (u in {-0.3, 0, 0.3} rad/s; the
//! training range is {-1, 0, 1}) against the hold baseline on the same start stances: a
//! policy that always chooses the no-change action (u = 0), run through the same upload,
//! controller and simulator. The policy must stabilize more episodes than hold, so a
//! stabilization rate that the slope and the stances give any controller cannot pass.
//!
//! Two policies, each its own test (tests/fixtures/README.md says how each was made):
//! - `tests/fixtures/hexapod-slope10.gnw`, made by the repo's own commands: `ganglion train
//!   hexapod --terrain slope:10 --episodes 176 --seed 1 --deterministic` then `ganglion
//!   export` (int8);
//! - `tests/fixtures/hexapod-rllib-slope10.gnw`, trained by Ray RLlib's APPO
//!   (`examples/rllib_hexapod.py`) on `ganglion.envs.HexapodLegs` and exported from its
//!   PyTorch state dict by `ganglion.policy.export`.
//!
//! Training them here would take minutes in the emulated vcan VM (and Ray and PyTorch are
//! not in CI).

use ganglion_firmware::nn::{quantize, seeded_calibration, FloatNet, QuantOptions};
use ganglion_host::bustrain::{BusOutcome, ControllerChoice, RigReport};
use ganglion_host::uploader::UploadReport;
use ganglion_tests::{on_vcan, slope_episodes};

fn fixture(name: &str) -> Vec<u8> {
    let p = format!("{}/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&p).unwrap_or_else(|e| panic!("{p}: {e} (see tests/fixtures/README.md)"))
}

/// The hold baseline as a policy blob: the hexapod network with its action head's weights
/// scaled by 0.01 and a bias of 10 on action 1 (u = 0). The LSTM output is within [-1, 1],
/// so each other logit is within 128 * 0.01 * 0.21 = 0.27 of 0 (Glorot limit
/// sqrt(6 / 131) = 0.21): the greedy choice is "no change" in every state.
fn hold_blob() -> Vec<u8> {
    let mut net = FloatNet::hexapod(5);
    let head = net.dense_mut(3).expect("the 3-action head");
    head.0.iter_mut().for_each(|w| *w *= 0.01);
    head.1.copy_from_slice(&[0.0, 10.0, 0.0]);
    let calib = seeded_calibration(5, 4, 40, 7);
    let opts = QuantOptions {
        policy_id: 0x484F_4C44, // "HOLD"
        policy_version: 1,
        ..Default::default()
    };
    quantize(&net, &calib, &opts).expect("quantize").0
}

/// Uploads `blob` into the controller (the soft controller; with `GANGLION_HIL_CONTROLLER=pil`
/// the compiled image under QEMU) and scores `episodes` greedy episodes on the 10° slope
/// (`ganglion_tests::slope_episodes`).
fn evaluate(blob: &[u8], episodes: usize) -> (UploadReport, Vec<BusOutcome>, RigReport) {
    let choice = if ganglion_tests::hil_controller_is_pil() {
        ControllerChoice::Pil(ganglion_tests::pil_image())
    } else {
        ControllerChoice::Soft
    };
    slope_episodes(blob, episodes, &choice)
}

fn rate(outcomes: &[BusOutcome]) -> f64 {
    outcomes.iter().filter(|o| o.success).count() as f64 / outcomes.len().max(1) as f64
}

/// The hold baseline's outcomes on the slope's start stances, run once for every test of
/// this binary (they run on parallel threads; the second waits for the first's).
fn hold_outcomes(episodes: usize) -> &'static [BusOutcome] {
    static HOLD: std::sync::OnceLock<Vec<BusOutcome>> = std::sync::OnceLock::new();
    HOLD.get_or_init(|| {
        let (hold_up, hold, hold_rig) = evaluate(&hold_blob(), episodes);
        for o in &hold {
            println!("hold: {o:?}");
        }
        assert_eq!(hold_up.live.version, 1);
        assert_eq!(
            (hold_rig.controller.overruns, hold_rig.controller.trips),
            (0, 0)
        );
        assert_eq!(hold.len(), episodes);
        hold
    })
}

/// Uploads `blob`, runs it on the slope and checks the upload, the controller's health and
/// that it stabilizes at least 75 % of the episodes and more than the hold baseline.
fn stabilizes_on_the_slope(blob: &[u8], name: &str) {
    let episodes = if on_vcan() { 4 } else { 10 };
    let (up, outcomes, rig) = evaluate(blob, episodes);
    println!("{name}: upload: {up}");
    for o in &outcomes {
        println!("{name}: {o:?}");
    }
    println!("{name}: rig: {rig:?}");
    assert_eq!(up.live.version, 1);
    assert_eq!(
        up.live.crc32,
        ganglion_protocol::crc::transfer_crc(blob),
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
    assert_eq!(outcomes.len(), episodes);
    // The hold baseline on the same start stances.
    let hold = hold_outcomes(episodes);
    // Stabilized = every leg |VE| < 7.07 mm after >= 10 ticks, within 250 ticks.
    let (policy_rate, hold_rate) = (rate(&outcomes), rate(hold));
    println!(
        "{name}: stabilized at the deployed action range: policy {:.0} %, hold {:.0} % of {episodes}",
        100.0 * policy_rate,
        100.0 * hold_rate
    );
    assert!(
        policy_rate > hold_rate,
        "{name}: the policy ({:.0} %) does not beat holding still ({:.0} %)",
        100.0 * policy_rate,
        100.0 * hold_rate
    );
    assert!(
        policy_rate >= 0.75,
        "{name}: stabilized in {:.0} % of {} episodes on the slope",
        100.0 * policy_rate,
        outcomes.len()
    );
}

#[test]
fn uploaded_policy_stabilizes_the_hexapod_on_a_10_degree_slope() {
    stabilizes_on_the_slope(&fixture("hexapod-slope10.gnw"), "ganglion");
}

/// A policy trained by Ray RLlib (APPO, `examples/rllib_hexapod.py`) and exported by
/// `ganglion.policy.export` from its PyTorch state dict goes through the same upload and
/// does the same job.
///
/// In memory only: over vcan the path is the one the test above takes with ganglion's policy,
/// and the VM runs a slope episode about 10x slower than this machine (CI's time).
#[test]
fn an_rllib_trained_policy_stabilizes_the_hexapod_on_a_10_degree_slope() {
    if on_vcan() {
        println!("rllib: in memory only (the README test command runs it); skipped over vcan");
        return;
    }
    stabilizes_on_the_slope(&fixture("hexapod-rllib-slope10.gnw"), "rllib");
}
