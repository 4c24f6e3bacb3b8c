//! Processor in the loop on the in-memory bus: the compiled Cortex-M7 image
//! (`firmware/boards/qemu-mps2`, bin `pil`, built here if needed) under QEMU drives the
//! simulated robots in lockstep, and gives the simulator byte-identical logs to the soft
//! controller (the same core as a Linux library) on the same seeded run: for both robots,
//! with the baseline gaits and with a policy in the flash slot.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`.ci/run` installs both);
//! without them the tests fail, they do not skip. Run with `--nocapture` for the figures.

use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};
use ganglion_firmware::board::boot::{encode_region, BootConfig};
use ganglion_firmware::board::slots;
use ganglion_hil_sim::hexapod::{HexapodParams, Terrain};
use ganglion_hil_sim::node::SimNodeConfig;
use ganglion_hil_sim::run::{HexapodRun, RunSpec, SnakeRun};
use ganglion_hil_sim::snake::PegArrayParams;
use ganglion_host::bustrain::{BusOutcome, ControllerChoice};
use ganglion_protocol::msg::Mode;
use ganglion_rig::pil::{PilConfig, PilController};
use ganglion_rig::run::LockstepRun;
use ganglion_rig::{node_config, Banks, Party, RobotKind, SoftController};
use std::sync::OnceLock;

/// The image, built once per test binary.
fn image() -> PilConfig {
    static IMAGE: OnceLock<PilConfig> = OnceLock::new();
    IMAGE.get_or_init(ganglion_tests::pil_image).clone()
}

/// One lockstep run of `spec` against the controller `make` builds on its endpoint: the log
/// and the controller.
fn run<S: RunSpec, C: Party>(spec: &S, make: impl FnOnce(MemEndpoint) -> C) -> (String, C) {
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let ctl = make(bus.endpoint("controller"));
    let cfg = SimNodeConfig {
        seed: spec.seed(),
        ..SimNodeConfig::default()
    };
    let mut log = Vec::new();
    let (_, ctl) = LockstepRun::new(&bus, bus.endpoint("sim"), ctl, spec.world(), cfg)
        .run_both(spec.ticks(), &mut log)
        .unwrap();
    (String::from_utf8(log).unwrap(), ctl)
}

/// The soft controller's log and the image's for `robot` in `mode` (with `policy` flashed),
/// asserted identical; returns the image's instructions per tick (p50, p99, max) and the log.
fn identical<S: RunSpec>(
    spec: &S,
    robot: RobotKind,
    mode: Mode,
    policy: Option<&[u8]>,
) -> ((u64, u64, u64), String) {
    let cfg = node_config(robot, mode, true);
    let mut banks = match policy {
        Some(p) => Banks::with_policy(p).unwrap(),
        None => Banks::new(),
    };
    let (soft_log, soft) = run(spec, |ep| SoftController::new(cfg, &mut banks, ep));
    let soft_ticks = soft.stats().ticks;
    let pil_cfg = image();
    let (pil_log, pil) = run(spec, |ep| {
        PilController::start(&pil_cfg, &cfg, policy, ep).unwrap()
    });
    let (ticks, serial, cost) = (pil.ticks(), pil.serial(), pil.cost().percentiles());
    let printed = pil.finish().unwrap();
    print!("{printed}");
    let rows = soft_log.lines().count() - 1;
    println!(
        "{robot} {mode:?}: {rows} ticks, soft {soft_ticks} node ticks, image {ticks}; serial {} B to / {} B from the image ({} polls, {} skipped); \
         instructions per tick p50 {} p99 {} max {}",
        serial.to_image, serial.from_image, serial.polls, serial.skipped, cost.0, cost.1, cost.2
    );
    assert!(rows as u64 == spec.ticks() && rows > 0);
    assert_eq!(
        ticks, soft_ticks,
        "the image ran as many ticks as the soft controller"
    );
    assert!(
        printed.contains("ganglion pil: done"),
        "the image did not report its end: {printed}"
    );
    if let Some(first) = soft_log
        .lines()
        .zip(pil_log.lines())
        .position(|(a, b)| a != b)
    {
        panic!(
            "{robot} {mode:?}: logs differ from row {first}:\nsoft {}\npil  {}",
            soft_log.lines().nth(first).unwrap_or(""),
            pil_log.lines().nth(first).unwrap_or("")
        );
    }
    assert_eq!(soft_log, pil_log, "byte-identical simulator logs");
    (cost, pil_log)
}

