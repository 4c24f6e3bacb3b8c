//! HIL (d): faults on the bus. 5 % frame loss during an upload; the controller's report of
//! its bank swap lost (the uploader asks again); a module that stops
//! answering (watchdog -> safe state -> recovery); the controller bus-off for 100 ms; the
//! host killed mid-upload and restarted (the old policy keeps running, the retry completes).

use ganglion_bus::fault::FaultConfig;
use ganglion_host::uploader::{UploadOptions, Uploader};
use ganglion_protocol::crc::transfer_crc as crc32;
use ganglion_protocol::msg::Mode;
use ganglion_protocol::upload::SenderState;
use ganglion_rig::{Banks, RobotKind};
use ganglion_tests::{hexapod_blob, hil_time, on_vcan, Hil};

/// Overruns and watchdog trips that the run's timing explains: none with the soft
/// controller. The emulated board in CI's VM now and then takes longer than the gated
/// robot's 1.5 s wait over a tick (its first learned ticks, mostly); the robot then sends
/// the next SYNC anyway, which the node counts as an overrun (and the missed feedback as a
/// trip). Those are allowed, one each per gate timeout, and printed.
fn excused(hil: &Hil<'_>) -> u32 {
    if on_vcan() && ganglion_tests::hil_controller_is_pil() {
        let t = hil.robot.gate_timeouts();
        if t > 0 {
            println!("the gated robot timed out {t} time(s) waiting for the emulated board");
        }
        u32::try_from(t).unwrap_or(u32::MAX)
    } else {
        0
    }
}

fn budget(mem_s: u64) -> u64 {
    if on_vcan() {
        4 * mem_s * 1_000_000_000
    } else {
        mem_s * 1_000_000_000
    }
}

fn upload_until_done(
    hil: &mut Hil<'_>,
    up: &mut Uploader<'_>,
    limit: u64,
) -> ganglion_host::uploader::UploadReport {
    let mut spent = 0;
    while spent < limit {
        if let Some(r) = hil.run_for(250_000_000, Some(up)).unwrap() {
            return r;
        }
        spent += 250_000_000;
    }
    panic!("upload did not finish: {:?}", up.progress());
}

#[test]
fn upload_completes_through_five_percent_frame_loss() {
    // Runs over vcan too (CI's VM): a test that returned early there would pass unseen.
    let v1 = hexapod_blob(1, 7, 1);
    let v2 = hexapod_blob(2, 7, 2);
    let mut banks = Banks::with_policy(&v1).unwrap();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Baseline).unwrap();
    hil.faults.lossy(0.05);
    hil.run_for(200_000_000, None).unwrap();
    let mut opts = UploadOptions::classic(0);
    opts.lossy = true;
    let mut up = Uploader::new(&v2, opts).unwrap();
    let r = upload_until_done(&mut hil, &mut up, budget(120));
    println!("lossy upload: {r}");
    assert_eq!((r.live.version, r.live.crc32), (2, crc32(&v2)));
    assert!(r.chunks_resent > 0, "5 % loss but nothing resent: {r}");
    let lost = hil.faults.controller.report().rx;
    println!(
        "controller rx faults: {lost:?}; controller {:?}",
        hil.stats()
    );
    assert!(hil.stats().overruns <= excused(&hil), "{:?}", hil.stats());
    assert_eq!(hil.stats().swaps, 1);
}

#[test]
fn upload_completes_when_the_status_after_the_bank_swap_is_lost() {
    // The controller reports its bank swap in one STATUS. Everything it sends is dropped
    // from the moment the sender has seen COMMITTED until after the swap, so that report
    // never arrives: the uploader must ask again instead of failing with "committed but
    // reports v1 live" (CI's vcan run once lost that STATUS to the 5 % loss above).
    if on_vcan() {
        // The staging (drop from the exact moment COMMITTED is seen until after the swap)
        // needs virtual time: in real time the swap can be reported with COMMITTED itself.
        // The 5 % loss test above covers vcan.
        println!("in-memory only: the staging needs virtual time");
        return;
    }
    let v1 = hexapod_blob(1, 7, 1);
    let v2 = hexapod_blob(2, 7, 2);
    let mut banks = Banks::with_policy(&v1).unwrap();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Baseline).unwrap();
    hil.run_for(200_000_000, None).unwrap();
    let mut up = Uploader::new(&v2, UploadOptions::classic(0)).unwrap();
    let mut spent = 0;
    while up.progress().state != SenderState::Done {
        let early = hil.run_for(1_000_000, Some(&mut up)).unwrap();
        assert!(
            early.is_none(),
            "the new policy went live before COMMITTED was seen"
        );
        spent += 1_000_000;
        assert!(spent < budget(30), "no COMMITTED: {}", up.progress_line());
    }
    hil.faults.controller.set_tx(FaultConfig {
        drop: 1.0,
        ..FaultConfig::NONE
    });
    let during = hil.run_for(100_000_000, Some(&mut up)).unwrap();
    assert!(
        during.is_none(),
        "the swap was reported through a dead transmitter"
    );
    assert_eq!(hil.stats().swaps, 1, "the swap happened meanwhile");
    hil.faults.controller.clear();
    let r = upload_until_done(&mut hil, &mut up, budget(5));
    println!("after a lost swap report: {r}");
    assert_eq!((r.live.version, r.live.crc32), (2, crc32(&v2)));
}

