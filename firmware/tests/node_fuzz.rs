//! Stateful fuzzing of the controller node (proptest, runs under `cargo test`): arbitrary
//! sequences of events (ticks and jumps in time, upload sessions of good, wrong-robot and
//! corrupted blobs whose frames are dropped, duplicated, reordered and bit-flipped, garbage
//! on any id, parameter writes, SYNC, modules that fall silent and come back) against one
//! node, with its invariants checked after every event:
//!
//! - no panic;
//! - the live bank is always a blob that parses, matches the CRC the node reports, fits the
//!   robot, and is byte for byte one of the good blobs (never a mix, never a refused one);
//! - the live policy changes only inside `poll` (at a tick boundary), never on a frame;
//! - every command frame decodes within the actuator limits, with finite values;
//! - the watchdog holds the robot (safe state) once no feedback at all has arrived for more
//!   than its tick budget, and the node leaves the safe state once every module answers
//!   again.
//!
//! The upload sender/receiver pair under arbitrary loss, reordering and duplication is the
//! same harness: the sender's frames go through the event stream's lossy channel.

use std::collections::VecDeque;
use std::sync::OnceLock;

use ganglion_firmware::nn::{
    quantize, seeded_calibration, FloatNet, FloatOp, PolicyBank, QuantOptions,
};
use ganglion_firmware::nn::{Activation, WeightType};
use ganglion_firmware::node::body::{BodyConfig, HexapodConfig};
use ganglion_firmware::node::script::ScriptedModules;
use ganglion_firmware::node::{Node, NodeConfig, TickSource};
use ganglion_protocol::actuator::Command;
use ganglion_protocol::blob::Blob;
use ganglion_protocol::crc::{crc32, transfer_crc};
use ganglion_protocol::frame::{Frame, Id};
use ganglion_protocol::ids;
use ganglion_protocol::msg::{ArchDescriptor, HostMsg, Mode, Param};
use ganglion_protocol::robot::HexapodDescription;
use ganglion_protocol::transfer::{next_transfer_id, FrameKind, SegState};
use ganglion_protocol::upload::{SenderConfig, UploadSender};
use proptest::prelude::*;

/// A small policy blob (7 inputs, `actions` actions): hexapod-shaped with 3, snake-shaped
/// with 9. Small so an upload completes within a case.
fn small_blob(seed: u64, actions: usize, version: u32) -> Vec<u8> {
    let mut rng = ganglion_firmware::nn::Rng::new(seed);
    let mut w = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (rng.uniform() * 2.0 - 1.0) as f32 * 0.5)
            .collect()
    };
    let dense = |input: usize, out_dim: usize, act, weights: Vec<f32>| FloatOp::Dense {
        input,
        out_dim,
        weights,
        bias: vec![0.0; out_dim],
        act,
        weight_type: WeightType::I8,
    };
    let net = FloatNet {
        input_dim: 7,
        ops: vec![
            dense(0, 16, Activation::Relu, w(7 * 16)),
            dense(1, actions, Activation::None, w(16 * actions)),
            FloatOp::Softmax { input: 2 },
        ],
    };
    let calib = seeded_calibration(seed, 4, 40, 7);
    let opts = QuantOptions {
        policy_id: 7,
        policy_version: version,
        ..Default::default()
    };
    quantize(&net, &calib, &opts).expect("quantize").0
}

struct Blobs {
    /// The good hexapod blobs (index = version - 1); v1 boots in bank A.
    good: Vec<&'static [u8]>,
    /// A snake blob (refused: another robot's).
    snake: &'static [u8],
}

fn blobs() -> &'static Blobs {
    static B: OnceLock<Blobs> = OnceLock::new();
    B.get_or_init(|| {
        let leak = |v: Vec<u8>| -> &'static [u8] { Box::leak(v.into_boxed_slice()) };
        Blobs {
            good: (1..=3).map(|v| leak(small_blob(v as u64, 3, v))).collect(),
            snake: leak(small_blob(9, 9, 4)),
        }
    })
}

