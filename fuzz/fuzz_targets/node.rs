//! Stateful fuzzing of the controller node: the input is a stream of events (ticks, time
//! jumps, upload sessions through a lossy channel, garbage frames, parameter writes, silent
//! modules; `ganglion_firmware::node::fuzzing::Ev::parse`) applied to one node, whose
//! invariants the harness checks after every event (it panics on a violation).
#![no_main]

use ganglion_firmware::node::fuzzing::{Ev, Harness, HarnessBanks};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut banks = HarnessBanks::new();
        let mut h = Harness::new(&mut banks);
    // Bounded per input: libFuzzer's -timeout is for hangs, not long inputs.
    for e in Ev::parse(data).iter().take(3000) {
        h.run(e);
    }
});
