//! HIL (a): a policy uploaded while the robot walks goes live at a tick boundary, with no
//! control deadline missed and no watchdog trip. Simulator (scripted hexapod modules),
//! soft controller and host are three parties on one bus: the in-memory bus, or the
//! interface `GANGLION_VCAN` names.

use ganglion_host::uploader::{UploadOptions, Uploader};
use ganglion_protocol::crc::transfer_crc as crc32;
use ganglion_protocol::msg::Mode;
use ganglion_rig::{Banks, RobotKind};
use ganglion_tests::{hexapod_blob, on_vcan, Hil};

#[test]
fn upload_while_walking_goes_live_at_a_tick_boundary() {
    let v1 = hexapod_blob(1, 7, 1);
    let v2 = hexapod_blob(2, 7, 2);
    let mut banks = Banks::with_policy(&v1).unwrap();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Learned).unwrap();
    // Walk 10 ticks first (0.2 s of the robot; over an interface the wall clock of a possibly
    // loaded, emulated VM decides how long they take).
    let mut spent: u64 = 0;
    while hil.stats().ticks < 10
        && spent
            < if on_vcan() {
                4_000_000_000
            } else {
                300_000_000
            }
    {
        hil.run_for(100_000_000, None).unwrap();
        spent += 100_000_000;
    }
    let walked = hil.stats().ticks;
    assert!(walked >= 10, "controller not ticking: {:?}", hil.stats());
    let mut up = Uploader::new(&v2, UploadOptions::classic(0)).unwrap();
    let budget: u64 = if on_vcan() {
        60_000_000_000
    } else {
        15_000_000_000
    };
    let mut report = None;
    let mut spent = 0;
    while report.is_none() && spent < budget {
        report = hil.run_for(250_000_000, Some(&mut up)).unwrap();
        spent += 250_000_000;
    }
    let report = report.unwrap_or_else(|| panic!("upload did not finish: {:?}", up.progress()));
    hil.run_for(200_000_000, None).unwrap();
    println!("upload: {report}");
    let st = hil.stats();
    println!("controller: {st:?}, link {:?}", hil.ctl.link_stats());
    assert_eq!(report.live.crc32, crc32(&v2));
    assert_eq!(report.live.version, 2);
    assert_eq!(st.overruns, 0, "control deadlines missed");
    assert_eq!(st.trips, 0, "watchdog tripped during the upload");
    assert_eq!(st.swaps, 1);
    // The live version changes exactly once, at the swap tick, from 1 to 2; ticks are
    // contiguous (none skipped).
    assert_eq!(hil.version_changes(), vec![(st.last_swap_tick, Some(2))]);
    assert!(hil.ticks.windows(2).all(|w| w[1].tick == w[0].tick + 1));
    assert!(hil.ticks.iter().all(|t| !t.safe));
    assert_eq!(
        hil.state().live.map(|p| (p.version, p.crc32)),
        Some((2, crc32(&v2)))
    );
}