#[test]
fn the_image_and_the_soft_controller_give_identical_hexapod_logs() {
    let spec = HexapodRun {
        seconds: 2.0,
        seed: 5,
        params: HexapodParams {
            terrain: Terrain::Slope(10.0),
            ..HexapodParams::default()
        },
        ..HexapodRun::default()
    };
    let (base, _) = identical(&spec, RobotKind::Hexapod, Mode::Baseline, None);
    let blob = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/hexapod-slope10.gnw"
    ))
    .unwrap();
    let (learned, _) = identical(&spec, RobotKind::Hexapod, Mode::Learned, Some(&blob));
    // The learned tick runs six legs of the 128-wide network: far more work than the CPG.
    assert!(learned.0 > 2 * base.0, "{learned:?} vs {base:?}");
    // Within the 20 ms tick at 480 MHz (9.6 M cycles), one instruction per cycle.
    assert!(learned.2 < 9_600_000, "{learned:?}");
}

/// The authors' trained snake actor (data/deep-sea-snake), quantised as `policy
/// import-paper` does.
fn authors_actor() -> Vec<u8> {
    let path = ganglion_data::path("deep-sea-snake/converted/model-50000.weights.json").unwrap();
    let json = ganglion_data::read_text(&path).unwrap();
    ganglion_firmware::nn::quant::reference_blobs(&json)
        .unwrap()
        .1
}

/// The centroid's forward progress of a snake run's log (first and last row's position,
/// along the body's start heading as the simulator reports it: columns 2 and 3 are x, y).
fn progress(log: &str, spec: &SnakeRun) -> f64 {
    let row = |l: &str| -> (f64, f64) {
        let v: Vec<f64> = l
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        (v[2], v[3])
    };
    let (a, b) = (
        row(log.lines().nth(1).unwrap()),
        row(log.lines().last().unwrap()),
    );
    let dir = ganglion_hil_sim::snake::travel_direction(&spec.world());
    ganglion_hil_sim::snake::forward_progress(dir, [a.0, a.1, 0.0], [b.0, b.1, 0.0])
}

#[test]
fn the_image_and_the_soft_controller_give_identical_snake_logs() {
    let spec = SnakeRun {
        seconds: 4.0,
        seed: 3,
        pegs: Some(PegArrayParams::default()),
        ..SnakeRun::default()
    };
    // The compliant controller, then the authors' actor in the image's flash slot.
    let (compliant, log) = identical(&spec, RobotKind::Snake, Mode::Baseline, None);
    let actor = authors_actor();
    let (learned, alog) = identical(&spec, RobotKind::Snake, Mode::Learned, Some(&actor));
    let (p, q) = (progress(&log, &spec), progress(&alog, &spec));
    println!(
        "through the pegs in {} s: compliant {p:.3} m, the authors' actor {q:.3} m forward",
        spec.seconds
    );
    // Both drive the snake forward between the pegs (0.26 m per 4.9 s on open ground).
    assert!(p > 0.1 && q > 0.1, "compliant {p:.3} m, actor {q:.3} m");
    assert!(
        learned.0 > compliant.0,
        "the actor adds inference: {learned:?} vs {compliant:?}"
    );
    // The snake's period is pi/160 s (19.6 ms: 9.4 M cycles at 480 MHz).
    assert!(learned.2 < 9_400_000, "{learned:?}");
}