fn arch(blob: &[u8], outputs: u16) -> ArchDescriptor {
    let b = Blob::parse(blob).expect("blob");
    let n = b.n_ops();
    ArchDescriptor {
        hash: crc32(blob.get(32..32 + 16 * n).unwrap_or(&[])),
        layers: n as u8,
        inputs: b.header().input_dim,
        outputs,
    }
}

/// One event of a case.
#[derive(Clone, Debug)]
enum Ev {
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
        n: u8,
        deliver: u8,
        drop: u8,
        dup: u8,
        rot: u8,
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

fn ev() -> impl Strategy<Value = Ev> {
    let id = prop_oneof![
        Just(0x100u16),
        Just(0x180),
        Just(0x700),
        Just(0x080),
        Just(0x000),
        (0x200u16..0x220),
        (0u16..0x800),
    ];
    // Weighted so that uploads often complete within a case (the invariants would be
    // vacuous otherwise): a new session is rare, most channels are mildly lossy and keep
    // order; some drop, duplicate, reorder and flip hard.
    let channel = prop_oneof![
        3 => (0u8..60, 0u8..60, 0u8..3, 0u8..3, Just(0u8), Just(None)),
        1 => (0u8..60, 0u8..60, 0u8..32, 0u8..16, any::<u8>(), proptest::option::of((any::<u8>(), any::<u8>()))),
    ];
    prop_oneof![
        12 => (0u32..60_000).prop_map(Ev::Advance),
        1 => (0u16..3000).prop_map(Ev::Jump),
        1 => (0u8..4).prop_map(Ev::Upload),
        14 => channel.prop_map(|(n, deliver, drop, dup, rot, flip)| Ev::Send { n, deliver, drop, dup, rot, flip }),
        3 => (id, proptest::collection::vec(any::<u8>(), 0..9)).prop_map(|(i, d)| Ev::Garbage(i, d)),
        1 => (0u8..10, any::<f32>()).prop_map(|(p, v)| Ev::Param(p, v)),
        1 => any::<bool>().prop_map(Ev::Silence),
    ]
}

struct Harness {
    node: Node<'static>,
    modules: ScriptedModules,
    /// Frames on their way to the node (feedback, sensor frames), delivered at Advance.
    to_node: VecDeque<Frame>,
    /// The lossy channel from the sender.
    channel: VecDeque<Frame>,
    sender: Option<UploadSender<'static>>,
    /// The sender's (possibly corrupted) copy of the blob of this session.
    silent: bool,
    now: u64,
    /// Ticks in a row in which no feedback frame reached the node.
    ticks_without_feedback: u32,
    /// Ticks in a row with feedback from every module (and no jump).
    ticks_all_answered: u32,
    fb_this_tick: usize,
    jumped: bool,
    swaps_seen: u32,
    session: u32,
    tids: (u8, u8),
    events: u64,
    channel_frames: u64,
}

const WATCHDOG: u32 = 3;

impl Harness {
    fn new() -> Harness {
        let a: &'static mut PolicyBank = Box::leak(Box::new(PolicyBank::new()));
        let b: &'static mut PolicyBank = Box::leak(Box::new(PolicyBank::new()));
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
            swaps_seen: 0,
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
        if st.swaps != self.swaps_seen {
            self.swaps_seen = st.swaps;
        }
        self.check_live();
        self.drain_node();
    }

