//! Online training over the bus: the trainer as one party on the CAN bus, the controller
//! (the firmware core: an MCU, or `ganglion controller`) and the robot (real, or the
//! simulator) as the others.
//!
//! ```text
//!  host                                   controller                      robot
//!  SetParam episode ticks, settle,   ──>  every n-th tick: random stance,
//!   training actions, seed; Learned       CtrlMsg::Episode, hold it for  ──> placed in it
//!  upload v1 (Begin/Chunk/Commit)    ──>  the settle ticks, then the      (sim) / moved
//!                                         policy samples actions            there (real)
//!  ExperienceCollector <── telemetry ───  obs, action, prob, VE, contact
//!  episode closed (next Episode msg) -> ingest into the legs' pools -> A3C round
//!  every K episodes: quantize, upload v+1 ──> committed, live at the next episode start
//! ```
//!
//! Lost telemetry is counted and the episode learned from what arrived (see
//! [`HexapodTrainer::ingest_bus_episode`]); an episode is only learned from when the policy
//! that ran it is the latest one exported or the one before (the controller swaps at
//! episode starts, so each episode runs exactly one version, named in its announcement).
//!
//! Sans-IO: [`BusTrainer::on_frame`] and [`BusTrainer::poll`] take `now` and frames; the
//! caller owns the clock and the bus. Learning runs inline (deterministic: the caller's
//! clock does not advance while it learns; the in-memory bus on virtual time then repeats a
//! run exactly) or on a worker thread (a real robot keeps walking while the host learns).

use std::collections::{BTreeMap, VecDeque};
use std::sync::mpsc::{channel, Receiver, Sender};

use ganglion_rig::{Party, RigError};
use std::thread::JoinHandle;

use anyhow::{anyhow, bail, Result};
use ganglion_protocol::frame::{CanBus, Frame};
use ganglion_protocol::ids;
use ganglion_protocol::msg::{CtrlMsg, HostMsg, Mode, Param};
use ganglion_protocol::robot::RobotKind;
use ganglion_protocol::transfer::{next_transfer_id, Reassembler, SegState};

use crate::env::MultiAgentEnv;
use crate::hexport::{self, ExportReport};
use crate::online::{Episode, ExperienceCollector};
use crate::train::hexapod::{EpisodeSummary, HexapodTrainer};
use crate::uploader::{UploadOptions, UploadPoll, UploadReport, Uploader};
use ganglion_rig::controller::Outbox;

/// Settings of a run.
#[derive(Clone, Debug)]
pub struct BusTrainOptions {
    /// Controller node.
    pub node: u8,
    /// Episodes to learn from.
    pub episodes: u64,
    /// Export and upload the weights every this many learned episodes.
    pub upload_every: u64,
    /// Policy ticks per episode (after the settle).
    pub active_ticks: u32,
    /// Ticks holding the start stance at each episode start.
    pub settle_ticks: u32,
    /// Seed of the controller's stance and action sampling.
    pub seed: u64,
    /// Policy id of the blobs.
    pub policy_id: u32,
    /// How uploads are sent (frame kind, pacing).
    pub upload: UploadOptions,
    /// Learn on a worker thread (true) or inline, blocking the caller (deterministic).
    pub threaded: bool,
}

impl BusTrainOptions {
    /// The paper's episodes (250 policy ticks after a 25-tick settle), uploads every 4
    /// episodes, classic CAN.
    pub fn new(node: u8, episodes: u64, seed: u64) -> Self {
        let mut upload = UploadOptions::classic(node);
        upload.progress_bar = false;
        // A committed policy goes live at the next episode start: up to one episode later.
        upload.live_timeout_ns = 30_000_000_000;
        BusTrainOptions {
            node,
            episodes,
            upload_every: 4,
            active_ticks: 250,
            settle_ticks: 25,
            seed,
            policy_id: 0x4845_5841, // "HEXA"
            upload,
            threaded: false,
        }
    }

    /// Ticks per episode, settle included.
    pub fn episode_ticks(&self) -> u32 {
        self.settle_ticks + self.active_ticks
    }
}

/// Counters of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BusTrainStats {
    /// Episodes announced by the controller.
    pub announced: u64,
    /// Episodes learned from.
    pub learned: u64,
    /// Episodes run without a policy or by an outdated one (not learned from).
    pub discarded: u64,
    /// Episodes whose telemetry was too incomplete to learn from.
    pub unusable: u64,
    /// Uploads completed (policy live on the controller).
    pub uploads: u64,
    /// Telemetry records lost on the bus.
    pub records_lost: u64,
    /// Telemetry records received.
    pub records: u64,
    /// Transfers that failed to reassemble.
    pub bad_transfers: u64,
    /// Latest version live on the controller.
    pub live_version: u32,
    /// Each learned episode: (episode index, policy version, records lost).
    pub episodes: Vec<(u64, u32, u32)>,
}