#[test]
fn a_wrong_robot_or_damaged_flash_slot_boots_the_baseline_and_says_so() {
    let spec = HexapodRun {
        seconds: 1.0,
        seed: 2,
        ..HexapodRun::default()
    };
    let cfg = node_config(RobotKind::Hexapod, Mode::Learned, true);
    // What the baseline gait gives (the soft controller with no policy, learned mode).
    let mut banks = Banks::new();
    let (baseline, _) = run(&spec, |ep| SoftController::new(cfg, &mut banks, ep));
    let snake = authors_actor();
    let hexapod = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/hexapod-slope10.gnw"
    ))
    .unwrap();
    let good = encode_region(&BootConfig::from_node_config(&cfg, true), Some(&hexapod));
    // A flipped weight byte after the slot was written: the slot's CRC-32C fails.
    let mut flipped = good.clone();
    let at = slots::SLOTS_OFFSET + slots::SECTOR + hexapod.len() / 2;
    flipped[at] ^= 0x20;
    // The same flip written with a fresh slot CRC: the blob's own CRC-32 fails at load.
    let mut bad_blob = hexapod.clone();
    bad_blob[hexapod.len() / 2] ^= 0x20;
    let cases: [(&str, Vec<u8>); 3] = [
        (
            "a snake blob",
            encode_region(&BootConfig::from_node_config(&cfg, true), Some(&snake)),
        ),
        ("a flipped byte under the slot CRC", flipped),
        (
            "a flipped byte under the blob CRC",
            encode_region(&BootConfig::from_node_config(&cfg, true), Some(&bad_blob)),
        ),
    ];
    let pil_cfg = image();
    for (what, region) in cases {
        let (log, mut pil) = run(&spec, |ep| {
            PilController::start_with_boot_block(&pil_cfg, true, &region, ep).unwrap()
        });
        let st = pil.counters().unwrap();
        let (stats, refused) = (st.stats, st.boot_refused);
        let printed = pil.finish().unwrap();
        println!("{what}: {}", printed.lines().next().unwrap_or(""));
        assert!(refused, "{what}: the image did not report the refusal");
        assert!(
            printed.contains("policy refused (baseline gait)"),
            "{what}: {printed}"
        );
        assert_eq!(stats.policy_errors, 0, "{what}: no policy ran");
        assert_eq!(log, baseline, "{what}: the image ran the baseline gait");
    }
    // The good block boots the policy (and moves the robot differently).
    let (log, mut pil) = run(&spec, |ep| {
        PilController::start_with_boot_block(&pil_cfg, true, &good, ep).unwrap()
    });
    let st = pil.counters().unwrap();
    assert!(!st.boot_refused && st.live.is_some());
    assert!(pil.finish().unwrap().contains("policy live"));
    assert_ne!(log, baseline);
}

#[test]
fn a_policy_uploaded_over_the_bus_into_the_image_stabilises_the_hexapod_on_a_slope() {
    let blob = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/hexapod-slope10.gnw"
    ))
    .unwrap();
    let episodes = 3;
    let t0 = std::time::Instant::now();
    let (soft_up, soft, soft_rig) =
        ganglion_tests::slope_episodes(&blob, episodes, &ControllerChoice::Soft);
    let soft_s = t0.elapsed().as_secs_f64();
    let t0 = std::time::Instant::now();
    let (up, pil, rig) =
        ganglion_tests::slope_episodes(&blob, episodes, &ControllerChoice::Pil(image()));
    let pil_s = t0.elapsed().as_secs_f64();
    println!("upload into the image: {up}");
    for (s, p) in soft.iter().zip(&pil) {
        println!("soft {s:?}\npil  {p:?}");
    }
    let rate =
        |o: &[BusOutcome]| o.iter().filter(|o| o.success).count() as f64 / o.len().max(1) as f64;
    println!(
        "stabilised on the 10° slope (realism on, seed 11): image {:.0} %, soft controller {:.0} % of {episodes}; \
         bus time {:.1} s; wall {pil_s:.1} s with the image, {soft_s:.1} s soft; image counters {:?}",
        100.0 * rate(&pil),
        100.0 * rate(&soft),
        rig.bus_seconds,
        rig.controller
    );
    assert_eq!(
        up.live.crc32,
        ganglion_protocol::crc::transfer_crc(&blob),
        "the image runs the uploaded blob"
    );
    assert_eq!(up.live, soft_up.live);
    assert_eq!(rig.controller.swaps, 1, "one swap, at a tick boundary");
    assert_eq!((rig.controller.overruns, rig.controller.trips), (0, 0));
    assert_eq!(pil, soft, "the same episodes, start for start");
    assert_eq!(
        rig.controller, soft_rig.controller,
        "the same node counters"
    );
    assert_eq!(rig.bus_seconds, soft_rig.bus_seconds);
    assert!(
        rate(&pil) >= 2.0 / 3.0,
        "the image stabilised {:.0} %",
        100.0 * rate(&pil)
    );
}

