//! Property tests of the multi-frame transfer layer: segmentation -> reassembly is the
//! identity, and under injected faults reassembly never yields a wrong payload and never
//! panics.

use ganglion_protocol::fault::{FaultConfig, FaultInjector, SplitMix64};
use ganglion_protocol::frame::{Frame, Id};
use ganglion_protocol::transfer::{frame_count, FrameKind, Reassembler, Segmenter, TransferError};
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
        drop in 0.0f64..0.2,
        dup in 0.0f64..0.2,
        reorder in 0.0f64..0.2,
        flip in 0.0f64..0.1,
    ) {
        let id = Id::Standard(0x701);
        let cfg = FaultConfig {
            drop,
            duplicate: dup,
            reorder,
            reorder_window: 4,
            delay: 0.05,
            max_delay_ns: 3_000,
            ..FaultConfig::NONE
        };
        let mut inj = FaultInjector::new(cfg, seed);
        let mut rng = SplitMix64::new(seed ^ 0xF11F);
        let mut r: Reassembler<512, 1> = Reassembler::new();
        let mut delivered: Vec<Vec<u8>> = Vec::new();
        let mut now = 0u64;
        let feed = |g: Frame, r: &mut Reassembler<512, 1>, delivered: &mut Vec<Vec<u8>>| {
            match r.push(&g) {
                Ok(Some(t)) => delivered.push(t.payload.to_vec()),
                Ok(None) => {}
                Err(e) => assert_ne!(e, TransferError::NoSession),
            }
        };
        for (k, p) in payloads.iter().enumerate() {
            let multi = frame_count(kind, p.len()) > 1;
            for mut f in Segmenter::new(id, kind, (k % 32) as u8, p) {
                now += 1_000;
                // Bit flips hit the stream bytes of multi-frame transfers: that is what the
                // CRC-16 covers. The tail byte and single frames rely on the CAN CRC-15, as
                // in Cyphal (a flipped start/end bit can forge a well-formed single frame).
                let n = f.len() - 1;
                if multi && n > 0 && rng.chance(flip) {
                    let b = rng.range(0, n as u64 * 8 - 1) as usize;
                    f.data_mut()[b / 8] ^= 1 << (b % 8);
                }
                inj.push(now, &f);
                while let Some(g) = inj.pop(now) {
                    feed(g, &mut r, &mut delivered);
                }
            }
        }
        while let Some(g) = inj.pop(u64::MAX) {
            feed(g, &mut r, &mut delivered);
        }
        for d in &delivered {
            prop_assert!(payloads.contains(d), "wrong payload of {} bytes delivered", d.len());
        }
        // No loss at all means every transfer arrives exactly once, in order.
        if drop == 0.0 && dup == 0.0 && reorder == 0.0 && flip == 0.0 {
            prop_assert_eq!(&delivered, &payloads);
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
