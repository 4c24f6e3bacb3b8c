//! The controller node over the in-memory bus: weight transfers under faults swap at a tick
//! boundary and never mix banks; a transfer cut short leaves the old policy running and a
//! retry completes; the watchdog trips and recovers.

use std::collections::VecDeque;

use ganglion_bus::fault::{FaultConfig, Faults};
use ganglion_bus::mem::{BusConfig, MemBus, MemEndpoint};
use ganglion_firmware::nn::{
    quantize, seeded_calibration, AgentState, FloatNet, Output, PolicyBank, QuantOptions, Workspace,
};
use ganglion_firmware::node::body::{BodyConfig, HexapodConfig};
use ganglion_firmware::node::script::ScriptedModules;
use ganglion_firmware::node::{Node, NodeConfig, TickSource};
use ganglion_protocol::frame::{CanBus, Frame, TxError};
use ganglion_protocol::ids;
use ganglion_protocol::msg::{ArchDescriptor, CtrlMsg, Mode, TelemetryRecord};
use ganglion_protocol::transfer::Reassembler;
use ganglion_protocol::upload::{SenderConfig, UploadSender};

/// A hexapod-shaped policy blob with seeded weights.
fn hexapod_blob(seed: u64, version: u32) -> Vec<u8> {
    quantized(&FloatNet::hexapod(seed), seed, version)
}

/// The blob of `hexapod_blob(seed, _)` with its action head negated: every logit is the
/// original's with the sign flipped. Everything before the head is the same, so for the
/// same observations and recurrent state its greedy choice is the original's least likely
/// action, the same one only if all three logits are within a rounding step of each other
/// (a permuted head would tie whenever two logits are equal): a leg that ran the wrong one
/// of the two shows.
fn negated_head_blob(seed: u64, version: u32) -> Vec<u8> {
    let mut net = FloatNet::hexapod(seed);
    let (weights, bias) = net.dense_mut(3).expect("the 3-action head");
    weights.iter_mut().for_each(|w| *w = -*w);
    bias.iter_mut().for_each(|b| *b = -*b);
    quantized(&net, seed, version)
}

/// Quantize with calibration inputs drawn from `seed` (the same for a net and its negated
/// head, so both get the same scales).
fn quantized(net: &FloatNet, seed: u64, version: u32) -> Vec<u8> {
    let calib = seeded_calibration(seed ^ 0xABCD, 4, 40, 7);
    let opts = QuantOptions {
        policy_id: 7,
        policy_version: version,
        ..Default::default()
    };
    quantize(net, &calib, &opts).expect("quantize").0
}

struct Outbox(VecDeque<Frame>);

impl Outbox {
    fn flush(&mut self, now: u64, ep: &mut impl CanBus) {
        while let Some(f) = self.0.front() {
            match ep.try_send(now, f) {
                Ok(()) => {
                    self.0.pop_front();
                }
                Err(TxError::Full) => break,
                Err(TxError::Bus(_)) => {
                    // Bus-off: the frame is lost, as on a real controller.
                    self.0.pop_front();
                }
            }
        }
    }
}

struct Rig {
    bus: MemBus,
    /// The controller's endpoint, behind ganglion-bus's fault injector.
    ctrl: Faults<MemEndpoint>,
    mods: MemEndpoint,
    host: MemEndpoint,
    node: Node<'static>,
    script: ScriptedModules,
    out_ctrl: Outbox,
    out_mods: Outbox,
    out_host: Outbox,
    host_reasm: Reassembler<256, 2>,
    telemetry: Vec<TelemetryRecord>,
    node_telemetry: Vec<TelemetryRecord>,
    live_per_tick: Vec<(u32, Option<u32>)>,
    commands: Vec<(u32, Frame)>,
    now: u64,
}

impl Rig {
    fn new(bank_a_blob: Option<&[u8]>) -> Rig {
        Rig::with(bank_a_blob, |_| {})
    }