/// Work for the learner.
enum Job {
    Learn(Box<Episode>),
    Export(u32),
}

/// What the learner gives back.
enum Done {
    Learned(Option<EpisodeSummary>),
    Blob(u32, Result<(Vec<u8>, ExportReport)>),
}

/// The trainer plus the recent observations that calibrate each export.
struct Learner<E: MultiAgentEnv> {
    trainer: HexapodTrainer<E>,
    recent: VecDeque<Vec<Vec<f32>>>,
    policy_id: u32,
    seed: u64,
}

impl<E: MultiAgentEnv> Learner<E> {
    fn run(&mut self, job: Job) -> Done {
        match job {
            Job::Learn(ep) => {
                for a in &ep.agents {
                    self.recent
                        .push_back(a.steps.iter().map(|r| r.obs.to_vec()).collect());
                }
                // The legs' sequences of the last two episodes calibrate the next export.
                while self.recent.len() > 2 * ep.agents.len().max(1) {
                    self.recent.pop_front();
                }
                let out = self
                    .trainer
                    .ingest_bus_episode(&ep)
                    .map(|(t, s, r)| self.trainer.learn_round(t, s, r));
                Done::Learned(out)
            }
            Job::Export(version) => {
                let mut policy = self.trainer.policy();
                let calib: Vec<Vec<Vec<f32>>> = if self.recent.is_empty() {
                    // Nothing from the robot yet: roll the policy out in process.
                    hexport::calibration(&mut self.trainer.env, &mut policy, 2, self.seed)
                } else {
                    self.recent.iter().cloned().collect()
                };
                Done::Blob(
                    version,
                    hexport::export(policy.net(), &calib, self.policy_id, version),
                )
            }
        }
    }
}

enum Engine<E: MultiAgentEnv + Send + 'static> {
    Inline(Box<Learner<E>>, VecDeque<Done>),
    Thread {
        tx: Option<Sender<Job>>,
        rx: Receiver<Done>,
        handle: Option<JoinHandle<Learner<E>>>,
    },
}

impl<E: MultiAgentEnv + Send + 'static> Engine<E> {
    fn submit(&mut self, job: Job) {
        match self {
            Engine::Inline(l, out) => {
                let d = l.run(job);
                out.push_back(d);
            }
            Engine::Thread { tx: Some(tx), .. } => {
                let _ = tx.send(job);
            }
            Engine::Thread { tx: None, .. } => {}
        }
    }

    fn take(&mut self) -> Option<Done> {
        match self {
            Engine::Inline(_, out) => out.pop_front(),
            Engine::Thread { rx, .. } => rx.try_recv().ok(),
        }
    }

    fn finish(self) -> Result<HexapodTrainer<E>> {
        match self {
            Engine::Inline(l, _) => Ok(l.trainer),
            Engine::Thread {
                tx, rx, mut handle, ..
            } => {
                drop(tx);
                drop(rx);
                handle
                    .take()
                    .ok_or_else(|| anyhow!("learner already joined"))?
                    .join()
                    .map(|l| l.trainer)
                    .map_err(|_| anyhow!("the learner thread panicked"))
            }
        }
    }
}

/// The trainer's side of online training over the bus.
pub(crate) struct BusTrainer<E: MultiAgentEnv + Send + 'static> {
    opts: BusTrainOptions,
    engine: Engine<E>,
    collector: ExperienceCollector,
    reasm: Reassembler<64, 1>,
    /// Policy version of each announced episode.
    versions: BTreeMap<u64, u32>,
    /// Setup messages still to send.
    setup: VecDeque<HostMsg<'static>>,
    outbox: Outbox,
    tids: (u8, u8),
    uploader: Option<Uploader<'static>>,
    /// Exported blobs waiting for the uploader (newest wins).
    queued: Option<&'static [u8]>,
    exported: u32,
    exporting: bool,
    in_flight: u64,
    summaries: Vec<EpisodeSummary>,
    uploads: Vec<UploadReport>,
    export_reports: Vec<(u32, ExportReport)>,
    stats: BusTrainStats,
    error: Option<anyhow::Error>,
}

