//! Stateful fuzzing of the controller node: a harness that drives one [`Node`] with a
//! stream of [`Ev`]ents and checks its invariants after every event (panics on a violation,
//! so a fuzzer or a property test reports it). Used by `tests/node_fuzz.rs` (proptest under
//! `cargo test`) and by the cargo-fuzz target `node` (`fuzz/`), which reads events from raw
//! bytes with [`Ev::parse`].
//!
//! Invariants:
//! - no panic;
//! - the live bank is always a blob that parses, matches the CRC the node reports, fits the
//!   robot, and is byte for byte one of the good blobs (never a mix, never a refused one);
//! - the live policy changes only inside `poll` (at a tick boundary), never on a frame;
//! - every command frame decodes within the actuator limits, with finite values;
//! - the watchdog holds the robot (safe state) once no feedback at all has arrived for more
//!   than its tick budget, and the node leaves the safe state once every module answers
//!   again.

// A host-only test harness: a panic is how it reports a broken invariant.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use std::boxed::Box;
use std::collections::VecDeque;
use std::sync::OnceLock;
use std::vec::Vec;

use crate::nn::{quantize, seeded_calibration, FloatNet, PolicyBank, QuantOptions};
use crate::node::body::{BodyConfig, HexapodConfig};
use crate::node::script::ScriptedModules;
use crate::node::{Node, NodeConfig, TickSource};
use ganglion_protocol::actuator::Command;
use ganglion_protocol::blob::Blob;
use ganglion_protocol::crc::transfer_crc;
use ganglion_protocol::frame::{Frame, Id};
use ganglion_protocol::ids;
use ganglion_protocol::msg::{ArchDescriptor, HostMsg, Mode, Param};
use ganglion_protocol::robot::HexapodDescription;
use ganglion_protocol::transfer::{next_transfer_id, FrameKind, SegState};
use ganglion_protocol::upload::{SenderConfig, UploadSender};

/// A small policy blob (7 inputs, `actions` actions): hexapod-shaped with 3, snake-shaped
/// with 9. Small so an upload completes within a case.
pub fn small_blob(seed: u64, actions: usize, version: u32) -> Vec<u8> {
    let net = FloatNet::seeded_mlp(seed, 7, &[16], actions, 0.5);
    let calib = seeded_calibration(seed, 4, 40, 7);
    let opts = QuantOptions {
        policy_id: 7,
        policy_version: version,
        ..Default::default()
    };
    quantize(&net, &calib, &opts).expect("quantize").0
}

/// The blobs of the harness.
pub struct Blobs {
    /// The good hexapod blobs (index = version - 1); v1 boots in bank A.
    pub good: Vec<&'static [u8]>,
    /// A snake blob (refused: another robot's).
    pub snake: &'static [u8],
    /// v2 with one byte flipped: its own CRC-32 trailer no longer matches (refused).
    pub corrupted: &'static [u8],
}

/// The blobs, built once.
pub fn blobs() -> &'static Blobs {
    static B: OnceLock<Blobs> = OnceLock::new();
    B.get_or_init(|| {
        let leak = |v: Vec<u8>| -> &'static [u8] { Box::leak(v.into_boxed_slice()) };
        Blobs {
            good: (1..=3).map(|v| leak(small_blob(v as u64, 3, v))).collect(),
            snake: leak(small_blob(9, 9, 4)),
            corrupted: leak({
                let mut v = small_blob(2, 3, 2);
                let at = v.len() / 2;
                v[at] ^= 0x10;
                v
            }),
        }
    })
}

/// One event of a case.
#[derive(Clone, Debug)]
pub enum Ev {
    /// Time moves on by this many µs (up to 60 ms); the node polls; pending feedback and
    /// sensor frames arrive first.
    Advance(u32),
    /// Time jumps by this many ms (missed ticks).
    Jump(u16),
    /// A new upload session: 0, 1 = good v2, v3; 2 = the snake blob; 3 = a good blob with
    /// one byte flipped in the sender's copy (its CRC-32C then matches the flipped bytes,
    /// but the blob's own CRC-32 trailer does not).
    Upload(u8),
    /// The sender emits up to `n` frames into the lossy channel; then the channel delivers
    /// `deliver` of its frames, each dropped when its draw < `drop`, duplicated when
    /// < `dup`, with the order rotated by `rot`, one bit flipped when `flip` hits.
    Send {
        /// Frames the sender may emit.
        n: u8,
        /// Frames the channel delivers.
        deliver: u8,
        /// Drop threshold (of 32).
        drop: u8,
        /// Duplicate threshold (of 32, above `drop`).
        dup: u8,
        /// Rotation of the channel's queue (reordering).
        rot: u8,
        /// Flip bit `.1 % 8` of byte `.0` in one frame of the delivery.
        flip: Option<(u8, u8)>,
    },
    /// A frame on any id with any payload (the link ids and the actuator feedback ids are
    /// picked often).
    Garbage(u16, Vec<u8>),
    /// A well-formed host message (parameter write, SYNC-like, mode) with arbitrary values.
    Param(u8, f32),
    /// The modules stop (true) or resume (false) answering.
    Silence(bool),
}