    fn with(bank_a_blob: Option<&[u8]>, tweak: impl FnOnce(&mut NodeConfig)) -> Rig {
        let bus = MemBus::new(BusConfig::CLASSIC_1M);
        let ctrl = Faults::new(bus.endpoint("ctrl"), 99);
        let mods = bus.endpoint("modules");
        let host = bus.endpoint("host");
        let a: &'static mut PolicyBank = Box::leak(Box::new(PolicyBank::new()));
        let b: &'static mut PolicyBank = Box::leak(Box::new(PolicyBank::new()));
        if let Some(blob) = bank_a_blob {
            a.load_from(blob).expect("load bank A");
        }
        let mut cfg = NodeConfig::new(BodyConfig::Hexapod(HexapodConfig::default()));
        cfg.tick = TickSource::Timer;
        cfg.mode = Mode::Learned;
        cfg.greedy = true;
        tweak(&mut cfg);
        let node = Node::new(cfg, a, b);
        let limits = ganglion_protocol::robot::HexapodDescription::PAPER.limits;
        Rig {
            bus,
            ctrl,
            mods,
            host,
            node,
            script: ScriptedModules::new(1, 18, limits, true, false),
            out_ctrl: Outbox(VecDeque::new()),
            out_mods: Outbox(VecDeque::new()),
            out_host: Outbox(VecDeque::new()),
            host_reasm: Reassembler::new(),
            telemetry: Vec::new(),
            node_telemetry: Vec::new(),
            live_per_tick: Vec::new(),
            commands: Vec::new(),
            now: 0,
        }
    }

    /// Run until `until` ns, with an optional sender on the host.
    fn run(&mut self, until: u64, mut sender: Option<&mut UploadSender<'_>>) {
        const STEP: u64 = 200_000;
        while self.now < until {
            let ticks_before = self.node.stats().ticks;
            self.node.poll(self.now);
            if self.node.stats().ticks != ticks_before {
                let st = self.node.stats();
                self.live_per_tick
                    .push((st.last_tick, self.node.live_policy().map(|p| p.version)));
                self.node_telemetry
                    .extend(self.node.last_telemetry().iter().flatten().copied());
                for f in self.script.end_tick().into_iter().flatten() {
                    self.out_mods.0.push_back(f);
                }
            }
            while let Some(f) = self.node.pop_tx() {
                if ids::cmd_module(f.id()).is_some() {
                    self.commands.push((self.node.stats().last_tick, f));
                }
                self.out_ctrl.0.push_back(f);
            }
            if let Some(s) = sender.as_deref_mut() {
                while self.out_host.0.len() < 8 {
                    match s.poll_transmit(self.now) {
                        Some(f) => self.out_host.0.push_back(f),
                        None => break,
                    }
                }
            }
            self.out_ctrl.flush(self.now, &mut self.ctrl);
            self.out_mods.flush(self.now, &mut self.mods);
            self.out_host.flush(self.now, &mut self.host);
            self.now += STEP;
            self.bus.run_until(self.now);
            while let Ok(Some(f)) = self.mods.try_recv(self.now) {
                if let Some(fb) = self.script.on_frame(&f) {
                    self.out_mods.0.push_back(fb);
                }
            }
            while let Ok(Some(f)) = self.ctrl.try_recv(self.now) {
                self.node.on_frame(self.now, &f);
            }
            while let Ok(Some(f)) = self.host.try_recv(self.now) {
                if Some(f.id()) == ids::telemetry(0) {
                    if let Ok(Some(t)) = self.host_reasm.push(&f) {
                        if let Ok(CtrlMsg::Telemetry(rec)) = CtrlMsg::decode(t.payload) {
                            self.telemetry.push(rec);
                        }
                    }
                }
                if let Some(s) = sender.as_deref_mut() {
                    let _ = s.on_frame(self.now, &f);
                }
            }
        }
    }
}

