//! HIL with the compiled image in the loop, on its own main loop (`board::run`, the STM32
//! image's loop), in real time: the simulated hexapod (gated lockstep: the next SYNC when
//! every module has its command) on the bus, the image under QEMU ticking on that SYNC.
//! The in-memory bus (on the wall clock) or the interface `GANGLION_VCAN` names; over a
//! Linux CAN interface also with Linux's own `slcand` as the bridge, in place of ours.
//!
//! The lockstep identity with the soft controller is `tests/tests/pil.rs`; this is the
//! board as a lab runs it: frames as they come, no host stepping it. Run with `--nocapture`
//! for the figures.

use std::time::{Duration, Instant};

use ganglion_bus::OpenBus;
use ganglion_hil_sim::hexapod::HexapodWorld;
use ganglion_hil_sim::node::{SimClock, SimNode, SimNodeConfig};
use ganglion_hil_sim::run::{HexapodRun, RunSpec};
use ganglion_protocol::frame::CanBus;
use ganglion_protocol::msg::Mode;
use ganglion_rig::pil::PilBridge;
use ganglion_rig::{node_config, Party, RobotKind, Scheduler};
use ganglion_tests::{bus_spec, on_vcan, pil_image};

/// Control ticks each test runs (1 s of the robot).
const TICKS: u32 = 50;

/// The gated simulated hexapod on `bus`, standing on flat ground: it waits up to 3 s (wall
/// clock: the emulated board is slow, slower still inside the VM) for each tick's commands.
fn gated_hexapod<B: CanBus>(bus: B) -> SimNode<B, HexapodWorld> {
    let spec = HexapodRun {
        seconds: f64::from(TICKS) * 0.02,
        seed: 7,
        ..HexapodRun::default()
    };
    let cfg = SimNodeConfig {
        seed: spec.seed(),
        clock: SimClock::Gated {
            timeout_ns: 3_000_000_000,
            min_period_ns: 0,
        },
        ..SimNodeConfig::default()
    };
    SimNode::new(bus, spec.world(), cfg)
}

/// Run `sim` and `others` on the wall clock until the sim ticked [`TICKS`] times (or `limit`).
fn run_ticks<B: CanBus>(
    sim: &mut SimNode<B, HexapodWorld>,
    others: &mut [&mut dyn Party],
    mem: Option<ganglion_bus::mem::MemBus>,
    limit: Duration,
) {
    let mut sched = Scheduler::real_time_on(mem);
    let t0 = Instant::now();
    while sim.ticks() < TICKS && t0.elapsed() < limit {
        let mut parties: Vec<&mut dyn Party> = vec![sim as &mut dyn Party];
        for p in others.iter_mut() {
            parties.push(&mut **p);
        }
        sched.step(&mut parties, u64::MAX).unwrap();
    }
}

/// What the run must show: every tick commanded in time (no gate timeouts), every module
/// answered, the robot standing.
fn check(sim: &SimNode<impl CanBus, HexapodWorld>, what: &str, wall: f64) {
    let st = sim.stats();
    let z = sim.robot().body_position()[2];
    println!(
        "{what}: {} ticks in {wall:.1} s wall ({:.2}x real time), {} commands, {} gate timeouts, body at {z:.3} m",
        st.ticks,
        st.ticks as f64 * 0.02 / wall,
        st.commands,
        st.gate_timeouts
    );
    assert_eq!(st.ticks, u64::from(TICKS), "{what}: the run did not finish");
    // The first SYNC goes out before any command; every later tick waits for all 18.
    assert!(st.gate_timeouts <= 1, "{what}: {st:?}");
    assert!(st.commands >= 18 * (u64::from(TICKS) - 2), "{what}: {st:?}");
    assert!(z > 0.15, "{what}: the robot fell ({z:.3} m)");
}

#[test]
fn the_image_on_its_own_loop_drives_the_hexapod_through_our_bridge() {
    let image = pil_image();
    let mut open = OpenBus::open(&bus_spec(), None).unwrap();
    // Receivers first: vcan drops frames nobody is bound to.
    let sim_bus = open.endpoint("sim").unwrap();
    let ctl_bus = open.endpoint("controller").unwrap();
    let cfg = node_config(RobotKind::Hexapod, Mode::Baseline, true);
    let mut bridge = PilBridge::start(&image, &cfg, None, ctl_bus).unwrap();
    let mut sim = gated_hexapod(sim_bus);
    let t0 = Instant::now();
    run_ticks(
        &mut sim,
        &mut [&mut bridge],
        open.mem().cloned(),
        Duration::from_secs(240),
    );
    let wall = t0.elapsed().as_secs_f64();
    let (link, serial) = (bridge.link(), bridge.serial());
    let printed = bridge.finish();
    print!("{printed}");
    println!(
        "bridge: {} frames to the image, {} from it; SLCAN {} B in, {} B out",
        link.rx_frames, link.tx_frames, serial.to_image, serial.from_image
    );
    check(
        &sim,
        if on_vcan() {
            "vcan, our bridge"
        } else {
            "in-memory bus, our bridge"
        },
        wall,
    );
    assert!(printed.contains("real time"), "{printed}");
}

/// Over a Linux CAN interface only: `slcand` attaches the image's pseudo-terminal as
/// `slcan0`, and the simulator runs on `slcan0` itself.
#[test]
fn slcand_bridges_the_image_onto_a_linux_can_interface() {
    if !on_vcan() {
        println!("needs a Linux CAN stack with the slcan module: .ci/vcan runs this in its VM");
        return;
    }
    use std::process::Command;
    let image = pil_image();
    let sh = |cmd: &str| {
        let st = Command::new("sh").arg("-c").arg(cmd).status().unwrap();
        assert!(st.success(), "`{cmd}` failed: {st}");
    };
    sh("modprobe slcan");
    let cfg = node_config(RobotKind::Hexapod, Mode::Baseline, true);
    let region = ganglion_firmware::board::boot::encode_region(
        &ganglion_firmware::board::boot::BootConfig::from_node_config(&cfg, false),
        None,
    );
    let (mut emu, pty) = ganglion_rig::pil::Emulator::boot_pty(&image, &region).unwrap();
    println!("the image's UART is {}", pty.display());
    // -o open, -c close first, -s8 1 Mbit/s, -F foreground (killed at the end).
    let mut slcand = Command::new("slcand")
        .args(["-o", "-c", "-s8", "-F"])
        .arg(&pty)
        .arg("slcan0")
        .spawn()
        .expect("slcand (apt-get install can-utils)");
    let t = Instant::now();
    while Command::new("ip")
        .args(["link", "show", "slcan0"])
        .output()
        .map(|o| !o.status.success())
        .unwrap_or(true)
    {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "slcan0 did not appear"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    sh("ip link set up slcan0");
    let mut open = OpenBus::open(&ganglion_bus::BusSpec::Iface("slcan0".into()), None).unwrap();
    let mut sim = gated_hexapod(open.endpoint("sim").unwrap());
    let t0 = Instant::now();
    run_ticks(&mut sim, &mut [], None, Duration::from_secs(120));
    let wall = t0.elapsed().as_secs_f64();
    let _ = slcand.kill();
    let _ = slcand.wait();
    print!("{}", emu.finish(Duration::ZERO));
    check(&sim, "slcan0 through Linux's slcand", wall);
}