impl<E: MultiAgentEnv + Send + 'static> BusTrainer<E> {
    /// Train `trainer`'s network with the robot behind controller `opts.node`.
    pub(crate) fn new(trainer: HexapodTrainer<E>, opts: BusTrainOptions) -> Self {
        let learner = Learner {
            trainer,
            recent: VecDeque::new(),
            policy_id: opts.policy_id,
            seed: opts.seed,
        };
        let engine = if opts.threaded {
            let (tx, jobs) = channel::<Job>();
            let (done_tx, rx) = channel::<Done>();
            let handle = std::thread::spawn(move || {
                let mut l = learner;
                while let Ok(job) = jobs.recv() {
                    if done_tx.send(l.run(job)).is_err() {
                        break;
                    }
                }
                l
            });
            Engine::Thread {
                tx: Some(tx),
                rx,
                handle: Some(handle),
            }
        } else {
            Engine::Inline(Box::new(learner), VecDeque::new())
        };
        let n = opts.episode_ticks();
        let setup = VecDeque::from(vec![
            HostMsg::SetParam {
                param: Param::Seed,
                value: (opts.seed % (1 << 24)) as f32,
            },
            HostMsg::SetParam {
                param: Param::Greedy,
                value: 0.0,
            },
            HostMsg::SetParam {
                param: Param::TelemetryEvery,
                value: 1.0,
            },
            HostMsg::SetParam {
                param: Param::TrainingActions,
                value: 1.0,
            },
            HostMsg::SetParam {
                param: Param::EpisodeSettle,
                value: opts.settle_ticks as f32,
            },
            HostMsg::SetParam {
                param: Param::EpisodeTicks,
                value: n as f32,
            },
            HostMsg::SelectRobot {
                robot: RobotKind::Hexapod,
                mode: Mode::Learned,
            },
        ]);
        let legs = 6;
        let mut t = BusTrainer {
            collector: ExperienceCollector::new(opts.node, legs, n).with_settle(opts.settle_ticks),
            opts,
            engine,
            reasm: Reassembler::new(),
            versions: BTreeMap::new(),
            setup,
            outbox: Outbox::default(),
            tids: (0, 0),
            uploader: None,
            queued: None,
            exported: 0,
            exporting: false,
            in_flight: 0,
            summaries: Vec::new(),
            uploads: Vec::new(),
            export_reports: Vec::new(),
            stats: BusTrainStats::default(),
            error: None,
        };
        // Version 1: the initial weights, so the controller has a policy to sample.
        t.export_next();
        t
    }

    fn export_next(&mut self) {
        self.exported += 1;
        self.exporting = true;
        self.engine.submit(Job::Export(self.exported));
    }

    /// Counters.
    pub(crate) fn stats(&self) -> BusTrainStats {
        let c = self.collector.stats();
        let mut s = self.stats.clone();
        s.records_lost = c.lost;
        s.records = c.records;
        s.bad_transfers = c.bad_transfers;
        s
    }

    /// One summary per learned episode.
    pub(crate) fn summaries(&self) -> &[EpisodeSummary] {
        &self.summaries
    }

    /// The completed uploads.
    pub(crate) fn uploads(&self) -> &[UploadReport] {
        &self.uploads
    }

    /// Quantization reports of the exports, by version.
    pub(crate) fn export_reports(&self) -> &[(u32, ExportReport)] {
        &self.export_reports
    }

    /// True when the run has learned from all its episodes.
    pub(crate) fn is_done(&self) -> bool {
        self.stats.learned >= self.opts.episodes
    }

    /// Offer a frame from the bus.
    pub(crate) fn on_frame(&mut self, now: u64, f: &Frame) {
        self.collector.on_frame(f);
        if let Some(u) = self.uploader.as_mut() {
            u.on_frame(now, f);
        }
        if let Some((index, tick, version)) = announced(&mut self.reasm, self.opts.node, f) {
            self.stats.announced += 1;
            self.versions.insert(u64::from(index), version);
            // Everything of the episodes before has been sent by now.
            self.collector.close_through(tick);
        }
    }

    fn send_msg<B: CanBus>(&mut self, now: u64, msg: &HostMsg<'_>, bus: &mut B) -> Result<()> {
        send_host_msg(
            self.opts.node,
            self.opts.upload.kind,
            &mut self.tids.0,
            msg,
            &mut self.outbox,
        )?;
        self.outbox.flush(now, bus);
        Ok(())
    }

    /// Send what is due, learn from closed episodes, start uploads. Returns when it wants to
    /// run again (`None`: only when a frame arrives).
    pub(crate) fn poll<B: CanBus>(&mut self, now: u64, bus: &mut B) -> Result<Option<u64>> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.outbox.flush(now, bus);
        while let Some(m) = self.setup.pop_front() {
            self.send_msg(now, &m, bus)?;
        }
        // Results of the learner.
        while let Some(d) = self.engine.take() {
            match d {
                Done::Learned(s) => {
                    self.in_flight = self.in_flight.saturating_sub(1);
                    match s {
                        Some(s) => {
                            self.stats.learned += 1;
                            self.summaries.push(s);
                            let k = self.opts.upload_every.max(1);
                            if self.stats.learned.is_multiple_of(k) && !self.is_done() {
                                self.export_next();
                            }
                        }
                        None => self.stats.unusable += 1,
                    }
                }
                Done::Blob(v, r) => {
                    self.exporting = false;
                    let (blob, rep) = r?;
                    self.export_reports.push((v, rep));
                    // Kept for the run's lifetime (the uploader borrows it): ~230 kB a blob.
                    self.queued = Some(Box::leak(blob.into_boxed_slice()));
                }
            }
        }
        // Closed episodes.
        while let Some(ep) = self.collector.pop_episode() {
            let version = self.versions.get(&ep.index).copied().unwrap_or(0);
            let current = self.stats.live_version;
            // On-policy: the version live now, or the one before (an upload may have
            // finished while the episode's telemetry was in flight).
            let fresh = version > 0 && version + 1 >= current;
            if !fresh || self.stats.learned + self.in_flight >= self.opts.episodes {
                self.stats.discarded += 1;
                continue;
            }
            self.stats.episodes.push((ep.index, version, ep.lost()));
            self.in_flight += 1;
            self.engine.submit(Job::Learn(Box::new(ep)));
        }
        self.versions = self.versions.split_off(
            &self
                .versions
                .keys()
                .next_back()
                .copied()
                .unwrap_or(0)
                .saturating_sub(8),
        );
        // Uploads.
        if self.uploader.is_none() {
            if let Some(blob) = self.queued.take() {
                let mut u = Uploader::new(blob, self.opts.upload)?;
                u.set_transfer_ids(self.tids);
                self.uploader = Some(u);
            }
        }
        let mut wake = None;
        if let Some(u) = self.uploader.as_mut() {
            match u.poll(now, bus)? {
                UploadPoll::Done(r) => {
                    self.tids = u.transfer_ids();
                    self.stats.uploads += 1;
                    self.stats.live_version = r.live.version;
                    self.uploads.push(r);
                    self.uploader = None;
                }
                UploadPoll::Running => wake = u.next_wakeup(now),
            }
        }
        if !self.outbox.is_empty() {
            wake = Some(now + 100_000);
        }
        if self.opts.threaded && (self.in_flight > 0 || self.exporting) {
            // Look for the learner's results now and then.
            wake = Some(wake.map_or(now + 5_000_000, |w: u64| w.min(now + 5_000_000)));
        }
        Ok(wake)
    }

    /// Stop: wait for the learner and hand back the trainer (for its checkpoint).
    pub(crate) fn finish(self) -> Result<HexapodTrainer<E>> {
        if let Some(u) = &self.uploader {
            let p = u.progress();
            if p.chunks_confirmed < p.chunks_total {
                // Not an error: the controller keeps the live policy.
                eprintln!(
                    "note: the upload of version {} stopped at {}/{} chunks",
                    self.exported, p.chunks_confirmed, p.chunks_total
                );
            }
        }
        self.engine.finish()
    }
}

