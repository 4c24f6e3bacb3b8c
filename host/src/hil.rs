//! The demo's bus step: the simulated hexapod (hil-sim, rapier3d) standing on a 10° slope
//! behind its virtual CAN modules, the soft controller (the firmware node, ticking on the
//! simulator's SYNC) driving it, and the host uploading a policy, all on one in-memory
//! classic CAN bus at 1 Mbit/s. Everything crosses the bus as frames.

use ganglion_bus::mem::{BusConfig, MemBus};
use ganglion_hil_sim::hexapod::Terrain;
use ganglion_hil_sim::node::{SimClock, SimNode, SimNodeConfig};
use ganglion_hil_sim::world::HexapodSetup;
use ganglion_protocol::ids::Class;
use ganglion_protocol::msg::Mode;
use ganglion_protocol::robot::HexapodDescription;

use crate::bustrain::BusRunError;
use crate::error::{Error, FileOp};
use crate::uploader::{UploadError, UploadOptions, UploadParty, UploadReport, Uploader};
use ganglion_rig::{node_config, Banks, Party, RobotKind, Scheduler, SoftController};

/// What the bus step measured.
#[derive(Clone, Debug)]
pub(crate) struct UploadSummary {
    /// The uploader's report.
    pub report: UploadReport,
    /// Controller ticks during the run.
    pub ticks: u32,
    /// Controller deadlines missed (lost or unserviced SYNCs, overruns).
    pub missed: u32,
    /// Watchdog trips.
    pub trips: u32,
    /// Tick at which the uploaded policy went live.
    pub swap_tick: u32,
    /// Longest queue wait of an actuator command or feedback frame, ns.
    pub worst_control_wait_ns: u64,
    /// Bus utilisation by everything but the upload's bulk frames (control, sensors, SYNC,
    /// heartbeats, telemetry, link answers).
    pub control_share: f64,
}

impl UploadSummary {
    /// Payload rate as a fraction of the capacity the other traffic leaves free: the
    /// free bus time times the data-field byte rate of back-to-back 8-byte frames
    /// (8 bytes per 125 bits at 1 Mbit/s: the bit count of an 8-byte frame with typical
    /// stuffing, as the protocol README defines it).
    pub(crate) fn fraction_of_free(&self) -> f64 {
        let free = (1.0 - self.control_share).max(1e-9);
        let capacity = free * 1e6 / 125.0 * 8.0;
        self.report.throughput() / capacity
    }

    /// One line for tables.
    pub(crate) fn summary(&self) -> String {
        format!(
            "{} B in {:.2} s ({:.1} kB/s, {:.2} of the capacity the other traffic leaves free, bus share {:.0} %); \
             live at tick {}; {} ticks, {} deadline misses, {} watchdog trips, worst control-frame wait {:.0} us",
            self.report.bytes,
            self.report.seconds,
            self.report.throughput() / 1e3,
            self.fraction_of_free(),
            100.0 * self.report.bus_share(),
            self.swap_tick,
            self.ticks,
            self.missed,
            self.trips,
            self.worst_control_wait_ns as f64 / 1e3
        )
    }
}

/// Upload `blob` to the soft controller while it holds the simulated hexapod standing on a
/// 10° slope (baseline CPG until the policy goes live, then the policy).
pub(crate) fn upload_while_standing(
    blob: &[u8],
    seed: u64,
    candump: Option<&std::path::Path>,
    faults: (ganglion_bus::FaultSpec, u64),
) -> Result<UploadSummary, BusRunError> {
    // The bus (with its can-utils log and faults, if asked for) as every command opens it.
    let mut open = ganglion_bus::OpenBus::open_with(
        &ganglion_bus::BusSpec::Mem { fd: false },
        candump,
        faults.0,
        faults.1,
    )?;
    let bus: MemBus = open.mem().cloned().ok_or(BusRunError::NotInMemory)?;
    debug_assert_eq!(bus.config(), BusConfig::CLASSIC_1M);
    let desc = HexapodDescription::PAPER;
    // Placed as training, eval and the bus simulator place it (dropped onto the slope at
    // its clearance; it was built 0.25 m up and fell from there).
    let world = HexapodSetup::new(desc, Terrain::Slope(10.0), seed).standing(seed);
    // hil-sim sends the protocol's sensor payloads itself: the node sits on the bus directly.
    let mut sim = SimNode::new(
        open.endpoint("robot")?,
        world,
        SimNodeConfig {
            // The robot's own 20 ms tick; it sends SYNC and the controller ticks on it.
            clock: SimClock::RealTime,
            seed,
            ..SimNodeConfig::default()
        },
    );
    let mut banks = Banks::new();
    let cfg = node_config(RobotKind::Hexapod, Mode::Learned, true);
    let mut ctl = SoftController::new(cfg, &mut banks, open.endpoint("controller")?);
    let mut opts = UploadOptions::classic(0);
    opts.progress_bar = false;
    let mut up = Uploader::new(blob, opts)?;
    let node = opts.node;
    up.set_bus_config(bus.config());
    let mut host = UploadParty::new(open.endpoint("host")?, Some(up));
    let mut sched = Scheduler::virtual_time(bus.clone());
    let limit = 120_000_000_000u64;
    let report: UploadReport = loop {
        if let Some(r) = host.take_outcome() {
            break r?;
        }
        if sched.now() >= limit {
            return Err(UploadError::TimedOut {
                node,
                seconds: sched.now() as f64 / 1e9,
                progress: host
                    .uploader()
                    .map(|u| u.progress_line())
                    .unwrap_or_default(),
            }
            .into());
        }
        sched.step(
            &mut [&mut sim as &mut dyn Party, &mut ctl, &mut host],
            limit,
        )?;
    };
    // Keep running one more second on the new policy.
    let end = sched.now() + 1_000_000_000;
    sched.run_until(&mut [&mut sim as &mut dyn Party, &mut ctl, &mut host], end)?;
    let st = ctl.stats();
    let load = bus.load();
    let control = load.busy_ns() - load.class(Class::Bulk).busy_ns;
    let worst = load
        .class(Class::ActuatorCommand)
        .max_wait_ns
        .max(load.class(Class::ActuatorFeedback).max_wait_ns);
    if let Some(path) = candump {
        open.flush().map_err(Error::io(FileOp::Write, path))?;
    }
    Ok(UploadSummary {
        report,
        ticks: st.ticks,
        missed: st.overruns,
        trips: st.trips,
        swap_tick: st.last_swap_tick,
        worst_control_wait_ns: worst,
        control_share: control as f64 / load.elapsed_ns.max(1) as f64,
    })
}