/// The node's two weight banks, owned by the caller of [`Harness::new`] (on the heap: a
/// bank is 256 KiB).
pub struct HarnessBanks {
    a: Box<PolicyBank>,
    b: Box<PolicyBank>,
}

impl HarnessBanks {
    /// Two empty banks.
    #[allow(clippy::new_without_default)]
    pub fn new() -> HarnessBanks {
        HarnessBanks {
            a: Box::new(PolicyBank::new()),
            b: Box::new(PolicyBank::new()),
        }
    }
}

/// One node, its scripted modules, an upload sender and a lossy channel between them.
pub struct Harness<'a> {
    /// The node under test.
    pub node: Node<'a>,
    modules: ScriptedModules,
    /// Frames on their way to the node (feedback, sensor frames), delivered at Advance.
    to_node: VecDeque<Frame>,
    /// The lossy channel from the sender.
    channel: VecDeque<Frame>,
    /// (see the type)
    pub sender: Option<UploadSender<'static>>,
    /// The sender's (possibly corrupted) copy of the blob of this session.
    silent: bool,
    now: u64,
    /// Ticks in a row in which no feedback frame reached the node.
    ticks_without_feedback: u32,
    /// Ticks in a row with feedback from every module (and no jump).
    ticks_all_answered: u32,
    fb_this_tick: usize,
    jumped: bool,
    session: u32,
    tids: (u8, u8),
    /// (see the type)
    pub events: u64,
    channel_frames: u64,
}

/// The node's watchdog budget, ticks.
pub const WATCHDOG: u32 = 3;

