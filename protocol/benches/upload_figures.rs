//! Prints the weight-upload figures for the closing note: a 215,000-byte blob over the
//! in-memory bus beside 36 control frames every 20 ms, classic 1 Mbit/s and FD 1/5 Mbit/s,
//! clean and with 5 % loss + 1 % bit flips. `cargo bench -p ganglion-protocol --features std
//! --bench upload_figures`.

#[path = "../tests/common/mod.rs"]
mod common;

use common::{run, Scenario};
use ganglion_bus::fault::FaultConfig;
use std::time::Instant;

fn main() {
    // `cargo bench` passes `--bench`; nothing to parse.
    let mut lossy_c = Scenario::classic();
    lossy_c.faults = Some((FaultConfig::lossy(0.05, 0.01), 2024));
    lossy_c.chunk_size = 48;
    lossy_c.window_bytes = 32;
    lossy_c.max_windows = 32;
    let mut lossy_f = Scenario::fd();
    lossy_f.faults = Some((FaultConfig::lossy(0.05, 0.01), 2024));
    lossy_f.chunk_size = 240;
    lossy_f.window_bytes = 32;
    lossy_f.max_windows = 32;
    for (name, sc) in [
        ("classic CAN 1 Mbit/s, 504-byte chunks", Scenario::classic()),
        ("CAN FD 1/5 Mbit/s, 1000-byte chunks", Scenario::fd()),
        ("classic, 5% loss + 1% flips, 48-byte chunks", lossy_c),
        ("FD, 5% loss + 1% flips, 240-byte chunks", lossy_f),
    ] {
        let wall = Instant::now();
        let o = run(&sc);
        let wall = wall.elapsed();
        println!("== {name}");
        println!(
            "  committed: {}   blob bytes: {}   bus time: {:.3} s   (simulated in {:.2} s wall)",
            o.committed.is_some() && o.bank_ok,
            sc.blob_len,
            o.elapsed_ns as f64 * 1e-9,
            wall.as_secs_f64()
        );
        println!(
            "  payload rate {:.1} kB/s; capacity left by control traffic {:.1} kB/s; fraction {:.3} \
             (vs zero-stuffing frames {:.3})",
            o.rate_bps / 1e3,
            o.capacity_bps / 1e3,
            o.fraction,
            o.fraction_unstuffed
        );
        println!(
            "  control: {} ticks, worst finish {:.0} us after tick start (slot {:.0} us), worst wait \
             {:.0} us; bulk frames on the wire at a tick start: {}",
            o.ticks,
            o.worst_control_finish_ns as f64 / 1e3,
            o.slot_ns as f64 / 1e3,
            o.worst_control_wait_ns as f64 / 1e3,
            o.bulk_straddling_tick
        );
        println!(
            "  chunks sent {} (resent {}), STATUS received {}, timeouts {}; faults: {} dropped, {} flipped",
            o.progress.chunks_sent,
            o.progress.chunks_resent,
            o.progress.status_received,
            o.progress.timeouts,
            o.fault_frames_dropped,
            o.fault_frames_flipped
        );
        for line in o.load.table().lines() {
            println!("  {line}");
        }
    }
}