/// Fails with a clear message when a run cannot learn (e.g. the controller never
/// announced an episode).
pub(crate) fn check_progress(stats: &BusTrainStats, waited_s: f64) -> Result<()> {
    if stats.announced == 0 && waited_s > 60.0 {
        bail!(
            "no episode announced by the controller in {waited_s:.0} s: is a controller on the \
             bus (e.g. `ganglion controller --robot hexapod --bus IFACE --lockstep`) with a robot \
             (`ganglion sim hexapod --bus IFACE --lockstep`)?"
        );
    }
    Ok(())
}

/// The host's side of a run with the robot in this process (see [`run_with_simulated_robot`]):
/// frames in, frames out on the bus it is given. [`OnBus`] makes it a rig [`Party`] on its
/// endpoint.
pub trait HostParty {
    /// Offer a frame from the bus.
    fn on_frame(&mut self, now: u64, f: &Frame);
    /// Send what is due; returns when it wants to run again.
    fn poll(&mut self, now: u64, bus: &mut ganglion_bus::Endpoint) -> Result<Option<u64>>;
    /// True when the run is over.
    fn is_done(&self) -> bool;
    /// The episodes learned so far and the counters (none for a host that does not learn).
    fn progress(&self) -> (&[EpisodeSummary], BusTrainStats) {
        (&[], BusTrainStats::default())
    }
}