/// Replay the telemetry of ticks `from..to` through `blob` from a fresh LSTM state (greedy),
/// and count the ticks whose 6 actions all match.
fn replay_matches(blob: &[u8], tel: &[TelemetryRecord], from: u32, to: u32) -> (usize, usize) {
    let r = replay(blob, tel, from, to);
    (r.ticks_matching, r.ticks)
}

/// What a replay found.
struct Replay {
    /// Ticks with all 6 legs' records whose 6 actions all match.
    ticks_matching: usize,
    /// Ticks with all 6 legs' records.
    ticks: usize,
    /// Leg records whose action matches.
    legs_matching: usize,
}

/// Replay the telemetry of ticks `from..to` through `blob` from a fresh LSTM state (greedy).
fn replay(blob: &[u8], tel: &[TelemetryRecord], from: u32, to: u32) -> Replay {
    let mut bank = Box::new(PolicyBank::new());
    bank.load_from(blob).expect("load");
    let policy = bank.policy().expect("policy");
    let mut ws = Box::new(Workspace::new());
    let mut states: Vec<AgentState> = (0..6).map(|_| AgentState::new()).collect();
    let mut out = Output::new();
    let (mut ok, mut n, mut legs) = (0, 0, 0);
    let mut seen = false;
    let mut gap = false;
    for tick in from..to {
        let recs: Vec<&TelemetryRecord> = tel.iter().filter(|r| r.tick == tick).collect();
        if recs.len() != 6 {
            // No telemetry: the node held the robot (watchdog); it forgets the agents'
            // recurrent state when it recovers, and so does the replay.
            gap |= seen;
            continue;
        }
        if gap {
            states.iter_mut().for_each(AgentState::reset);
            gap = false;
        }
        seen = true;
        n += 1;
        let mut all = true;
        for r in recs {
            policy
                .run(&mut ws, &mut states[r.agent as usize], &r.obs, &mut out)
                .expect("run");
            let same = out.argmax as u8 == r.action;
            legs += same as usize;
            all &= same;
        }
        if !all && std::env::var("NODE_DEBUG").is_ok() {
            println!("mismatch at tick {tick}");
        }
        ok += all as usize;
    }
    Replay {
        ticks_matching: ok,
        ticks: n,
        legs_matching: legs,
    }
}

