//! Must-show: a 215,000-byte policy blob streamed over the in-memory bus beside 36 control
//! frames every 20 ms, on classic CAN and on CAN FD; with loss and bit flips; and cut.

mod common;

use common::{run, Scenario};
use ganglion_bus::fault::FaultConfig;
use ganglion_protocol::crc::transfer_crc as crc32;
use ganglion_protocol::upload::UploadEvent;

fn report(name: &str, o: &common::Outcome) {
    println!(
        "{name}: {:.3} s, {:.1} kB/s payload, capacity left by control {:.1} kB/s, fraction {:.3} \
         (vs unstuffed frames {:.3}); worst control finish {:.0} us after tick (slot {:.0} us), \
         worst control wait {:.0} us; chunks sent {} (resent {})",
        o.elapsed_ns as f64 * 1e-9,
        o.rate_bps / 1e3,
        o.capacity_bps / 1e3,
        o.fraction,
        o.fraction_unstuffed,
        o.worst_control_finish_ns as f64 / 1e3,
        o.slot_ns as f64 / 1e3,
        o.worst_control_wait_ns as f64 / 1e3,
        o.progress.chunks_sent,
        o.progress.chunks_resent,
    );
    print!("{}", o.load.table());
}

fn check_clean(sc: &Scenario, name: &str, min_fraction: f64) {
    let o = run(sc);
    report(name, &o);
    let blob = common::blob(sc.blob_len, 42);
    assert_eq!(
        o.committed,
        Some(UploadEvent::Committed {
            len: 215_000,
            crc: crc32(&blob),
            policy_id: 3,
            version: 2
        })
    );
    assert!(o.live_intact, "the live bank changed before the swap");
    assert!(o.swapped, "the banks were not swapped");
    assert!(o.bank_ok, "the new live bank does not hold the blob");
    assert_eq!(o.progress.chunks_resent, 0);
    assert!(o.ticks > 10);
    assert_eq!(
        o.bulk_straddling_tick, 0,
        "a bulk frame was on the wire at a tick start"
    );
    assert!(
        o.worst_control_finish_ns <= o.slot_ns,
        "control frame finished {} ns after its tick, slot {} ns",
        o.worst_control_finish_ns,
        o.slot_ns
    );
    assert!(o.fraction >= min_fraction, "fraction {}", o.fraction);
    assert!(o.fraction <= 1.0);
}

#[test]
fn classic_215k_beside_control_traffic() {
    check_clean(&Scenario::classic(), "classic 1 Mbit/s", 0.8);
}

#[test]
fn fd_215k_beside_control_traffic() {
    check_clean(&Scenario::fd(), "FD 1/5 Mbit/s", 0.8);
}

#[test]
fn lossy_transfer_completes_classic_and_fd() {
    for (mut sc, name, chunk) in [
        (Scenario::classic(), "classic, 5% loss + 1% flips", 48u16),
        (Scenario::fd(), "FD, 5% loss + 1% flips", 240u16),
    ] {
        sc.faults = Some((FaultConfig::lossy(0.05, 0.01), 2024));
        sc.chunk_size = chunk;
        sc.window_bytes = 32;
        sc.max_windows = 32;
        let o = run(&sc);
        report(name, &o);
        assert!(
            o.committed.is_some(),
            "{name}: not committed: {:?}",
            o.progress
        );
        assert!(
            o.live_intact,
            "{name}: the live bank changed before the swap"
        );
        assert!(o.swapped && o.bank_ok, "{name}: the blob is not live");
        assert!(o.progress.chunks_resent > 0);
        assert!(o.fault_frames_dropped > 100 && o.fault_frames_flipped > 10);
    }
}

#[test]
fn cut_transfer_leaves_live_bank_and_commits_nothing() {
    let mut sc = Scenario::classic();
    sc.cut_at_ns = Some(1_000_000_000);
    let o = run(&sc);
    assert!(o.committed.is_none() && !o.swapped);
    assert!(o.live_intact, "a cut transfer changed the live bank");
    assert!(!o.bank_ok);
    assert!(o.progress.chunks_sent > 10);
}