impl<E: MultiAgentEnv + Send + 'static> HostParty for BusTrainer<E> {
    fn on_frame(&mut self, now: u64, f: &Frame) {
        BusTrainer::on_frame(self, now, f)
    }
    fn poll(&mut self, now: u64, bus: &mut ganglion_bus::Endpoint) -> Result<Option<u64>> {
        BusTrainer::poll(self, now, bus)
    }
    fn is_done(&self) -> bool {
        BusTrainer::is_done(self)
    }
    fn progress(&self) -> (&[EpisodeSummary], BusTrainStats) {
        (self.summaries(), self.stats())
    }
}

/// The robot's side at the end of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigReport {
    /// The controller's counters.
    pub controller: ganglion_firmware::node::NodeStats,
    /// The controller's bus counters (frames in and out, lost to bus errors).
    pub link: ganglion_rig::controller::LinkStats,
    /// The simulator's counters.
    pub sim: ganglion_rig::hexapod::HexapodSimStats,
    /// Bus time the run took, s (virtual on the in-memory bus).
    pub bus_seconds: f64,
}

/// A [`HostParty`] on its endpoint: a rig [`Party`]. An error of the host ends the run (it
/// is kept for the caller, as the scheduler knows only [`RigError`]).
pub(crate) struct OnBus<'h> {
    host: &'h mut dyn HostParty,
    bus: ganglion_bus::Endpoint,
    wake: Option<u64>,
    error: Option<anyhow::Error>,
}

impl Party for OnBus<'_> {
    fn poll(&mut self, now: u64) -> std::result::Result<(), RigError> {
        while let Ok(Some(f)) = self.bus.try_recv(now) {
            self.host.on_frame(now, &f);
        }
        match self.host.poll(now, &mut self.bus) {
            Ok(w) => self.wake = w,
            Err(e) => {
                let msg = format!("{e:#}");
                self.error = Some(e);
                return Err(RigError::new("host", msg));
            }
        }
        Ok(())
    }
    fn next_wakeup(&self, _now: u64) -> Option<u64> {
        [self.wake, self.bus.next_release_ns()]
            .into_iter()
            .flatten()
            .min()
    }
}

/// Three parties on `open`: the soft controller (the firmware core, ticking on SYNC) and
/// the simulated hexapod (gated lockstep) on their own endpoints, and `host` on a third;
/// the in-memory bus runs on virtual time, an interface on the wall clock. Runs until the
/// host is done or `limit_ns` of bus time passed (an error). `each` runs after every pass.
pub fn run_with_simulated_robot(
    open: &mut ganglion_bus::OpenBus,
    node: u8,
    link: ganglion_protocol::transfer::FrameKind,
    sim: ganglion_rig::hexapod::HexapodSimConfig,
    host: &mut dyn HostParty,
    limit_ns: u64,
    mut each: impl FnMut(&dyn HostParty),
) -> Result<RigReport> {
    use ganglion_rig::{node_config, Banks, RobotKind, Scheduler, SoftController};
    // Receivers first: vcan drops frames nobody is bound to.
    let mut robot_bus = open.endpoint("robot")?;
    // The robot takes only its commands and the episode announcements, as module firmware
    // filters in hardware: the uploads and telemetry on a real interface must not fill its
    // socket while it computes a physics step (commands were lost that way in the VM).
    ganglion_bus::open::set_filters(&mut robot_bus, &ganglion_rig::hexapod::accepted_ids())?;
    let ctl_bus = open.endpoint("controller")?;
    let host_bus = open.endpoint("host")?;
    let mut banks = Banks::new();
    let mut cfg = node_config(RobotKind::Hexapod, Mode::Baseline, true);
    cfg.node = node;
    cfg.link = link;
    let mut ctl = SoftController::new(cfg, &mut banks, ctl_bus);
    let mut robot = Some(ganglion_rig::hexapod::HexapodSim::new(
        robot_bus,
        ganglion_rig::hexapod::HexapodSimConfig { node, ..sim },
    ));
    let on_iface = matches!(open.spec(), ganglion_bus::BusSpec::Iface(_));
    let mut sched = Scheduler::for_bus(open);
    // On an interface the robot runs on its own thread, as it would be its own machine: a
    // slow physics step (in the emulated VM) then holds up only the robot, not the
    // controller's and the host's handling of the bus. On the in-memory bus everything runs
    // in this thread, in a fixed order, on virtual time: repeatable bit for bit.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut robot_thread = None;
    // (`take` only on an interface: on the in-memory bus the robot stays in this thread.)
    if let Some(mut r) = robot.take_if(|_| on_iface) {
        let stop = stop.clone();
        robot_thread = Some(std::thread::spawn(
            move || -> Result<ganglion_rig::hexapod::HexapodSimStats> {
                let mut sched = Scheduler::real_time();
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    sched.step(&mut [&mut r], u64::MAX)?;
                }
                Ok(r.stats())
            },
        ));
    }
    let mut host_side = OnBus {
        host,
        bus: host_bus,
        wake: None,
        error: None,
    };
    while !host_side.host.is_done() {
        if sched.now() > limit_ns {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            bail!(
                "the run did not finish in {:.0} s of bus time",
                sched.now() as f64 / 1e9
            );
        }
        if robot_thread.as_ref().is_some_and(|t| t.is_finished()) {
            break;
        }
        let r = match robot.as_mut() {
            Some(r) => sched.step(
                &mut [r as &mut dyn Party, &mut ctl, &mut host_side],
                u64::MAX,
            ),
            None => sched.step(&mut [&mut ctl as &mut dyn Party, &mut host_side], u64::MAX),
        };
        if let Some(e) = host_side.error.take() {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            // Say where the parties were: a host error is often a robot or a controller that
            // stopped ticking.
            let sim = match robot_thread.take() {
                Some(t) => t.join().ok().and_then(|r| r.ok()),
                None => robot.as_ref().map(|r| r.stats()),
            };
            let st = ctl.stats();
            return Err(e.context(format!(
                "after {:.2} s of bus time: controller {} ticks ({} overruns, {} trips, {} swaps), robot {:?}",
                sched.now() as f64 / 1e9,
                st.ticks,
                st.overruns,
                st.trips,
                st.swaps,
                sim
            )));
        }
        r?;
        each(&*host_side.host);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sim_stats = match robot_thread {
        Some(t) => t
            .join()
            .map_err(|_| anyhow!("the simulator thread panicked"))??,
        None => robot.map(|r| r.stats()).unwrap_or_default(),
    };
    if !host_side.host.is_done() {
        bail!("the simulator stopped before the run was done");
    }
    Ok(RigReport {
        controller: ctl.stats(),
        link: ctl.link(),
        sim: sim_stats,
        bus_seconds: sched.now() as f64 / 1e9,
    })
}

