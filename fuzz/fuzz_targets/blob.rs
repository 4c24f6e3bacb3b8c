//! The policy-blob parser: arbitrary bytes never panic.
#![no_main]

use ganglion_protocol::blob::Blob;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = Blob::parse(data);
});
