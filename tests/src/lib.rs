//! Shared helpers for Ganglion's end-to-end tests (the tests live in `tests/tests/`): the
//! simulator (or scripted modules), the soft controller and the host as three parties on one
//! bus — the in-memory bus on virtual time, or a real SocketCAN interface named by
//! `GANGLION_VCAN` on the wall clock — plus fault injection that tests can switch on and off
//! while the parties run.
#![deny(missing_docs)]

use std::sync::{Arc, Mutex};

use ganglion_firmware::nn::{quantize, seeded_calibration, FloatNet, QuantOptions};
use ganglion_host::bus::{AnyBus, BusSpec, OpenBus};
use ganglion_host::softctl::{
    node_config, Banks, Clock, Rig, Robot, RobotParty, SoftController, SyncGate,
};
use ganglion_host::uploader::{UploadPoll, UploadReport, Uploader};
use ganglion_protocol::fault::{FaultConfig, FaultInjector};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::msg::Mode;

/// A hexapod policy blob with seeded weights (the shape the trainer exports), quantized with
/// a seeded calibration set.
pub fn hexapod_blob(seed: u64, policy_id: u32, version: u32) -> Vec<u8> {
    let net = FloatNet::hexapod(seed);
    let calib = seeded_calibration(seed ^ 0xABCD, 4, 40, 7);
    let opts = QuantOptions {
        policy_id,
        policy_version: version,
        ..Default::default()
    };
    match quantize(&net, &calib, &opts) {
        Ok((blob, _)) => blob,
        Err(e) => panic!("quantize: {e:?}"),
    }
}

/// The bus of this run: the interface `GANGLION_VCAN` names, else the in-memory bus.
pub fn bus_spec() -> BusSpec {
    match std::env::var("GANGLION_VCAN") {
        Ok(i) if !i.is_empty() => BusSpec::Iface(i),
        _ => BusSpec::Mem { fd: false },
    }
}

/// True when the run is over a real interface.
pub fn on_vcan() -> bool {
    matches!(bus_spec(), BusSpec::Iface(_))
}

/// Faults a test switches while the parties run (shared by the wrapped endpoints).
#[derive(Debug, Default)]
pub struct FaultPlan {
    /// Current time, ns (set by the harness each pass).
    pub now: u64,
    /// Receive-side faults (loss, bit flips) of the controller.
    pub ctl_rx: Option<FaultInjector>,
    /// Receive-side faults of the host.
    pub host_rx: Option<FaultInjector>,
    /// The controller is bus-off in `[from, to)` ns: nothing in or out.
    pub ctl_bus_off: Option<(u64, u64)>,
    /// Frames the controller lost to bus-off (received, sent).
    pub bus_off_lost: (u64, u64),
}

impl FaultPlan {
    /// `drop` frame loss on what the controller and the host receive.
    pub fn lossy(&mut self, drop: f64, seed: u64) {
        self.ctl_rx = Some(FaultInjector::new(FaultConfig::lossy(drop, 0.0), seed));
        self.host_rx = Some(FaultInjector::new(
            FaultConfig::lossy(drop, 0.0),
            seed ^ 0x55,
        ));
    }
}

/// Which side of the plan an endpoint is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The controller.
    Controller,
    /// The host.
    Host,
}

/// Error of a [`Faultable`] endpoint.
#[derive(Debug)]
pub enum FaultableError<E> {
    /// Bus-off.
    BusOff,
    /// The wrapped bus.
    Inner(E),
}

/// An endpoint that obeys a shared [`FaultPlan`].
pub struct Faultable<B> {
    inner: B,
    side: Side,
    plan: Arc<Mutex<FaultPlan>>,
}

impl<B: CanBus> Faultable<B> {
    /// Wrap `inner` as `side`.
    pub fn new(inner: B, side: Side, plan: Arc<Mutex<FaultPlan>>) -> Self {
        Faultable { inner, side, plan }
    }
}

fn off(p: &FaultPlan, side: Side) -> bool {
    side == Side::Controller && p.ctl_bus_off.is_some_and(|(a, b)| p.now >= a && p.now < b)
}

impl<B: CanBus> CanBus for Faultable<B> {
    type Error = FaultableError<B::Error>;

    fn try_send(&mut self, frame: &Frame) -> Result<(), TxError<Self::Error>> {
        {
            let mut p = self.plan.lock().unwrap_or_else(|e| e.into_inner());
            if off(&p, self.side) {
                p.bus_off_lost.1 += 1;
                return Err(TxError::Bus(FaultableError::BusOff));
            }
        }
        self.inner.try_send(frame).map_err(|e| match e {
            TxError::Full => TxError::Full,
            TxError::Bus(e) => TxError::Bus(FaultableError::Inner(e)),
        })
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, Self::Error> {
        let mut p = self.plan.lock().unwrap_or_else(|e| e.into_inner());
        let now = p.now;
        if off(&p, self.side) {
            // What arrives while bus-off is lost.
            while let Some(_f) = self.inner.try_recv().map_err(FaultableError::Inner)? {
                p.bus_off_lost.0 += 1;
            }
            return Ok(None);
        }
        let side = self.side;
        let inj = match side {
            Side::Controller => p.ctl_rx.as_mut(),
            Side::Host => p.host_rx.as_mut(),
        };
        match inj {
            None => self.inner.try_recv().map_err(FaultableError::Inner),
            Some(inj) => {
                while let Some(f) = self.inner.try_recv().map_err(FaultableError::Inner)? {
                    inj.push(now, &f);
                }
                Ok(inj.pop(now))
            }
        }
    }
}

/// Per-tick record of the controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickRecord {
    /// Tick index.
    pub tick: u32,
    /// Version of the live policy at that tick.
    pub live_version: Option<u32>,
    /// Held in the safe state.
    pub safe: bool,
}