/// What an online training run with the simulated robot gives back.
pub struct SimRunResult<E: MultiAgentEnv> {
    /// The trainer (checkpoint it, export its policy).
    pub trainer: HexapodTrainer<E>,
    /// One summary per learned episode.
    pub summaries: Vec<EpisodeSummary>,
    /// Counters of the trainer's side.
    pub stats: BusTrainStats,
    /// Completed uploads.
    pub uploads: Vec<UploadReport>,
    /// Quantization reports, by version.
    pub export_reports: Vec<(u32, ExportReport)>,
    /// The robot's side.
    pub rig: RigReport,
}

/// Online training with the robot in this process ([`run_with_simulated_robot`]).
/// `on_episode` sees every learned episode's summary.
pub fn train_with_simulated_robot<E: MultiAgentEnv + Send + 'static>(
    open: &mut ganglion_bus::OpenBus,
    trainer: HexapodTrainer<E>,
    opts: BusTrainOptions,
    sim: ganglion_rig::hexapod::HexapodSimConfig,
    mut on_episode: impl FnMut(&EpisodeSummary, &BusTrainStats),
) -> Result<SimRunResult<E>> {
    let (node, link) = (opts.node, opts.upload.kind);
    // Generous: every episode may run three times (episodes of an outdated policy are not
    // learned from), plus the first upload.
    let mut limit_ns = (opts.episodes + 4) * 3 * u64::from(opts.episode_ticks()) * 20_000_000;
    if matches!(open.spec(), ganglion_bus::BusSpec::Iface(_)) {
        // On the wall clock, gated lockstep stretches time when a party is slow (an
        // emulated machine) and inline learning holds everyone: be generous.
        limit_ns *= 10;
    }
    let mut opts = opts;
    if matches!(open.spec(), ganglion_bus::BusSpec::Iface(_)) {
        // On the wall clock the controller must keep being served while the host learns.
        opts.threaded = true;
    }
    let mut bt = BusTrainer::new(trainer, opts);
    let mut seen = 0;
    let rig = {
        // The callback needs the trainer's own type: poll it through a thin wrapper.
        struct Watch<
            'a,
            E: MultiAgentEnv + Send + 'static,
            F: FnMut(&EpisodeSummary, &BusTrainStats),
        > {
            bt: &'a mut BusTrainer<E>,
            seen: &'a mut usize,
            f: F,
        }
        impl<E: MultiAgentEnv + Send + 'static, F: FnMut(&EpisodeSummary, &BusTrainStats)> HostParty
            for Watch<'_, E, F>
        {
            fn on_frame(&mut self, now: u64, f: &Frame) {
                self.bt.on_frame(now, f)
            }
            fn poll(&mut self, now: u64, bus: &mut ganglion_bus::Endpoint) -> Result<Option<u64>> {
                let w = self.bt.poll(now, bus)?;
                while *self.seen < self.bt.summaries().len() {
                    let st = self.bt.stats();
                    (self.f)(&self.bt.summaries()[*self.seen], &st);
                    *self.seen += 1;
                }
                Ok(w)
            }
            fn is_done(&self) -> bool {
                self.bt.is_done()
            }
        }
        let mut w = Watch {
            bt: &mut bt,
            seen: &mut seen,
            f: &mut on_episode,
        };
        run_with_simulated_robot(open, node, link, sim, &mut w, limit_ns, |_| {})?
    };
    let stats = bt.stats();
    let summaries = bt.summaries().to_vec();
    let uploads = bt.uploads().to_vec();
    let export_reports = bt.export_reports().to_vec();
    let trainer = bt.finish()?;
    Ok(SimRunResult {
        trainer,
        summaries,
        stats,
        uploads,
        export_reports,
        rig,
    })
}

