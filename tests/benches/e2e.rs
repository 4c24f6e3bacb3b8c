//! End-to-end benchmarks (figures, not pass/fail tests):
//!
//! ```text
//! cargo bench -p ganglion-tests --bench e2e -- jitter --seconds 600   # soft controller, 50 Hz, real time
//! cargo bench -p ganglion-tests --bench e2e -- upload                 # hexapod policy on 1 Mbit/s classic
//! ```
//!
//! - `jitter`: the soft controller (hexapod, learned policy) and the scripted modules on an
//!   in-memory bus advanced to the wall clock; the controller sleeps to absolute deadlines.
//!   Prints tick lateness p50 / p99 / max, missed ticks and overruns.
//! - `upload`: the ~215 kB hexapod blob streamed to the soft controller during control
//!   traffic on a 1 Mbit/s classic bus (virtual time, exact frame timing): seconds, achieved
//!   bus share against the capacity the control traffic leaves free, deadline misses.

use ganglion_host::softctl::{node_config, Banks, Clock, Rig, Robot, RobotParty, SoftController};
use ganglion_host::uploader::{upload_blocking, UploadOptions};
use ganglion_protocol::mem::{BusConfig, MemBus};
use ganglion_protocol::msg::Mode;
use ganglion_tests::hexapod_blob;

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Real-time scheduling for this thread (SCHED_FIFO at `prio`) and locked memory, as a
/// deployment runs the soft controller (`chrt -f 50`). Returns what was obtained.
fn realtime(prio: i32) -> String {
    // SAFETY: plain syscalls on the calling thread / process with valid arguments.
    unsafe {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        let fifo = libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0;
        let locked = libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0;
        format!(
            "SCHED_FIFO {}: {}, mlockall: {}",
            prio,
            if fifo { "yes" } else { "refused" },
            if locked { "yes" } else { "refused" }
        )
    }
}

fn jitter(args: &[String]) {
    let seconds: f64 = arg(args, "--seconds", 60.0);
    let prio: i32 = arg(args, "--fifo", 50);
    let rt = if prio > 0 {
        realtime(prio)
    } else {
        "normal scheduling".to_string()
    };
    println!("jitter: {rt}");
    let v1 = hexapod_blob(1, 7, 1);
    let mut banks = Banks::with_policy(&v1).expect("policy");
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut cfg = node_config(Robot::Hexapod, Mode::Learned, false);
    cfg.greedy = true;
    let ctl = SoftController::new(cfg, &mut banks, bus.endpoint("controller"));
    let robot = RobotParty::new(Robot::Hexapod, bus.endpoint("robot"), false, 1);
    let mut host = bus.endpoint("host");
    let mut rig = Rig { ctl, robot };
    let mut clock = Clock::real_time();
    let until = (seconds * 1e9) as u64;
    let warm = 1_000_000_000;
    let mut warmed = false;
    let mut last_print = 0;
    // Compute time of a tick (poll to poll), to show how much of the period is used.
    let mut busy_max = 0u64;
    while clock.now() < until {
        let now = clock.now();
        if !warmed && now >= warm {
            rig.ctl.jitter_mut().clear();
            warmed = true;
        }
        let t0 = std::time::Instant::now();
        let wake = rig.poll(now).expect("rig");
        if warmed {
            busy_max = busy_max.max(t0.elapsed().as_nanos() as u64);
        }
        use ganglion_protocol::frame::CanBus;
        while let Ok(Some(_)) = host.try_recv() {}
        if now - last_print >= 10_000_000_000 {
            last_print = now;
            eprintln!(
                "[{:5.0} s] {}",
                now as f64 / 1e9,
                rig.ctl.jitter().summary()
            );
        }
        clock.advance(wake, Some(&bus));
    }
    let st = rig.ctl.stats();
    let j = rig.ctl.jitter().summary();
    println!(
        "jitter: 50 Hz real time, {seconds:.0} s (first 1 s warm-up excluded): {j}; \
         overruns {} (node), watchdog trips {}, longest pass {:.3} ms",
        st.overruns,
        st.trips,
        busy_max as f64 / 1e6
    );
    println!(
        "jitter: p99 <= 1 ms: {}; no missed tick: {}",
        j.p99_ns <= 1_000_000,
        j.missed == 0 && st.overruns == 0
    );
}

fn upload(_args: &[String]) {
    let v1 = hexapod_blob(1, 7, 1);
    let v2 = hexapod_blob(2, 7, 2);
    let mut banks = Banks::with_policy(&v1).expect("policy");
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut cfg = node_config(Robot::Hexapod, Mode::Learned, false);
    cfg.greedy = true;
    let ctl = SoftController::new(cfg, &mut banks, bus.endpoint("controller"));
    let robot = RobotParty::new(Robot::Hexapod, bus.endpoint("robot"), false, 1);
    let mut host = bus.endpoint("host");
    let mut rig = Rig { ctl, robot };
    let mut clock = Clock::virtual_time(20_000);
    // 1 s of control traffic alone: what it leaves free.
    rig.run_until(&mut clock, Some(&bus), 500_000_000, |_| None)
        .expect("rig");
    bus.reset_load();
    rig.run_until(&mut clock, Some(&bus), 1_500_000_000, |_| None)
        .expect("rig");
    let control = bus.load();
    let u0 = control.utilisation();
    println!("control traffic alone:\n{}", control.table());
    bus.reset_load();
    let before = rig.ctl.stats();
    let mut err = None;
    let report = upload_blocking(
        &mut host,
        &v2,
        UploadOptions::classic(0),
        &mut clock,
        Some(&bus),
        120_000_000_000,
        |now| match rig.poll(now) {
            Ok(w) => w,
            Err(e) => {
                err.get_or_insert(e);
                None
            }
        },
    )
    .expect("upload");
    assert!(err.is_none(), "{err:?}");
    let during = bus.load();
    let after = rig.ctl.stats();
    println!("during the upload:\n{}", during.table());
    let free = 1.0 - u0;
    println!(
        "upload: {} bytes of hexapod policy in {:.2} s on 1 Mbit/s classic during control traffic \
         ({:.1} % of the bus); upload frames took {:.1} % of the bus = {:.2} of the free capacity \
         (goal >= 0.8); bus total {:.1} %",
        report.bytes,
        report.seconds,
        100.0 * u0,
        100.0 * report.bus_share(),
        report.bus_share() / free,
        100.0 * during.utilisation()
    );
    println!(
        "upload: ticks during it {}, deadline misses (overruns) {}, watchdog trips {}, swaps {}; {}",
        after.ticks - before.ticks,
        after.overruns - before.overruns,
        after.trips - before.trips,
        after.swaps - before.swaps,
        report
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which: Vec<&str> = args
        .iter()
        .skip(1)
        .map(String::as_str)
        .filter(|a| *a == "jitter" || *a == "upload")
        .collect();
    let all = which.is_empty();
    if all || which.contains(&"upload") {
        upload(&args);
    }
    if all || which.contains(&"jitter") {
        jitter(&args);
    }
}
