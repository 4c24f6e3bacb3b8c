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

use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};
use ganglion_host::uploader::{upload_blocking, UploadOptions};
use ganglion_protocol::msg::Mode;
use ganglion_rig::{
    node_config, Banks, Party, RigError, RobotKind, RobotParty, Scheduler, SoftController,
};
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
#[allow(unsafe_code)] // sched_setscheduler and mlockall have no safe wrapper in libc.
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

/// A 1 Mbit/s classic in-memory bus with the soft controller (hexapod, the learned policy in
/// `banks`, greedy) and the simulated hexapod on it.
fn learned_hexapod(
    banks: &mut Banks,
) -> (
    MemBus,
    SoftController<'_, MemEndpoint>,
    RobotParty<MemEndpoint>,
) {
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut cfg = node_config(RobotKind::Hexapod, Mode::Learned, false);
    cfg.greedy = true;
    let ctl = SoftController::new(cfg, banks, bus.endpoint("controller"));
    let robot = RobotParty::new(RobotKind::Hexapod, bus.endpoint("robot"), 1);
    (bus, ctl, robot)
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
    let mut banks = Banks::with_policy(&hexapod_blob(1, 7, 1)).expect("policy");
    let (bus, mut ctl, mut robot) = learned_hexapod(&mut banks);
    let mut host = Drain(bus.endpoint("host"));
    let mut sched = Scheduler::real_time_on(Some(bus.clone()));
    let until = (seconds * 1e9) as u64;
    let warm = 1_000_000_000;
    let mut warmed = false;
    let mut last_print = 0;
    // Compute time of a tick (poll to poll), to show how much of the period is used.
    let mut busy_max = 0u64;
    while sched.now() < until {
        let now = sched.now();
        if !warmed && now >= warm {
            ctl.jitter_mut().clear();
            warmed = true;
        }
        sched
            .step(
                &mut [&mut robot as &mut dyn Party, &mut ctl, &mut host],
                until,
            )
            .expect("rig");
        if warmed {
            busy_max = busy_max.max(sched.last_pass_ns());
        }
        if now - last_print >= 10_000_000_000 {
            last_print = now;
            eprintln!("[{:5.0} s] {}", now as f64 / 1e9, ctl.jitter().summary());
        }
    }
    let st = ctl.stats();
    let j = ctl.jitter().summary();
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
    let (bus, mut ctl, mut robot) = learned_hexapod(&mut banks);
    let host = bus.endpoint("host");
    let mut sched = Scheduler::virtual_time(bus.clone());
    // 1 s of control traffic alone: what it leaves free.
    sched
        .run_until(&mut [&mut robot as &mut dyn Party, &mut ctl], 500_000_000)
        .expect("rig");
    bus.reset_load();
    sched
        .run_until(&mut [&mut robot as &mut dyn Party, &mut ctl], 1_500_000_000)
        .expect("rig");
    let control = bus.load();
    let u0 = control.utilisation();
    println!("control traffic alone:\n{}", control.table());
    bus.reset_load();
    let before = ctl.stats();
    let (report, _host) = upload_blocking(
        host,
        &v2,
        UploadOptions::classic(0),
        &mut sched,
        Some(&bus),
        120_000_000_000,
        &mut [&mut robot, &mut ctl],
    )
    .expect("upload");
    let during = bus.load();
    let after = ctl.stats();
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

/// The host on the bus, draining what it receives.
struct Drain(MemEndpoint);

impl Party for Drain {
    fn poll(&mut self, now: u64) -> Result<(), RigError> {
        use ganglion_protocol::frame::CanBus;
        while let Ok(Some(_)) = self.0.try_recv(now) {}
        Ok(())
    }
    fn next_wakeup(&self, _now: u64) -> Option<u64> {
        None
    }
}