/// One evaluation episode on the bus.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusOutcome {
    /// Episode index.
    pub episode: u64,
    /// Stabilized (every leg |VE| < 7.07 mm after ≥ 10 ticks, by the controller's own
    /// estimate in its telemetry) within the episode.
    pub success: bool,
    /// Ticks (after the settle) until it was.
    pub ticks: Option<usize>,
    /// Telemetry records lost.
    pub lost: u32,
}

/// Host party that uploads a policy and then scores the controller's episodes with it.
pub struct BusEvaluator<'b> {
    node: u8,
    kind: ganglion_protocol::transfer::FrameKind,
    episodes: usize,
    setup: VecDeque<HostMsg<'static>>,
    outbox: Outbox,
    tids: (u8, u8),
    uploader: Option<Uploader<'b>>,
    version: u32,
    live: bool,
    collector: ExperienceCollector,
    reasm: Reassembler<64, 1>,
    versions: BTreeMap<u64, u32>,
    /// The upload's report, once live.
    pub upload: Option<UploadReport>,
    /// Scored episodes.
    pub outcomes: Vec<BusOutcome>,
}

impl<'b> BusEvaluator<'b> {
    /// Upload `blob` to controller `node` and score `episodes` episodes of `active_ticks`
    /// policy ticks (after `settle` ticks in the start stance), greedy, with the training
    /// action set if `training_actions`.
    pub fn new(
        blob: &'b [u8],
        upload: UploadOptions,
        episodes: usize,
        active_ticks: u32,
        settle: u32,
        training_actions: bool,
    ) -> Result<Self> {
        let node = upload.node;
        let n = settle + active_ticks;
        let mut up = upload;
        up.live_timeout_ns = up.live_timeout_ns.max(4 * u64::from(n) * 20_000_000);
        let uploader = Uploader::new(blob, up)?;
        let version = ganglion_protocol::blob::Blob::parse(blob)
            .map_err(|e| anyhow!("not a policy blob: {e:?}"))?
            .header()
            .policy_version;
        let p = |param, value| HostMsg::SetParam { param, value };
        let setup = VecDeque::from(vec![
            p(Param::Greedy, 1.0),
            p(Param::TelemetryEvery, 1.0),
            p(
                Param::TrainingActions,
                if training_actions { 1.0 } else { 0.0 },
            ),
            p(Param::EpisodeSettle, settle as f32),
            p(Param::EpisodeTicks, n as f32),
            HostMsg::SelectRobot {
                robot: RobotKind::Hexapod,
                mode: Mode::Learned,
            },
        ]);
        Ok(BusEvaluator {
            node,
            kind: upload.kind,
            episodes,
            setup,
            outbox: Outbox::default(),
            tids: (0, 0),
            uploader: Some(uploader),
            version,
            live: false,
            collector: ExperienceCollector::new(node, 6, n).with_settle(settle),
            reasm: Reassembler::new(),
            versions: BTreeMap::new(),
            upload: None,
            outcomes: Vec::new(),
        })
    }

    /// Stabilized share of the scored episodes.
    pub fn success_rate(&self) -> f64 {
        let ok = self.outcomes.iter().filter(|o| o.success).count();
        ok as f64 / self.outcomes.len().max(1) as f64
    }
}