impl<'a> Harness<'a> {
    /// A hexapod node (baseline mode, timer ticks) with v1 live in bank A.
    #[allow(clippy::new_without_default)]
    pub fn new(banks: &'a mut HarnessBanks) -> Harness<'a> {
        let HarnessBanks { a, b } = banks;
        let (a, b): (&'a mut PolicyBank, &'a mut PolicyBank) = (a, b);
        a.load_from(blobs().good[0]).expect("v1 loads");
        let mut cfg = NodeConfig::new(BodyConfig::Hexapod(HexapodConfig::default()));
        cfg.tick = TickSource::Timer;
        // Baseline mode keeps a tick cheap; swaps, the watchdog and the upload receiver are
        // the same in every mode.
        cfg.mode = Mode::Baseline;
        cfg.watchdog_ticks = WATCHDOG;
        let node = Node::new(cfg, a, b);
        let limits = HexapodDescription::PAPER.limits;
        Harness {
            node,
            modules: ScriptedModules::new(1, 18, limits, true, false),
            to_node: VecDeque::new(),
            channel: VecDeque::new(),
            sender: None,
            silent: false,
            now: 0,
            ticks_without_feedback: 0,
            ticks_all_answered: 0,
            fb_this_tick: 0,
            jumped: false,
            session: 0,
            tids: (0, 0),
            events: 0,
            channel_frames: 0,
        }
    }

    fn deliver(&mut self, f: &Frame) {
        let live = self.node.live_policy();
        let swaps = self.node.stats().swaps;
        if ids::fb_module(f.id()).is_some() {
            self.fb_this_tick += 1;
        }
        self.node.on_frame(self.now, f);
        assert_eq!(
            self.node.stats().swaps,
            swaps,
            "a swap on a frame, not at a tick"
        );
        assert_eq!(
            self.node.live_policy(),
            live,
            "the live policy changed on a frame"
        );
        self.check_live();
    }

    fn drain_node(&mut self) {
        let limits = HexapodDescription::PAPER.limits;
        while let Some(f) = self.node.pop_tx() {
            if ids::cmd_module(f.id()).is_some() {
                if let Ok(c) = Command::decode(f.data(), &limits) {
                    for (v, m) in [
                        (c.p_des, limits.p_max),
                        (c.v_des, limits.v_max),
                        (c.t_ff, limits.t_max),
                    ] {
                        assert!(v.is_finite() && v.abs() <= m, "command {c:?} out of range");
                    }
                    assert!(c.kp.is_finite() && (0.0..=limits.kp_max).contains(&c.kp));
                    assert!(c.kd.is_finite() && (0.0..=limits.kd_max).contains(&c.kd));
                }
                if !self.silent {
                    if let Some(fb) = self.modules.on_frame(&f) {
                        self.to_node.push_back(fb);
                    }
                }
            } else if Some(f.id()) == ids::ctrl_to_host(0) {
                if let Some(s) = self.sender.as_mut() {
                    let _ = s.on_frame(self.now, &f);
                }
            }
        }
    }

    fn check_live(&self) {
        let Some(p) = self.node.live_policy() else {
            return;
        };
        let blob = self.node.live_blob().expect("a live policy has its bytes");
        let parsed = Blob::parse(blob).expect("the live bank parses");
        assert_eq!(parsed.header().input_dim, 7);
        assert_eq!(
            transfer_crc(blob),
            p.crc32,
            "the live bank is not what the node reports"
        );
        assert!(
            blobs().good.contains(&blob),
            "the live bank is none of the good blobs ({} bytes)",
            blob.len()
        );
    }

    fn poll(&mut self) {
        while let Some(f) = self.to_node.pop_front() {
            self.deliver(&f);
        }
        let before = self.node.stats();
        self.node.poll(self.now);
        let st = self.node.stats();
        if st.overruns != before.overruns {
            // Missed ticks (a long advance or a jump) count as an overrun: the safe state
            // may follow, and the recovery count starts again.
            self.jumped = true;
        }
        if st.ticks != before.ticks {
            // A tick ran: account the feedback of the tick that ended.
            if self.fb_this_tick == 0 {
                self.ticks_without_feedback += 1;
            } else {
                self.ticks_without_feedback = 0;
            }
            if self.fb_this_tick >= 18 && !self.jumped {
                self.ticks_all_answered += 1;
            } else {
                self.ticks_all_answered = 0;
            }
            self.fb_this_tick = 0;
            self.jumped = false;
            if self.ticks_without_feedback > WATCHDOG + 1 {
                assert!(
                    self.node.is_safe_state(),
                    "{} ticks without feedback and not in the safe state",
                    self.ticks_without_feedback
                );
            }
            if self.ticks_all_answered > WATCHDOG + 2 {
                assert!(
                    !self.node.is_safe_state(),
                    "every module answered for {} ticks and still in the safe state",
                    self.ticks_all_answered
                );
            }
            for f in self.modules.end_tick().into_iter().flatten() {
                self.to_node.push_back(f);
            }
        }
        self.check_live();
        self.drain_node();
    }

    /// Apply one event, checking the invariants.
    pub fn run(&mut self, e: &Ev) {
        self.events += 1;
        match e {
            Ev::Advance(us) => {
                self.now += u64::from(*us) * 1000;
                self.poll();
            }
            Ev::Jump(ms) => {
                self.now += u64::from(*ms) * 1_000_000;
                self.jumped = true;
                self.poll();
            }
            Ev::Upload(k) => {
                let b = blobs();
                let blob: &'static [u8] = match k {
                    0 => b.good[1],
                    1 => b.good[2],
                    2 => b.snake,
                    _ => b.corrupted,
                };
                self.session += 1;
                let version = 10 + self.session;
                let mut cfg = SenderConfig::classic(0);
                cfg.reply_timeout_ns = 20_000_000;
                // Small chunks, as the uploader's --lossy picks: a lossy channel still lets
                // whole chunks through.
                cfg.chunk_size = 48;
                if let Some(s) = &self.sender {
                    self.tids = s.transfer_ids();
                }
                // A corrupted copy does not parse; describe it by the good one's arch.
                let a = ArchDescriptor::of(if *k == 3 { b.good[1] } else { blob }).expect("arch");
                let mut s = UploadSender::new(blob, 7, version, a, cfg).expect("sender");
                s.set_transfer_ids(self.tids.0, self.tids.1);
                self.sender = Some(s);
            }
            Ev::Send {
                n,
                deliver,
                drop,
                dup,
                rot,
                flip,
            } => {
                if let Some(s) = self.sender.as_mut() {
                    for _ in 0..*n {
                        match s.poll_transmit(self.now) {
                            Some(f) => self.channel.push_back(f),
                            None => break,
                        }
                    }
                }
                if !self.channel.is_empty() {
                    let r = usize::from(*rot) % self.channel.len();
                    self.channel.rotate_left(r);
                }
                for k in 0..*deliver {
                    let Some(mut f) = self.channel.pop_front() else {
                        break;
                    };
                    // A draw from the frame's running number and the event's own: deterministic
                    // per case, spread over the frames.
                    self.channel_frames += 1;
                    let draw = ((self.channel_frames ^ u64::from(*rot))
                        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                        >> 59) as u8;
                    if draw < *drop {
                        continue;
                    }
                    if let Some((at, bit)) = flip {
                        if *at % 16 == k % 16 && !f.data().is_empty() {
                            let mut d = f.data().to_vec();
                            let i = usize::from(*at) % d.len();
                            d[i] ^= 1 << (bit % 8);
                            if let Ok(g) = Frame::new(f.id(), &d) {
                                f = g;
                            }
                        }
                    }
                    self.deliver(&f);
                    if draw < *drop + *dup {
                        self.deliver(&f);
                    }
                }
                self.drain_node();
            }
            Ev::Garbage(id, data) => {
                if let Some(f) = Id::standard(*id).and_then(|i| Frame::new(i, data).ok()) {
                    self.deliver(&f);
                }
                self.drain_node();
            }
            Ev::Param(p, v) => {
                let param = match p {
                    0 => Param::Greedy,
                    1 => Param::Seed,
                    2 => Param::TelemetryEvery,
                    3 => Param::EpisodeTicks,
                    4 => Param::EpisodeSettle,
                    5 => Param::TrainingActions,
                    6 => Param::WatchdogMs,
                    _ => Param::Greedy,
                };
                // The watchdog parameter would move the budget the invariant checks against.
                if matches!(param, Param::WatchdogMs) {
                    return;
                }
                let msg = HostMsg::SetParam { param, value: *v };
                let mut buf = [0u8; 64];
                if let (Ok(n), Some(id)) = (msg.encode(&mut buf), ids::host_to_ctrl(0)) {
                    let mut seg = SegState::new(id, FrameKind::Classic, self.tids.0, &buf[..n]);
                    self.tids.0 = next_transfer_id(self.tids.0);
                    while let Some(f) = seg.next_frame(&buf[..n]) {
                        self.deliver(&f);
                    }
                }
                self.drain_node();
            }
            Ev::Silence(s) => self.silent = *s,
        }
    }
}

