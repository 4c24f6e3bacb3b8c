//! Property tests of the multi-frame transfer layer: segmentation -> reassembly is the
//! identity; under injected faults reassembly never yields a wrong payload, delivers a transfer
//! twice only from a displaced copy of a single frame, delivers every transfer whose frames
//! came through unharmed, and never panics; with no fault everything is delivered exactly
//! once, in order.

use ganglion_bus::fault::{FaultConfig, FaultInjector, SplitMix64};
use ganglion_protocol::frame::{Frame, Id};
use ganglion_protocol::transfer::{
    frame_count, FrameKind, Reassembler, Segmenter, TransferError, TID_MASK,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn kind() -> impl Strategy<Value = FrameKind> {
    prop_oneof![
        Just(FrameKind::Classic),
        Just(FrameKind::Fd { brs: true }),
        Just(FrameKind::Fd { brs: false })
    ]
}

fn config(cases: u32) -> Config {
    Config {
        cases,
        // Fixed seed: the fault property holds up to CRC-16 collisions (2^-16 per corrupted
        // multi-frame transfer), so a fixed, reviewed case set keeps the suite deterministic.
        rng_seed: RngSeed::Fixed(0x6A_6E67_6C69_6F6E),
        failure_persistence: None,
        ..Config::default()
    }
}

/// Fault rates of one case.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Faults {
    drop: f64,
    duplicate: f64,
    reorder: f64,
    delay: f64,
    flip: f64,
}

impl Faults {
    const NONE: Faults = Faults {
        drop: 0.0,
        duplicate: 0.0,
        reorder: 0.0,
        delay: 0.0,
        flip: 0.0,
    };
}

/// A rate that is exactly zero half the time: a float drawn from a range almost never is.
fn rate(max: f64) -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..max]
}

/// One case in four has no fault at all (the loss-free branch must run); the others draw
/// each fault on or off on its own, so single faults are tried alone as well as together.
fn faults() -> impl Strategy<Value = Faults> {
    prop_oneof![
        1 => Just(Faults::NONE),
        3 => (rate(0.2), rate(0.2), rate(0.2), rate(0.1), rate(0.1)).prop_map(
            |(drop, duplicate, reorder, delay, flip)| Faults {
                drop,
                duplicate,
                reorder,
                delay,
                flip,
            }
        ),
    ]
}

/// For each transfer sent (unflipped frames, transfer id = index), the positions of its first
/// and last frame in the received stream `out` if it came through intact: its frames and
/// only those, each once, unchanged, in order and back to back.
fn intact_spans(sent: &[Vec<Frame>], out: &[Frame]) -> Vec<Option<(usize, usize)>> {
    sent.iter()
        .enumerate()
        .map(|(k, frames)| {
            let pos: Vec<usize> = out
                .iter()
                .enumerate()
                .filter(|(_, f)| f.data().last().map(|t| t & TID_MASK) == Some(k as u8))
                .map(|(i, _)| i)
                .collect();
            let same = pos.len() == frames.len()
                && pos.iter().zip(frames).all(|(&i, f)| out[i] == *f)
                && pos.windows(2).all(|w| w[1] == w[0] + 1);
            match (same, pos.first(), pos.last()) {
                (true, Some(&a), Some(&b)) => Some((a, b)),
                _ => None,
            }
        })
        .collect()
}

