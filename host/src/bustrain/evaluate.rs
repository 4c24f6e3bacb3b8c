//! The evaluator: uploads a policy and scores the controller's episodes with it, from the
//! controller's own telemetry.

use super::*;

/// How much slower than real time gated lockstep may run on a slow machine before a wait
/// counted in bus time gives up (the emulated vcan VM: 4-5x).
const STRETCH: u64 = 10;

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
        // The blob goes live at the next episode start, up to one episode of `n` ticks after
        // the commit. The timeout is the controller's time (ns on the caller's clock): on the
        // wall clock, gated lockstep stretches a tick on a slow machine (the emulated vcan VM
        // ran 10-13 ticks/s instead of 50), so allow 4 episodes at a tenth of the real rate.
        up.live_timeout_ns = up
            .live_timeout_ns
            .max(4 * u64::from(n) * 20_000_000 * STRETCH);
        let uploader = Uploader::new(blob, up)?;
        let version = ganglion_protocol::blob::Blob::parse(blob)
            .map_err(UploadError::Blob)?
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