/// `blob` with another policy version (the header's version field, the CRC-32 trailer
/// recomputed): a different policy to the receiver, byte for byte.
fn with_version(blob: &[u8], version: u32) -> Vec<u8> {
    let mut b = blob.to_vec();
    b[12..16].copy_from_slice(&version.to_le_bytes());
    let n = b.len() - 4;
    let c = ganglion_protocol::crc::crc32(&b[..n]);
    b[n..].copy_from_slice(&c.to_le_bytes());
    b
}

/// A policy that goes live is written to the other flash slot, booted on trial after a
/// reset, and confirmed; a power cut (QEMU killed) at every pass of that write, then a
/// reboot from the same flash file, always boots a whole policy: the old one or the new,
/// never a mix. The snake and the authors' actor (988 bytes): the upload is short.
#[test]
fn a_policy_survives_a_reset_and_a_power_cut_mid_write_never_mixes() {
    use ganglion_host::uploader::{UploadOptions, UploadParty, Uploader};
    use ganglion_protocol::crc::transfer_crc;
    let v1 = authors_actor();
    let v2 = with_version(&v1, 2);
    let (c1, c2) = (transfer_crc(&v1), transfer_crc(&v2));
    let dir = std::env::temp_dir().join(format!("ganglion-pil-flash-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut image = image();
    image.flash = Some(dir.join("psram.bin"));
    let cfg = node_config(RobotKind::Snake, Mode::Learned, false);
    let region = encode_region(&BootConfig::from_node_config(&cfg, true), Some(&v1));

    // Boot v1 from slot A, upload v2 over the bus, then run `extra` more ms and cut the power.
    let cut_after = |extra_ms: u64| -> (u32, String) {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let (robot_ep, ctl_ep, mut host_ep) = (
            bus.endpoint("robot"),
            bus.endpoint("ctl"),
            bus.endpoint("host"),
        );
        let mut robot = ganglion_rig::RobotParty::new(RobotKind::Snake, robot_ep, 1);
        let mut pil = PilController::start_with_boot_block(&image, false, &region, ctl_ep).unwrap();
        let mut up = Uploader::new(&v2, UploadOptions::classic(0)).unwrap();
        let mut sched = ganglion_rig::Scheduler::virtual_time(bus.clone());
        let mut swapped_at = None;
        let mut host = UploadParty::new(&mut host_ep, Some(&mut up));
        let mut ticks = 0;
        while sched.now() < 20_000_000_000 {
            sched
                .step(
                    &mut [&mut robot as &mut dyn Party, &mut pil, &mut host],
                    u64::MAX,
                )
                .unwrap();
            if let Some(Err(e)) = host.take_outcome() {
                panic!("upload: {e}");
            }
            let now = sched.now();
            // The node's counters once per tick (each question is a round trip).
            if pil.ticks() != ticks {
                ticks = pil.ticks();
                if swapped_at.is_none() && pil.counters().unwrap().stats.swaps == 1 {
                    swapped_at = Some(now);
                }
            }
            if swapped_at.is_some_and(|t| now >= t + extra_ms * 1_000_000) {
                break;
            }
        }
        assert!(swapped_at.is_some(), "v2 never went live");
        pil.power_cut();
        let flash = image.flash.as_ref().unwrap();
        std::fs::copy(flash, flash.with_extension("cut")).unwrap();
        // Reboot from the flash file as the cut left it.
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let mut pil = PilController::reboot(&image, false, bus.endpoint("ctl")).unwrap();
        let st = pil.counters().unwrap();
        let live = st.live.map(|p| p.crc32).unwrap_or(0);
        let printed = pil.finish().unwrap();
        (live, printed.lines().next().unwrap_or("").to_string())
    };
    let mut seen = Vec::new();
    // The write takes a pass per sector step (6 for this blob; the passes come with the
    // ticks and the active frames, about 50 ms of them here): cut 0-140 ms after the swap,
    // every 20 ms. (The byte-by-byte cuts are firmware/src/board/slots.rs's unit test.)
    for extra in (0..=140).step_by(20) {
        let (live, line) = cut_after(extra);
        println!(
            "cut {extra:3} ms after the swap: boots {} ({line})",
            if live == c1 {
                "v1"
            } else if live == c2 {
                "v2"
            } else {
                "?"
            }
        );
        assert!(
            live == c1 || live == c2,
            "cut at {extra} ms: booted crc {live:#x}, neither policy"
        );
        seen.push(live);
    }
    assert_eq!(
        seen.first(),
        Some(&c1),
        "a cut at the swap keeps the old policy"
    );
    assert_eq!(
        seen.last(),
        Some(&c2),
        "a finished write boots the new one (on trial)"
    );
    println!(
        "{} cuts: v1 {} times, v2 {} times, nothing else",
        seen.len(),
        seen.iter().filter(|&&c| c == c1).count(),
        seen.iter().filter(|&&c| c == c2).count()
    );
    // As the last cut left the flash: v2 written, not yet booted.
    let saved = std::fs::read(image.flash.as_ref().unwrap().with_extension("cut")).unwrap();
    // (a) A trial boot that dies before confirming: the next boot reverts to v1.
    std::fs::write(image.flash.as_ref().unwrap(), &saved).unwrap();
    let boot_line = |pil: PilController<MemEndpoint>| {
        let printed = pil.finish().unwrap();
        printed.lines().next().unwrap_or("").to_string()
    };
    let bus = MemBus::new(BusConfig::CLASSIC_1M);
    let mut trial = PilController::reboot(&image, false, bus.endpoint("ctl")).unwrap();
    // Once it answers it has booted (and written its trial marker); then the power goes.
    assert!(trial
        .counters()
        .unwrap()
        .live
        .is_some_and(|p| p.crc32 == c2));
    trial.power_cut();
    let mut pil = PilController::reboot(&image, false, bus.endpoint("ctl2")).unwrap();
    let st = pil.counters().unwrap();
    let line = boot_line(pil);
    println!("a trial that never confirmed, then a reboot: {line}");
    assert_eq!(st.live.map(|p| p.crc32), Some(c1), "reverted to v1");
    assert!(line.contains("slot A"), "{line}");
    // (b) A trial boot that runs its good ticks confirms, and boots without trial after.
    std::fs::write(image.flash.as_ref().unwrap(), &saved).unwrap();
    let spec = SnakeRun {
        seconds: 5.5,
        seed: 1,
        ..SnakeRun::default()
    };
    let (_, pil) = run(&spec, |ep| {
        PilController::reboot(&image, false, ep).unwrap()
    });
    let printed = pil.finish().unwrap();
    println!("{}", printed.trim_end());
    assert!(
        printed.contains("slot B, on trial") && printed.contains("confirms 1"),
        "{printed}"
    );
    let mut pil = PilController::reboot(&image, false, bus.endpoint("ctl3")).unwrap();
    let st = pil.counters().unwrap();
    let line = boot_line(pil);
    println!("after confirming: {line}");
    assert_eq!(st.live.map(|p| p.crc32), Some(c2));
    assert!(line.contains("slot B") && !line.contains("trial"), "{line}");
    std::fs::remove_dir_all(&dir).ok();
}