/// Copies of a single-frame transfer's frame in `out` that came after a frame of another
/// transfer following the previous copy (0 for multi-frame transfers).
fn displaced_copies(frames: &[Frame], out: &[Frame]) -> usize {
    let [only] = frames else {
        return 0;
    };
    let mut n = 0;
    let mut copy_seen = false;
    let mut other_since = false;
    for f in out {
        if f == only {
            n += usize::from(copy_seen && other_since);
            copy_seen = true;
            other_since = false;
        } else {
            other_since = true;
        }
    }
    n
}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn segmentation_then_reassembly_is_identity(
        payload in proptest::collection::vec(any::<u8>(), 0..=4096),
        kind in kind(),
        tid in 0u8..32,
        raw_id in 0u16..0x800,
    ) {
        let id = Id::Standard(raw_id);
        let frames: Vec<Frame> = Segmenter::new(id, kind, tid, &payload).collect();
        prop_assert_eq!(frames.len(), frame_count(kind, payload.len()));
        let mut r: Reassembler<4096, 2> = Reassembler::new();
        let mut out = None;
        for (i, f) in frames.iter().enumerate() {
            prop_assert!(f.len() <= kind.mtu());
            prop_assert!(ganglion_protocol::frame::len_to_dlc(f.len()).is_some());
            if let Some(t) = r.push(f).unwrap() {
                prop_assert_eq!(i, frames.len() - 1);
                prop_assert_eq!(t.source, id);
                prop_assert_eq!(t.transfer_id, tid);
                out = Some(t.payload.to_vec());
            }
        }
        prop_assert_eq!(out, Some(payload));
    }

    #[test]
    fn faults_never_yield_a_wrong_payload(
        payloads in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 1..24),
        kind in kind(),
        seed in any::<u64>(),
        faults in faults(),
    ) {
        let id = Id::Standard(0x701);
        let cfg = FaultConfig {
            drop: faults.drop,
            duplicate: faults.duplicate,
            reorder: faults.reorder,
            reorder_window: 4,
            delay: faults.delay,
            max_delay_ns: 3_000,
            ..FaultConfig::NONE
        };
        let mut inj = FaultInjector::new(cfg, seed);
        let mut rng = SplitMix64::new(seed ^ 0xF11F);
        let mut r: Reassembler<512, 1> = Reassembler::new();
        // Transfer k goes out with transfer id k (fewer than 32 transfers): a delivered
        // transfer and every frame that comes out of the injector name the transfer they
        // belong to.
        let mut sent: Vec<Vec<Frame>> = Vec::new();
        let mut out: Vec<Frame> = Vec::new();
        let mut delivered: Vec<(u8, Vec<u8>)> = Vec::new();
        let mut now = 0u64;
        let feed = |g: Frame, r: &mut Reassembler<512, 1>, out: &mut Vec<Frame>,
                    delivered: &mut Vec<(u8, Vec<u8>)>| {
            out.push(g);
            match r.push(&g) {
                Ok(Some(t)) => delivered.push((t.transfer_id, t.payload.to_vec())),
                Ok(None) => {}
                Err(e) => assert_ne!(e, TransferError::NoSession),
            }
        };
        for (k, p) in payloads.iter().enumerate() {
            let frames: Vec<Frame> = Segmenter::new(id, kind, k as u8, p).collect();
            let multi = frames.len() > 1;
            for &f in &frames {
                let mut f = f;
                now += 1_000;
                // Bit flips hit the stream bytes of multi-frame transfers: that is what the
                // CRC-16 covers. The tail byte and single frames rely on the CAN CRC-15, as
                // in Cyphal (a flipped start/end bit can forge a well-formed single frame).
                let n = f.len() - 1;
                if multi && n > 0 && rng.chance(faults.flip) {
                    let b = rng.range(0, n as u64 * 8 - 1) as usize;
                    f.data_mut()[b / 8] ^= 1 << (b % 8);
                }
                inj.push(now, &f);
                while let Some(g) = inj.pop(now) {
                    feed(g, &mut r, &mut out, &mut delivered);
                }
            }
            sent.push(frames);
        }
        while let Some(g) = inj.pop(u64::MAX) {
            feed(g, &mut r, &mut out, &mut delivered);
        }
        // Safety: whatever is delivered is exactly the payload sent under its transfer id.
        // A transfer is delivered once, except that the reassembler remembers only the last
        // transfer id it completed (no clock, so no Cyphal transfer-id timeout): a copy of a
        // single frame that comes back after a frame of another transfer is new to it. So
        // never more deliveries than transfers sent plus such displaced copies.
        let mut times = vec![0usize; payloads.len()];
        for (tid, d) in &delivered {
            let k = *tid as usize;
            prop_assert!(k < payloads.len(), "transfer id {} was never sent", tid);
            prop_assert!(&payloads[k] == d, "transfer {} delivered with a wrong payload of {} bytes", k, d.len());
            times[k] += 1;
        }
        let displaced: Vec<usize> = (0..payloads.len()).map(|k| displaced_copies(&sent[k], &out)).collect();
        for (k, &n) in times.iter().enumerate() {
            prop_assert!(n <= 1 + displaced[k], "transfer {} ({} frames) delivered {} times, {} displaced copies",
                k, sent[k].len(), n, displaced[k]);
        }
        prop_assert!(delivered.len() <= payloads.len() + displaced.iter().sum::<usize>());
        let seen: Vec<bool> = times.iter().map(|&n| n > 0).collect();
        // Liveness: a transfer whose frames all came through unharmed (each once, in order,
        // none flipped, nothing of another transfer in between) is delivered. A single-frame
        // one only when no transfer was open before it: the reassembler drops a single
        // frame that breaks into an unfinished transfer (see `Reassembler::push`), so count
        // it when it comes first or right after the last frame of another intact transfer.
        let intact = intact_spans(&sent, &out);
        let mut must = 0;
        for (k, span) in intact.iter().enumerate() {
            let Some(&(first, _)) = span.as_ref() else { continue };
            let closed = first == 0
                || intact.iter().flatten().any(|&(_, last)| last + 1 == first);
            if sent[k].len() > 1 || closed {
                must += 1;
                prop_assert!(seen[k], "transfer {} came through intact but was not delivered ({:?})", k, faults);
            }
        }
        // With no fault at all every transfer is intact, so it is delivered exactly once and
        // in order.
        if faults == Faults::NONE {
            prop_assert_eq!(must, payloads.len());
            let want: Vec<(u8, Vec<u8>)> = payloads.iter().cloned().enumerate()
                .map(|(k, p)| (k as u8, p)).collect();
            prop_assert_eq!(&delivered, &want);
        }
    }

    #[test]
    fn arbitrary_frames_never_panic(
        frames in proptest::collection::vec(
            (0u16..4, proptest::collection::vec(any::<u8>(), 0..=64), any::<bool>()), 0..200),
    ) {
        let mut r: Reassembler<256, 2> = Reassembler::new();
        for (id, data, fd) in frames {
            let f = if fd {
                let n = ganglion_protocol::frame::fd_round_up(data.len()).unwrap();
                let mut d = data.clone();
                d.resize(n, 0);
                Frame::new_fd(Id::Standard(id), &d, true).unwrap()
            } else {
                Frame::new(Id::Standard(id), &data[..data.len().min(8)]).unwrap()
            };
            if let Ok(Some(t)) = r.push(&f) {
                prop_assert!(t.payload.len() <= 256);
            }
        }
    }
}