impl Ev {
    /// Events from raw bytes (the cargo-fuzz target's input): one tag byte per event, then
    /// its fields; stops where the bytes run out.
    pub fn parse(mut b: &[u8]) -> Vec<Ev> {
        let mut out = Vec::new();
        let take = |n: usize, b: &mut &[u8]| -> Option<Vec<u8>> {
            if b.len() < n {
                return None;
            }
            let (h, t) = b.split_at(n);
            *b = t;
            Some(h.to_vec())
        };
        while let Some(t) = take(1, &mut b) {
            let ev = match t[0] % 8 {
                0 | 1 => take(2, &mut b)
                    .map(|x| Ev::Advance(u32::from(u16::from_le_bytes([x[0], x[1]])))),
                2 => take(2, &mut b).map(|x| Ev::Jump(u16::from_le_bytes([x[0], x[1]]) % 3000)),
                3 => take(1, &mut b).map(|x| Ev::Upload(x[0] % 4)),
                4 => take(7, &mut b).map(|x| Ev::Send {
                    n: x[0] % 64,
                    deliver: x[1] % 64,
                    drop: x[2] % 33,
                    dup: x[3] % 17,
                    rot: x[4],
                    flip: (x[5] & 1 == 1).then_some((x[5] >> 1, x[6])),
                }),
                5 => take(3, &mut b).and_then(|x| {
                    let id = u16::from_le_bytes([x[0], x[1]]) & 0x7FF;
                    let n = usize::from(x[2] % 9);
                    take(n, &mut b).map(|d| Ev::Garbage(id, d))
                }),
                6 => take(5, &mut b)
                    .map(|x| Ev::Param(x[0] % 10, f32::from_le_bytes([x[1], x[2], x[3], x[4]]))),
                _ => take(1, &mut b).map(|x| Ev::Silence(x[0] & 1 == 1)),
            };
            match ev {
                Some(e) => out.push(e),
                None => break,
            }
        }
        out
    }
}