/// Simulator (or scripted modules), soft controller and host on one bus.
pub struct Hil<'a> {
    /// The opened bus (in-memory or an interface).
    pub open: OpenBus,
    /// Controller and robot.
    pub rig: Rig<'a, Faultable<AnyBus>, AnyBus>,
    /// The host's endpoint.
    pub host: Faultable<AnyBus>,
    /// Time.
    pub clock: Clock,
    /// Faults.
    pub plan: Arc<Mutex<FaultPlan>>,
    /// One entry per controller tick.
    pub ticks: Vec<TickRecord>,
}

impl<'a> Hil<'a> {
    /// `robot` driven by a controller over `banks` (learned mode if `mode` says so) on the
    /// bus [`bus_spec`] names. On the in-memory bus time is virtual (deterministic); on an
    /// interface it is the wall clock.
    pub fn new(banks: &'a mut Banks, robot: Robot, mode: Mode) -> anyhow::Result<Hil<'a>> {
        let spec = bus_spec();
        let mut open = OpenBus::open(&spec, None)?;
        let plan = Arc::new(Mutex::new(FaultPlan::default()));
        // On a real interface start the receivers first: vcan drops frames nobody is bound
        // to.
        let robot_bus = open.endpoint("robot")?;
        let ctl_bus = Faultable::new(open.endpoint("controller")?, Side::Controller, plan.clone());
        let host = Faultable::new(open.endpoint("host")?, Side::Host, plan.clone());
        // Over a real interface (in CI: inside an emulated VM, 5-20x slower than here) the
        // robot is the time master in lockstep: it sends the next SYNC once the controller's
        // commands of the last tick arrived, so a slow machine slows time instead of making
        // the controller miss deadlines. On the in-memory bus the controller runs on its timer.
        let lockstep = matches!(spec, BusSpec::Iface(_));
        let mut cfg = node_config(robot, mode, lockstep);
        cfg.greedy = true;
        let ctl = SoftController::new(cfg, banks, ctl_bus);
        let mut robot = match (lockstep, robot) {
            // The snake simulator is the SYNC master in gated lockstep over an interface.
            (true, Robot::Snake) => RobotParty::snake_gated(robot_bus, 1, 500_000_000),
            _ => RobotParty::new(robot, robot_bus, false, 1),
        };
        if let (true, RobotParty::Scripted(r)) = (lockstep, &mut robot) {
            r.sync = Some(SyncGate::new(18, 40_000_000, 20_000_000));
        }
        let clock = match spec {
            BusSpec::Mem { .. } => Clock::virtual_time(100_000),
            BusSpec::Iface(_) => Clock::real_time(),
        };
        Ok(Hil {
            open,
            rig: Rig { ctl, robot },
            host,
            clock,
            plan,
            ticks: Vec::new(),
        })
    }

    /// The scripted modules (hexapod runs).
    pub fn script(&mut self) -> Option<&mut ganglion_firmware::node::script::ScriptedModules> {
        match &mut self.rig.robot {
            RobotParty::Scripted(r) => Some(&mut r.script),
            RobotParty::Snake { .. } | RobotParty::Hexapod(_) => None,
        }
    }

    /// Change the fault plan.
    pub fn faults(&self) -> std::sync::MutexGuard<'_, FaultPlan> {
        self.plan.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Run for `ns` more, with an upload in progress if given; returns the upload's report
    /// when it finished during this run (the run then goes on to the end).
    pub fn run_for(
        &mut self,
        ns: u64,
        mut up: Option<&mut Uploader<'_>>,
    ) -> anyhow::Result<Option<UploadReport>> {
        let until = self.clock.now() + ns;
        let mut report = None;
        let mem = self.open.mem().cloned();
        while self.clock.now() < until {
            let now = self.clock.now();
            self.faults().now = now;
            let before = self.rig.ctl.stats().ticks;
            let w = self.rig.poll(now)?;
            if self.rig.ctl.stats().ticks != before {
                let n = self.rig.ctl.node();
                self.ticks.push(TickRecord {
                    tick: n.stats().last_tick,
                    live_version: n.live_policy().map(|p| p.version),
                    safe: n.is_safe_state(),
                });
            }
            let mut hw = None;
            if let Some(u) = up.as_deref_mut() {
                while let Ok(Some(f)) = self.host.try_recv() {
                    u.on_frame(now, &f);
                }
                if report.is_none() {
                    if let UploadPoll::Done(r) = u.poll(now, &mut self.host)? {
                        report = Some(r);
                    }
                    hw = u.next_wakeup(now);
                }
            } else {
                // The host is on the bus and drains what it gets.
                while let Ok(Some(_)) = self.host.try_recv() {}
            }
            let wake = [w, hw, Some(until)].into_iter().flatten().min();
            self.clock.advance(wake, mem.as_ref());
        }
        Ok(report)
    }

    /// Ticks at which the live policy version changed, with the new version.
    pub fn version_changes(&self) -> Vec<(u32, Option<u32>)> {
        self.ticks
            .windows(2)
            .filter(|w| w[0].live_version != w[1].live_version)
            .map(|w| (w[1].tick, w[1].live_version))
            .collect()
    }
}