#[test]
fn transfer_under_faults_goes_live_at_a_tick_boundary_never_mixed() {
    // v2 does not choose what v1 would (see `negated_head_blob`): a leg that ran the other
    // bank on any tick fails the replay.
    let v1 = hexapod_blob(1, 1);
    let v2 = negated_head_blob(1, 2);
    let mut rig = Rig::new(Some(&v1));
    // 5 % loss and 1 % bit flips on everything the controller receives.
    rig.ctrl.control().set_rx(FaultConfig::lossy(0.05, 0.01));
    rig.run(200_000_000, None);
    // Small chunks: at 5 % loss a 73-frame chunk would survive only 1 time in 90.
    let mut cfg = SenderConfig::classic(0);
    cfg.chunk_size = 48;
    let mut sender =
        UploadSender::new(&v2, 7, 2, ArchDescriptor::of(&v2).expect("arch"), cfg).expect("sender");
    rig.run(60_000_000_000, Some(&mut sender));
    assert!(
        sender.is_done(),
        "upload did not finish: {:?}",
        sender.progress()
    );
    let st = rig.node.stats();
    assert_eq!(st.swaps, 1);
    assert_eq!(
        rig.node.live_policy().map(|p| (p.version, p.crc32)),
        Some((2, ganglion_protocol::crc::transfer_crc(&v2)))
    );
    let swap = st.last_swap_tick;
    // The live version flips exactly once, at the swap tick.
    let flips: Vec<_> = rig
        .live_per_tick
        .windows(2)
        .filter(|w| w[0].1 != w[1].1)
        .map(|w| w[1].0)
        .collect();
    assert_eq!(flips, vec![swap]);
    // Every tick before the swap is exactly policy v1's, every tick from it on exactly v2's.
    // What crossed the bus is what the node computed.
    let received: std::collections::HashMap<(u32, u8), &TelemetryRecord> = rig
        .telemetry
        .iter()
        .map(|r| ((r.tick, r.agent), r))
        .collect();
    let mut compared = 0;
    for r in &rig.node_telemetry {
        if let Some(h) = received.get(&(r.tick, r.agent)) {
            assert_eq!(*h, r, "telemetry changed on the way");
            compared += 1;
        }
    }
    assert_eq!(
        compared,
        rig.node_telemetry.len(),
        "telemetry lost on a loss-free path"
    );
    let (ok1, n1) = replay_matches(&v1, &rig.node_telemetry, 0, swap);
    let (bus1, busn) = replay_matches(&v1, &rig.telemetry, 0, swap);
    println!("replayed from the bus's telemetry: {bus1}/{busn}; stats {st:?}");
    assert_eq!(bus1, busn);
    let (ok2, n2) = replay_matches(&v2, &rig.node_telemetry, swap, st.last_tick);
    println!(
        "swap at tick {swap}; upload {:?}; v1 ticks matching {ok1}/{n1}, v2 {ok2}/{n2}; stats {st:?}",
        sender.progress()
    );
    assert!(n1 > 5 && n2 > 5);
    // The 5 % loss also hits the modules' feedback: four lost replies in a row of one module
    // trip the watchdog now and then (the replay models the reset that follows); it must
    // always recover.
    assert!(st.trips <= 3, "{st:?}");
    assert!(!rig.node.is_safe_state());
    assert_eq!((ok1, ok2), (n1, n2));
    // And the other policy disagrees on every leg of every tick on either side of the swap,
    // so "every tick matched" above could not hold with a leg run from the wrong bank.
    let v1_after = replay(&v1, &rig.node_telemetry, swap, st.last_tick);
    let v2_before = replay(&v2, &rig.node_telemetry, 0, swap);
    assert_eq!(
        (v1_after.ticks, v2_before.ticks),
        (n2, n1),
        "the same ticks replayed"
    );
    assert_eq!(
        (v1_after.legs_matching, v2_before.legs_matching),
        (0, 0),
        "v1 and v2 chose the same action for some leg"
    );
}

#[test]
fn cut_transfer_keeps_old_policy_and_retry_completes() {
    let v1 = hexapod_blob(1, 1);
    let v2 = hexapod_blob(2, 2);
    let mut rig = Rig::new(Some(&v1));
    rig.run(100_000_000, None);
    {
        let mut sender = UploadSender::new(
            &v2,
            7,
            2,
            ArchDescriptor::of(&v2).expect("arch"),
            SenderConfig::classic(0),
        )
        .expect("sender");
        // Long enough for part of the blob only, then the host "dies".
        rig.run(1_200_000_000, Some(&mut sender));
        let p = sender.progress();
        assert!(
            p.chunks_sent > 10 && p.chunks_sent < p.chunks_total,
            "{p:?}"
        );
    }
    let ticks_before = rig.node.stats().ticks;
    rig.run(2_000_000_000, None);
    assert!(rig.node.stats().ticks > ticks_before + 30);
    assert_eq!(rig.node.live_policy().map(|p| p.version), Some(1));
    assert_eq!(rig.node.stats().swaps, 0);
    let t = rig.node.stats().last_tick;
    let (ok, n) = replay_matches(&v1, &rig.telemetry, 0, t);
    assert!(n > 50 && ok == n, "{ok}/{n}");
    // The host restarts: the same BEGIN resumes the transfer and it completes.
    let mut sender = UploadSender::new(
        &v2,
        7,
        2,
        ArchDescriptor::of(&v2).expect("arch"),
        SenderConfig::classic(0),
    )
    .expect("sender");
    rig.run(12_000_000_000, Some(&mut sender));
    assert!(sender.is_done(), "{:?}", sender.progress());
    assert_eq!(rig.node.live_policy().map(|p| p.version), Some(2));
    println!("retry: {:?}", sender.progress());
}

