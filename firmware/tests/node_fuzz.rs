//! Stateful fuzzing of the controller node under `cargo test`: proptest drives
//! `ganglion_firmware::node::fuzzing::Harness` (the invariants are listed there) with random
//! event sequences; the cargo-fuzz target `node` (fuzz/) drives the same harness from raw
//! bytes.

use ganglion_firmware::node::fuzzing::{blobs, Ev, Harness, HarnessBanks};
use proptest::prelude::*;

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

/// The proptest, run by hand so the states it reached are counted and printed: cases,
/// events, and how many cases saw a swap, a refused upload, a watchdog trip, a recovery.
#[test]
fn the_node_keeps_its_invariants_under_any_event_sequence() {
    use proptest::test_runner::{Config, RngSeed, TestRunner};
    use std::cell::Cell;
    // Deterministic by seed (CI sees the same cases every run; a finding prints its minimal
    // event list, the reproducer); GANGLION_FUZZ_SEED=N explores other sequences,
    // GANGLION_FUZZ_CASES=N more of them.
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u64>().ok());
    let seed = env("GANGLION_FUZZ_SEED").unwrap_or(1);
    let cases = env("GANGLION_FUZZ_CASES").unwrap_or(256) as u32;
    let mut runner = TestRunner::new(Config {
        cases,
        max_shrink_iters: 2000,
        rng_seed: RngSeed::Fixed(seed),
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
        let mut banks = HarnessBanks::new();
        let mut h = Harness::new(&mut banks);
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
        "node fuzz (seed {seed}): {cases} cases, {} events; cases with a swap {}, a refused upload {}, a watchdog trip {}, a recovery {}",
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
    let mut banks = HarnessBanks::new();
    let mut h = Harness::new(&mut banks);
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
