//! `ganglion flash` without a board: the dry run's plan and slot image, the refusals, and the
//! real sequence run against a stand-in probe-rs that records its command lines.

mod common;
use common::ganglion;

use std::path::Path;

use ganglion_firmware::board::slots::{self, BootChoice, RamFlash};

const POLICY: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/hexapod-slope10.gnw"
);

/// What the board boots from a slot image.
fn boots(region: &mut [u8]) -> Option<(usize, bool, Vec<u8>)> {
    let mut f = RamFlash::with_layout(region, slots::H7_BANK_LAYOUT);
    match slots::choose(&mut f).unwrap() {
        BootChoice::Slot(s) => Some((s.index, s.confirmed, slots::blob(&f, &s).to_vec())),
        BootChoice::Baseline { .. } => None,
    }
}

#[test]
fn dry_run_prints_the_plan_and_writes_a_slot_image_the_board_boots() {
    let d = common::tmp("flash", "dry");
    let out = d.join("slots.bin");
    let (ok, stdout, stderr) = ganglion(
        &[
            "flash",
            "--board",
            "stm32h743",
            "--robot",
            "hexapod",
            "--policy",
            POLICY,
            "--dry-run",
            "--slots-out",
            out.to_str().unwrap(),
        ],
        None,
    );
    println!("{stdout}{stderr}");
    assert!(ok, "{stderr}");
    for want in [
        "cargo build --release",
        "probe-rs download --chip STM32H743ZITx",
        "--binary-format bin --base-address 0x08100000",
        "probe-rs reset --chip STM32H743ZITx",
    ] {
        assert!(stdout.contains(want), "missing `{want}` in:\n{stdout}");
    }
    let mut region = std::fs::read(&out).unwrap();
    assert_eq!(region.len(), slots::H7_BANK_LAYOUT.region_len());
    let blob = std::fs::read(POLICY).unwrap();
    assert_eq!(boots(&mut region), Some((0, true, blob)));

    // --clear-slots: both erased, the board boots the baseline gait.
    let (ok, stdout, stderr) = ganglion(
        &[
            "flash",
            "--clear-slots",
            "--dry-run",
            "--slots-out",
            out.to_str().unwrap(),
        ],
        None,
    );
    assert!(ok, "{stderr}");
    assert!(stdout.contains("both slots erased"), "{stdout}");
    let mut region = std::fs::read(&out).unwrap();
    assert!(region.iter().all(|&b| b == 0xFF));
    assert_eq!(boots(&mut region), None);
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn a_policy_the_board_would_refuse_is_not_flashed() {
    let d = common::tmp("flash", "refuse");
    let out = d.join("slots.bin");
    // A hexapod policy for the snake image.
    let (ok, _, stderr) = ganglion(
        &[
            "flash",
            "--robot",
            "snake",
            "--policy",
            POLICY,
            "--dry-run",
            "--slots-out",
            out.to_str().unwrap(),
        ],
        None,
    );
    assert!(!ok);
    assert!(stderr.contains("does not fit the snake"), "{stderr}");
    assert!(stderr.contains("hexapod-slope10.gnw"), "{stderr}");
    // A corrupted blob.
    let mut blob = std::fs::read(POLICY).unwrap();
    let mid = blob.len() / 2;
    blob[mid] ^= 0x40;
    let bad = d.join("bad.gnw");
    std::fs::write(&bad, &blob).unwrap();
    let (ok, _, stderr) = ganglion(
        &[
            "flash",
            "--policy",
            bad.to_str().unwrap(),
            "--dry-run",
            "--slots-out",
            out.to_str().unwrap(),
        ],
        None,
    );
    assert!(!ok);
    assert!(stderr.contains("does not load"), "{stderr}");
    // A missing file is named.
    let (ok, _, stderr) = ganglion(
        &["flash", "--policy", "/no/such/policy.gnw", "--dry-run"],
        None,
    );
    assert!(!ok);
    assert!(stderr.contains("/no/such/policy.gnw"), "{stderr}");
    assert!(
        !Path::new(&out).exists(),
        "a refused policy wrote a slot image"
    );
    let _ = std::fs::remove_dir_all(d);
}

#[cfg(unix)]
#[test]
fn flashing_runs_probe_rs_in_order_and_stops_without_a_probe() {
    use std::os::unix::fs::PermissionsExt;
    let d = common::tmp("flash", "probe");
    let log = d.join("calls.log");
    let fake = d.join("probe-rs");
    let elf = d.join("image.elf");
    std::fs::write(&elf, b"not really an ELF").unwrap();
    let script = |probes: &str| {
        format!(
            "#!/bin/sh\necho \"$@\" >> '{}'\nif [ \"$1\" = list ]; then printf '{probes}'; fi\nexit 0\n",
            log.display()
        )
    };
    let run = |probes: &str| {
        std::fs::write(&fake, script(probes)).unwrap();
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
        let _ = std::fs::remove_file(&log);
        let r = ganglion(
            &[
                "flash",
                "--policy",
                POLICY,
                "--image",
                elf.to_str().unwrap(),
                "--slots-out",
                d.join("slots.bin").to_str().unwrap(),
                "--probe-rs",
                fake.to_str().unwrap(),
            ],
            None,
        );
        (r, std::fs::read_to_string(&log).unwrap_or_default())
    };
    // A probe attached: list, then the image, the slots and the reset, in that order.
    let ((ok, stdout, stderr), calls) = run(
        "The following debug probes were found:\\n[0]: STLINK-V3 -- 0483:374e:001 (ST-LINK)\\n",
    );
    println!("{stdout}{stderr}{calls}");
    assert!(ok, "{stderr}");
    let calls: Vec<&str> = calls.lines().collect();
    assert_eq!(calls.len(), 4, "{calls:?}");
    assert_eq!(calls[0], "list");
    assert_eq!(
        calls[1],
        format!("download --chip STM32H743ZITx {}", elf.display())
    );
    assert_eq!(
        calls[2],
        format!(
            "download --chip STM32H743ZITx --binary-format bin --base-address 0x08100000 {}",
            d.join("slots.bin").display()
        )
    );
    assert_eq!(calls[3], "reset --chip STM32H743ZITx");
    // None attached: an error that says so, the plan printed, nothing flashed.
    let ((ok, stdout, stderr), calls) = run("No debug probes were found.\\n");
    assert!(!ok);
    assert!(stderr.contains("no debug probe attached"), "{stderr}");
    assert!(stdout.contains("probe-rs download"), "{stdout}");
    assert_eq!(calls.trim(), "list");
    let _ = std::fs::remove_dir_all(d);
}