#[test]
fn watchdog_trips_on_a_silent_module_and_recovers() {
    let mut rig = Rig::new(None);
    rig.node.set_mode(Mode::Baseline);
    rig.run(400_000_000, None);
    assert!(!rig.node.is_safe_state());
    rig.script.silent = 1 << 4; // joint 5 stops answering
    let t0 = rig.node.stats().last_tick;
    rig.run(600_000_000, None);
    assert!(rig.node.is_safe_state(), "watchdog did not trip");
    assert_eq!(rig.node.stats().trips, 1);
    // In the safe state every joint is commanded to hold with the hold gains.
    let held: Vec<_> = rig.commands.iter().filter(|(t, _)| *t > t0 + 4).collect();
    assert!(!held.is_empty());
    let limits = ganglion_protocol::robot::HexapodDescription::PAPER.limits;
    for (_, f) in &held {
        let c = ganglion_protocol::actuator::Command::decode(f.data(), &limits).unwrap();
        assert!(
            (c.kp - 20.0).abs() < 0.2 && (c.kd - 2.0).abs() < 0.01,
            "{c:?}"
        );
    }
    rig.script.silent = 0;
    rig.run(800_000_000, None);
    assert!(!rig.node.is_safe_state(), "did not recover");
    assert_eq!(rig.node.stats().trips, 1);
}

#[test]
fn episodes_start_from_random_stances_and_swaps_wait_for_them() {
    let v1 = hexapod_blob(1, 1);
    let v2 = hexapod_blob(2, 2);
    let (n, settle) = (50u32, 5u32);
    let mut rig = Rig::with(Some(&v1), |c| {
        c.episode_ticks = n;
        c.episode_settle = settle;
        c.training = true;
        c.greedy = false;
    });
    rig.run(300_000_000, None);
    let mut sender = UploadSender::new(
        &v2,
        7,
        2,
        ArchDescriptor::of(&v2).expect("arch"),
        SenderConfig::classic(0),
    )
    .expect("sender");
    let mut t = 300_000_000;
    while !sender.is_done() && t < 30_000_000_000 {
        t += 1_000_000_000;
        rig.run(t, Some(&mut sender));
    }
    assert!(sender.is_done(), "{:?}", sender.progress());
    // Until the next episode start and one more.
    rig.run(t + 2 * u64::from(n) * 20_000_000, None);
    let st = rig.node.stats();
    // One episode per n ticks, announced on the heartbeat stream.
    assert_eq!(st.episodes, st.last_tick / n + 1, "{st:?}");
    // The committed policy went live at an episode start, not at the next tick.
    assert_eq!(st.swaps, 1);
    assert_eq!(st.last_swap_tick % n, 0, "{st:?}");
    // No telemetry while the start stance settles; every other tick has all 6 legs.
    for tick in 0..st.last_tick {
        let recs = rig.node_telemetry.iter().filter(|r| r.tick == tick).count();
        let expect = if tick % n < settle { 0 } else { 6 };
        assert_eq!(recs, expect, "tick {tick}");
    }
    // Each episode starts from its own stance: the commands of the episodes' first ticks
    // differ, and they hold through the settle.
    let cmds = |tick: u32| -> Vec<Frame> {
        rig.commands
            .iter()
            .filter(|(t, _)| *t == tick)
            .map(|(_, f)| *f)
            .collect()
    };
    let (a, b) = (cmds(n), cmds(2 * n));
    assert_eq!(a.len(), 18);
    assert_ne!(a, b, "two episodes started from the same stance");
    assert_eq!(
        cmds(n + settle - 1),
        a,
        "the stance did not hold through the settle"
    );
}