    fn run(&mut self, e: &Ev) {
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
                let (blob, outputs): (&'static [u8], u16) = match k {
                    0 => (b.good[1], 3),
                    1 => (b.good[2], 3),
                    2 => (b.snake, 9),
                    _ => {
                        let mut v = b.good[1].to_vec();
                        let at = v.len() / 2;
                        v[at] ^= 0x10;
                        (Box::leak(v.into_boxed_slice()), 3)
                    }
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
                let a = arch(if *k == 3 { b.good[1] } else { blob }, outputs);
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

/// The proptest, run by hand so the states it reached are counted and printed: cases,
/// events, and how many cases saw a swap, a refused upload, a watchdog trip, a recovery.
#[test]
fn the_node_keeps_its_invariants_under_any_event_sequence() {
    use proptest::test_runner::{Config, TestRunner};
    use std::cell::Cell;
    let cases = 256;
    let mut runner = TestRunner::new(Config {
        cases,
        max_shrink_iters: 2000,
        ..Config::default()
    });
    let (events, swaps, refused, trips, recovered) = (
        Cell::new(0u64),
        Cell::new(0u32),
        Cell::new(0u32),
        Cell::new(0u32),
        Cell::new(0u32),
    );
    let result = runner.run(&proptest::collection::vec(ev(), 1..400), |evs| {
        let mut h = Harness::new();
        let mut was_safe = false;
        let mut saw_recovery = false;
        let mut saw_refusal = false;
        for e in &evs {
            h.run(e);
            let safe = h.node.is_safe_state();
            saw_recovery |= was_safe && !safe;
            was_safe = safe;
            saw_refusal |= h.sender.as_ref().is_some_and(|s| {
                matches!(s.state(), ganglion_protocol::upload::SenderState::Failed(_))
            });
        }
        let st = h.node.stats();
        events.set(events.get() + h.events);
        swaps.set(swaps.get() + u32::from(st.swaps > 0));
        refused.set(refused.get() + u32::from(saw_refusal || st.swaps_refused > 0));
        trips.set(trips.get() + u32::from(st.trips > 0));
        recovered.set(recovered.get() + u32::from(saw_recovery));
        Ok(())
    });
    println!(
        "node fuzz: {cases} cases, {} events; cases with a swap {}, a refused upload {}, a watchdog trip {}, a recovery {}",
        events.get(),
        swaps.get(),
        refused.get(),
        trips.get(),
        recovered.get()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}

/// A fixed, long sequence that must also reach the interesting states: an upload that goes
/// live (so the swap invariants are exercised, not only vacuously true), a refused one, the
/// watchdog tripped and recovered.
#[test]
fn a_long_run_reaches_swaps_refusals_and_the_watchdog() {
    let mut h = Harness::new();
    let mut script: Vec<Ev> = Vec::new();
    // A good upload over a channel losing and duplicating frames (in order: frames of one id
    // leave a CAN node in order).
    script.push(Ev::Upload(0));
    for k in 0..400u32 {
        script.push(Ev::Send {
            n: 20,
            deliver: 20,
            drop: 1,
            dup: 2,
            rot: 0,
            flip: (k % 5 == 0).then_some((3, 5)),
        });
        script.push(Ev::Advance(5_000));
    }
    // The snake blob, then a corrupted one.
    for kind in [2u8, 3] {
        script.push(Ev::Upload(kind));
        for _ in 0..300 {
            script.push(Ev::Send {
                n: 20,
                deliver: 20,
                drop: 0,
                dup: 0,
                rot: 0,
                flip: None,
            });
            script.push(Ev::Advance(5_000));
        }
    }
    // Silence, then recovery.
    script.push(Ev::Silence(true));
    for _ in 0..20 {
        script.push(Ev::Advance(20_000));
    }
    let tripped_before = h.node.stats().trips;
    script.push(Ev::Silence(false));
    for _ in 0..20 {
        script.push(Ev::Advance(20_000));
    }
    for e in &script {
        h.run(e);
    }
    let st = h.node.stats();
    println!("after {} events: {st:?}", h.events);
    assert_eq!(st.swaps, 1, "the good upload went live once");
    assert_eq!(h.node.live_blob(), Some(blobs().good[1]));
    assert!(st.trips > tripped_before, "the watchdog never tripped");
    assert!(!h.node.is_safe_state(), "no recovery");
}