impl HostParty for BusEvaluator<'_> {
    fn on_frame(&mut self, now: u64, f: &Frame) {
        self.collector.on_frame(f);
        if let Some(u) = self.uploader.as_mut() {
            u.on_frame(now, f);
        }
        if let Some((index, tick, version)) = announced(&mut self.reasm, self.node, f) {
            self.versions.insert(u64::from(index), version);
            self.collector.close_through(tick);
        }
    }

    fn poll(&mut self, now: u64, bus: &mut ganglion_bus::Endpoint) -> Result<Option<u64>> {
        self.outbox.flush(now, bus);
        while let Some(m) = self.setup.pop_front() {
            send_host_msg(self.node, self.kind, &mut self.tids.0, &m, &mut self.outbox)?;
            self.outbox.flush(now, bus);
        }
        let mut wake = None;
        if let Some(u) = self.uploader.as_mut() {
            u.set_transfer_ids(self.tids);
            match u.poll(now, bus)? {
                UploadPoll::Done(r) => {
                    self.tids = u.transfer_ids();
                    self.upload = Some(r);
                    self.live = true;
                    self.uploader = None;
                }
                UploadPoll::Running => {
                    self.tids = u.transfer_ids();
                    wake = u.next_wakeup(now);
                }
            }
        }
        while let Some(ep) = self.collector.pop_episode() {
            let v = self.versions.get(&ep.index).copied().unwrap_or(0);
            if !self.live || v != self.version || self.outcomes.len() >= self.episodes {
                continue;
            }
            let at = ep.stabilized_at().map(|(_, steps)| steps);
            self.outcomes.push(BusOutcome {
                episode: ep.index,
                success: at.is_some(),
                ticks: at,
                lost: ep.lost(),
            });
        }
        if !self.outbox.is_empty() {
            wake = Some(now + 100_000);
        }
        Ok(wake)
    }

    fn is_done(&self) -> bool {
        self.outcomes.len() >= self.episodes
    }
}

/// An episode announcement (index, first tick, policy version) of controller `node`, when
/// `f` completes one on its heartbeat stream.
fn announced(reasm: &mut Reassembler<64, 1>, node: u8, f: &Frame) -> Option<(u32, u32, u32)> {
    if Some(f.id()) != ids::heartbeat(node) {
        return None;
    }
    match reasm.push(f) {
        Ok(Some(t)) => match CtrlMsg::decode(t.payload) {
            Ok(CtrlMsg::Episode {
                index,
                tick,
                version,
            }) => Some((index, tick, version)),
            _ => None,
        },
        _ => None,
    }
}

/// Queue a host message to controller `node` as a link transfer.
pub(crate) fn send_host_msg(
    node: u8,
    kind: ganglion_protocol::transfer::FrameKind,
    tid: &mut u8,
    msg: &HostMsg<'_>,
    outbox: &mut Outbox,
) -> Result<()> {
    let id = ids::host_to_ctrl(node).ok_or_else(|| anyhow!("bad node {node}"))?;
    let mut buf = [0u8; 64];
    let n = msg
        .encode(&mut buf)
        .map_err(|e| anyhow!("encode {msg:?}: {e:?}"))?;
    let payload = &buf[..n];
    let mut seg = SegState::new(id, kind, *tid, payload);
    *tid = next_transfer_id(*tid);
    while let Some(f) = seg.next_frame(payload) {
        outbox.push(f);
    }
    Ok(())
}

/// Online training with the controller and the robot elsewhere on the bus (other processes,
/// or hardware): the trainer alone on its endpoint, on the wall clock, learning on a worker
/// thread so the telemetry keeps being read. Prints a status line now and then; fails with a
/// clear message when no controller announces an episode.
pub(crate) fn train_alone<E: MultiAgentEnv + Send + 'static>(
    open: &mut ganglion_bus::OpenBus,
    trainer: HexapodTrainer<E>,
    mut opts: BusTrainOptions,
    mut on_episode: impl FnMut(&EpisodeSummary, &BusTrainStats),
) -> Result<HexapodTrainer<E>> {
    opts.threaded = true;
    let bus = open.endpoint("host")?;
    let mut bt = BusTrainer::new(trainer, opts);
    let mut sched = ganglion_rig::Scheduler::for_bus(open);
    let mut seen = 0;
    {
        let mut host = OnBus {
            host: &mut bt,
            bus,
            wake: None,
            error: None,
        };
        while !host.host.is_done() {
            let r = sched.step(&mut [&mut host as &mut dyn Party], u64::MAX);
            if let Some(e) = host.error.take() {
                return Err(e);
            }
            r?;
            // The summaries of the trainer behind the adapter.
            let (summaries, stats) = host.host.progress();
            while seen < summaries.len() {
                on_episode(&summaries[seen], &stats);
                seen += 1;
            }
            check_progress(&stats, sched.now() as f64 / 1e9)?;
        }
    }
    bt.finish()
}