#[test]
fn silent_module_trips_the_watchdog_and_recovery_follows() {
    let mut banks = Banks::new();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Baseline).unwrap();
    hil.run_for(hil_time(400_000_000), None).unwrap();
    assert!(!hil.state().safe);
    assert_eq!(hil.stats().trips, 0);
    // Module id 5 stops answering (ganglion-bus's fault injector on the robot's endpoint).
    hil.faults.robot.set_silent(1 << 5);
    hil.run_for(hil_time(300_000_000), None).unwrap();
    assert!(hil.state().safe, "watchdog did not trip");
    assert_eq!(hil.stats().trips, 1);
    hil.faults.robot.set_silent(0);
    hil.run_for(hil_time(300_000_000), None).unwrap();
    assert!(!hil.state().safe, "no recovery");
    assert_eq!(hil.stats().trips, 1);
    assert!(hil.ticks.iter().any(|t| t.safe));
    assert!(!hil.ticks.last().unwrap().safe);
}

#[test]
fn bus_off_for_100_ms_trips_then_recovers() {
    let mut banks = Banks::new();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Baseline).unwrap();
    hil.run_for(hil_time(400_000_000), None).unwrap();
    let t = hil.now();
    // With the emulated board over an interface the gated robot waits up to 1.5 s for a
    // tick's commands: a bus-off shorter than that only pauses the lockstep (no SYNC is
    // sent, none is lost). Twice the wait loses SYNCs, as 100 ms does with the soft
    // controller's 40 ms gate.
    let off = if on_vcan() && ganglion_tests::hil_controller_is_pil() {
        3_000_000_000
    } else {
        100_000_000
    };
    hil.faults.controller.add_bus_off(t, off);
    hil.run_for(off, None).unwrap();
    // Nothing in or out for 100 ms: no feedback, so the watchdog holds the robot (in
    // lockstep over vcan the SYNCs are lost too: it trips at the first tick after).
    if !on_vcan() {
        assert!(hil.state().safe, "no safe state during bus-off");
    }
    let r = hil.faults.controller.report();
    let lost = (r.window_lost_rx, r.window_lost_tx);
    // Frames sent to the controller during the bus-off are lost. On its timer it keeps
    // ticking and its own frames are lost too; in lockstep it ticks on SYNC only, so while
    // no SYNC reaches it, it has nothing to send.
    assert!(lost.0 > 0, "{lost:?}");
    if !on_vcan() {
        assert!(lost.1 > 0, "{lost:?}");
    }
    hil.run_for(hil_time(300_000_000), None).unwrap();
    assert!(!hil.state().safe, "no recovery after bus-off");
    let st = hil.stats();
    println!("bus-off: lost {lost:?}; {st:?}");
    assert!(
        hil.ticks.iter().any(|t| t.safe),
        "never held in the safe state"
    );
    assert_eq!(st.trips, 1);
    if !on_vcan() {
        // On its timer the controller's own ticks never stop; in lockstep over vcan the
        // SYNCs sent during the bus-off are lost, which the node counts as missed ticks.
        assert_eq!(st.overruns, 0, "the controller's own ticks never stop");
    }
}

#[test]
fn host_killed_mid_upload_old_policy_runs_and_retry_completes() {
    let v1 = hexapod_blob(1, 7, 1);
    let v2 = hexapod_blob(2, 7, 2);
    let mut banks = Banks::with_policy(&v1).unwrap();
    let mut hil = Hil::new(&mut banks, RobotKind::Hexapod, Mode::Learned).unwrap();
    hil.run_for(200_000_000, None).unwrap();
    {
        let mut up = Uploader::new(&v2, UploadOptions::classic(0)).unwrap();
        let mut spent = 0;
        // Run until part of the blob is sent, then the host "dies".
        while up.progress().chunks_sent < 150 && spent < budget(10) {
            assert!(hil.run_for(50_000_000, Some(&mut up)).unwrap().is_none());
            spent += 50_000_000;
        }
        let p = up.progress();
        assert!(
            p.chunks_sent >= 150 && p.chunks_sent < p.chunks_total,
            "{p:?}"
        );
    }
    // The old policy keeps running: 20 more ticks (0.4 s of the robot; over an interface the
    // wall clock of a possibly loaded, emulated VM decides how long they take).
    let before = hil.stats().ticks;
    let mut spent = 0;
    while hil.stats().ticks < before + 20 && spent < budget(2) {
        hil.run_for(100_000_000, None).unwrap();
        spent += 100_000_000;
    }
    assert!(hil.stats().ticks >= before + 20, "{:?}", hil.stats());
    assert_eq!(hil.state().live.map(|p| p.version), Some(1));
    assert_eq!(hil.stats().swaps, 0);
    // The restarted host's BEGIN resumes: fewer chunks than the whole blob are sent.
    let mut up = Uploader::new(&v2, UploadOptions::classic(0)).unwrap();
    // The whole blob's budget, as in the lossy test: in CI's loaded VM a resumed upload of
    // 309 chunks once took more than 80 s of wall clock.
    let r = upload_until_done(&mut hil, &mut up, budget(120));
    println!("retry: {r}; {:?}", up.progress());
    assert_eq!((r.live.version, r.live.crc32), (2, crc32(&v2)));
    assert!(
        up.progress().chunks_sent < r.chunks,
        "resume resent everything: {:?}",
        up.progress()
    );
    let st = hil.stats();
    let gaps: Vec<(u32, u32)> = hil
        .ticks
        .windows(2)
        .filter(|w| w[1].tick != w[0].tick + 1)
        .map(|w| (w[0].tick, w[1].tick))
        .collect();
    println!(
        "ticks skipped: {gaps:?}; swap at {}; gate timeouts {}; {st:?}",
        st.last_swap_tick,
        hil.robot.gate_timeouts()
    );
    let ok = excused(&hil);
    assert_eq!(st.swaps, 1, "{st:?}");
    assert!(st.overruns <= ok && st.trips <= ok, "{st:?}");
    assert_eq!(hil.version_changes(), vec![(st.last_swap_tick, Some(2))]);
}
